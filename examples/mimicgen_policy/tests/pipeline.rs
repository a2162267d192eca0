//! The whole program with a tiny budget: generate, train, evaluate, report; evaluation of the
//! checkpoint alone on another backend; and bad input (one clear line, non-zero exit, nothing
//! overwritten). Success rates are not asserted: the budget is far too small to learn.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use mimicgen_policy::config::{EncoderKind, RunConfig};

/// The crate's folder, read when the test runs (cargo sets it then), so a binary built from
/// another checkout in a shared target folder reads this checkout's fixtures.
fn manifest_dir() -> String {
    std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").into())
}

fn bin(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mimicgen_policy"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn tmp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("equi-pipeline-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn png_size(path: &Path) -> (u32, u32) {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let reader =
        decoder.read_info().unwrap_or_else(|e| panic!("{}: not a PNG: {e}", path.display()));
    let info = reader.info();
    (info.width, info.height)
}

fn gif_frames(path: &Path) -> usize {
    let mut opts = gif::DecodeOptions::new();
    opts.set_color_output(gif::ColorOutput::RGBA);
    let mut d = opts.read_info(std::fs::File::open(path).unwrap()).unwrap();
    let mut n = 0;
    while d.read_next_frame().unwrap().is_some() {
        n += 1;
    }
    n
}

const TINY: [&str; 12] = [
    "--task",
    "lift",
    "--demos",
    "3",
    "--steps",
    "4",
    "--eval-every",
    "2",
    "--eval-episodes",
    "2",
    "--batch-size",
    "4",
];

#[test]
fn a_tiny_run_writes_every_report_file_and_its_checkpoint_evaluates_alone() {
    let dir = tmp("run");
    let out = dir.to_str().unwrap();
    let o = bin(&[&["run", "--quiet", "--out", out][..], &TINY].concat());
    assert!(o.status.success(), "run failed: {}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("rel-equi-c8-in-hand on lift D1: success"), "{stdout}");

    let config = RunConfig::load(&dir.join("config.json")).unwrap();
    assert_eq!((config.steps, config.demos, config.encoder), (4, 3, EncoderKind::Equi));
    let metrics = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    assert_eq!(metrics.lines().count(), 4);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["episodes"], 2);
    assert_eq!(summary["train_steps"], 4);
    let rate = summary["success_rate"].as_f64().unwrap();
    let (lo, hi) = (
        summary["success_ci95"][0].as_f64().unwrap(),
        summary["success_ci95"][1].as_f64().unwrap(),
    );
    assert!((0.0..=1.0).contains(&rate) && lo <= rate && rate <= hi, "{summary}");
    assert!(summary["chunk_latency_seconds"].as_f64().unwrap() > 0.0);
    assert_eq!(summary["evaluations"].as_array().unwrap().len(), 2, "steps 2 and 4");
    assert!(summary["grasped"].as_u64().unwrap() <= 2);
    let failed = &summary["failed_grasps"];
    let closings = failed["closings"].as_u64().unwrap();
    for cause in ["off_centre", "misaligned", "wrong_height"] {
        assert!(failed[cause].as_u64().unwrap() <= closings, "{summary}");
    }
    // The fit on training demos, next to the error of staying put (which expert demos exceed).
    assert_eq!(summary["offline_split"], "train");
    assert!(summary["offline_position_error_m"].as_f64().unwrap().is_finite());
    assert!(summary["offline_stay_put_error_m"].as_f64().unwrap() > 0.0);
    let md = std::fs::read_to_string(dir.join("summary.md")).unwrap();
    assert!(md.contains("| success |") && md.contains("latency per action chunk"), "{md}");
    assert!(md.contains("| closings on a cube that held nothing |"), "{md}");
    assert_eq!(png_size(&dir.join("loss.png")), (720, 420));
    assert_eq!(png_size(&dir.join("success.png")), (720, 420));
    let frames = gif_frames(&dir.join("rollout.gif"));
    assert!(frames > 8, "{frames} GIF frames");
    for step in ["step-00000002", "step-00000004"] {
        for f in ["config.json", "ema.bpk", "model.bpk", "optim.bpk"] {
            assert!(dir.join(step).join(f).is_file(), "{step}/{f}");
        }
    }
    assert!(!std::fs::read_dir(&dir).unwrap().any(|e| e
        .unwrap()
        .file_name()
        .to_string_lossy()
        .ends_with(".tmp")));

    // The checkpoint alone (config and normalisers inside), on another backend, with
    // evaluation-time settings of its own.
    let o = bin(&["eval", out, "--episodes", "2", "--device", "ndarray"]);
    assert!(o.status.success(), "eval failed: {}", stderr(&o));
    let line = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(line.contains("success") && line.contains("DDIM-16, 8 steps per chunk"), "{line}");
    let o = bin(&["eval", out, "--episodes", "1", "--sampler", "ddpm", "--n-action-steps", "4"]);
    assert!(o.status.success(), "eval failed: {}", stderr(&o));
    let line = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(line.contains("DDPM-100, 4 steps per chunk"), "{line}");
    let o = bin(&["eval", out, "--episodes", "1", "--n-action-steps", "40"]);
    let e = stderr(&o);
    assert!(!o.status.success() && e.lines().count() == 1 && e.contains("horizon 16"), "{e}");

    // A checkpoint whose weights do not match its configuration (another encoder).
    let ckpt = dir.join("step-00000004");
    let mut other = config.clone();
    other.encoder = EncoderKind::Cnn;
    other.save(&ckpt.join("config.json")).unwrap();
    let o = bin(&["eval", ckpt.to_str().unwrap(), "--episodes", "1"]);
    let e = stderr(&o);
    assert!(!o.status.success() && e.lines().count() == 1, "{e}");
    assert!(e.contains("ema.bpk") && e.contains("does not match") && e.contains("cnn"), "{e}");

    // Another configuration into the same folder is refused; nothing is overwritten.
    let before = std::fs::read(dir.join("summary.json")).unwrap();
    let o = bin(&[&["run", "--quiet", "--out", out, "--encoder", "cnn"][..], &TINY].concat());
    let e = stderr(&o);
    assert!(!o.status.success() && e.contains("another configuration"), "{e}");
    assert_eq!(std::fs::read(dir.join("summary.json")).unwrap(), before);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_options_and_missing_files_are_one_clear_line() {
    let dir = tmp("bad");
    let out = dir.to_str().unwrap();
    let o = bin(&["run", "--encoder", "vit", "--out", out]);
    let e = stderr(&o);
    assert!(
        !o.status.success() && e.contains("invalid value 'vit'") && e.contains("--encoder"),
        "{e}"
    );
    let o = bin(&["run", "--task", "stak", "--out", out]);
    assert!(!o.status.success() && stderr(&o).contains("unknown task 'stak'"), "{}", stderr(&o));
    let o = bin(&["run", "--dataset", "/no/such/file.hdf5", "--out", out]);
    let e = stderr(&o);
    assert!(
        !o.status.success()
            && e.lines().count() == 1
            && e.contains("/no/such/file.hdf5: no such file"),
        "{e}"
    );
    let o = bin(&["run", "--steps", "0", "--out", out]);
    assert!(!o.status.success() && stderr(&o).contains("must all be >= 1"), "{}", stderr(&o));
    assert!(!dir.exists(), "bad input creates nothing");
    let o = bin(&["eval", "/no/such/run"]);
    assert!(
        !o.status.success() && stderr(&o).contains("neither a checkpoint nor a run folder"),
        "{}",
        stderr(&o)
    );
    let o = bin(&["inspect", "/no/such/file.hdf5"]);
    assert!(!o.status.success() && stderr(&o).contains("no such file"), "{}", stderr(&o));
}

#[test]
fn inspect_summarises_the_h5py_fixture() {
    let path = Path::new(&manifest_dir()).join("tests/fixtures/osc_delta.hdf5");
    let o = bin(&["inspect", path.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = String::from_utf8_lossy(&o.stdout);
    for want in [
        "env: Stack_D1",
        "demos: 3, steps: 16",
        "mask/train: 2 demos",
        "OscDelta",
        "obs/robot0_eye_in_hand_image: [16, 16, 3] uint8",
        "[6]",
    ] {
        assert!(s.contains(want), "missing '{want}' in:\n{s}");
    }
}

#[test]
fn a_dataset_file_trains_with_offline_metrics_and_generate_never_overwrites() {
    let dir = tmp("dataset");
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("demos.hdf5");
    let f = file.to_str().unwrap();
    let o = bin(&["generate", "--task", "lift", "--demos", "4", "--output", f]);
    assert!(o.status.success(), "{}", stderr(&o));
    let before = std::fs::read(&file).unwrap();
    let o = bin(&["generate", "--task", "lift", "--demos", "2", "--output", f]);
    assert!(
        !o.status.success() && stderr(&o).contains("nothing was overwritten"),
        "{}",
        stderr(&o)
    );
    assert_eq!(std::fs::read(&file).unwrap(), before);
    let out = dir.join("run");
    let o = bin(&[
        "run",
        "--quiet",
        "--dataset",
        f,
        "--out",
        out.to_str().unwrap(),
        "--task",
        "lift",
        "--steps",
        "3",
        "--eval-every",
        "0",
        "--batch-size",
        "4",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let err = summary["offline_position_error_m"].as_f64().unwrap();
    assert!(err.is_finite() && err > 0.0, "{summary}");
    assert_eq!(summary["offline_split"], "train", "4 demos leave no validation demo");
    assert_eq!(summary["episodes"], 0, "no closed-loop episodes without a matching environment");
    // The report names what it trained on, and says that no closed-loop evaluation ran.
    assert_eq!(summary["dataset"]["train_demos"], 4, "{summary}");
    assert_eq!(summary["dataset"]["env_name"], "equi_sim/lift");
    let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
    assert!(md.contains("Offline"), "{md}");
    assert!(md.contains(&format!("trained on {f} (equi_sim/lift)")), "{md}");
    assert!(md.contains("| demonstrations | 4 train") && md.contains("none ran"), "{md}");
    assert!(!md.contains("success"), "{md}");
    let config = RunConfig::load(&out.join("config.json")).unwrap();
    assert_eq!(config.dataset.unwrap().path, file);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn patience_waits_for_the_first_success_and_a_rerun_trains_no_more() {
    let dir = tmp("patience");
    let out = dir.to_str().unwrap();
    // 2 demos and 2 steps between evaluations: lift succeeds in none of the episodes, so no
    // evaluation beats the one before it, but a policy that has not yet succeeded has not
    // stopped rising: patience 1 lets it train to --steps (the stop itself: `stalled`'s tests).
    let args = [
        "run",
        "--quiet",
        "--out",
        out,
        "--task",
        "lift",
        "--demos",
        "2",
        "--steps",
        "8",
        "--eval-every",
        "2",
        "--eval-episodes",
        "1",
        "--batch-size",
        "2",
        "--patience",
        "1",
    ];
    let steps_and_evals = || {
        let text = std::fs::read_to_string(dir.join("summary.json")).unwrap();
        let summary: serde_json::Value = serde_json::from_str(&text).unwrap();
        let evals: Vec<u64> = summary["evaluations"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| e["step"].as_u64().unwrap())
            .collect();
        (summary["train_steps"].as_u64().unwrap(), evals, summary["successes"].as_u64().unwrap())
    };
    let o = bin(&args);
    assert!(o.status.success(), "run failed: {}", stderr(&o));
    assert_eq!(steps_and_evals(), (8, vec![2, 4, 6, 8], 0));
    let metrics = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    assert_eq!(metrics.lines().count(), 8);
    // Run again in the same folder: it resumes at its last step and trains no more.
    let o = bin(&args);
    assert!(o.status.success(), "rerun failed: {}", stderr(&o));
    assert_eq!(steps_and_evals(), (8, vec![2, 4, 6, 8], 0));
    let metrics = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    assert_eq!(metrics.lines().count(), 8, "no step after the end");
    // Interrupted between the step-4 checkpoint and its evaluation: the resume evaluates step
    // 4 before it trains on.
    let evals = std::fs::read_to_string(dir.join("evals.jsonl")).unwrap();
    let first = evals.lines().next().unwrap();
    assert!(first.contains("\"step\":2"), "{first}");
    std::fs::write(dir.join("evals.jsonl"), format!("{first}\n")).unwrap();
    std::fs::write(dir.join("latest"), "step-00000004").unwrap();
    let o = bin(&args);
    assert!(o.status.success(), "resume failed: {}", stderr(&o));
    assert_eq!(steps_and_evals(), (8, vec![2, 4, 6, 8], 0));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_sweep_writes_its_table_and_chart_and_resumes_without_rerunning() {
    let dir = tmp("sweep");
    let out = dir.to_str().unwrap();
    let args = [
        "sweep",
        "--out",
        out,
        "--methods",
        "rel:cnn",
        "abs:cnn",
        "--seeds",
        "1",
        "--task",
        "lift",
        "--demos",
        "2",
        "--steps",
        "2",
        "--eval-every",
        "0",
        "--eval-episodes",
        "1",
        "--batch-size",
        "2",
    ];
    let o = bin(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let table = std::fs::read_to_string(dir.join("table.md")).unwrap();
    assert!(
        table.contains("| rel-cnn-in-hand | 1/1 |") && table.contains("| abs-cnn-in-hand | 1/1 |"),
        "{table}"
    );
    assert!(png_size(&dir.join("success.png")).0 > 0);
    let summary = dir.join("rel-cnn-in-hand/seed-0/summary.json");
    let stamp = std::fs::metadata(&summary).unwrap().modified().unwrap();
    let o = bin(&args);
    assert!(
        o.status.success() && !stderr(&o).contains("sweep: "),
        "finished cells are not re-run: {}",
        stderr(&o)
    );
    assert_eq!(std::fs::metadata(&summary).unwrap().modified().unwrap(), stamp);
    // A finished cell of other options is refused by name, not taken as done.
    let o = bin(&[&args[..], &["--lr", "0.0005"]].concat());
    let e = stderr(&o);
    assert!(
        !o.status.success()
            && e.contains("rel-cnn-in-hand/seed-0 holds a run of another configuration")
            && e.contains("lr 0.0001 against 0.0005"),
        "{e}"
    );
    assert_eq!(std::fs::metadata(&summary).unwrap().modified().unwrap(), stamp);
    let o = bin(&["sweep", "--out", out, "--methods", "rel:vit"]);
    assert!(!o.status.success() && stderr(&o).contains("unknown encoder 'vit'"), "{}", stderr(&o));
    let _ = std::fs::remove_dir_all(&dir);
}
