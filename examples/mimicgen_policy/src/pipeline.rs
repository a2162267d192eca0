//! The CLI's commands as functions: generate demonstrations, load trajectories, train with
//! evaluations, evaluate a checkpoint, and write the report folder.
//!
//! A run folder holds `config.json`, `demos.hdf5` (generated), `metrics.jsonl`, `step-N/`
//! checkpoints and `latest`, `evals.jsonl`, `summary.json`, `summary.md`, `loss.png`,
//! `success.png` and `rollout.gif`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::tensor::Device;
use indicatif::{ProgressBar, ProgressStyle};

use crate::config::{DatasetSource, RunConfig};
use crate::dataset::batches::WindowBatches;
use crate::dataset::generate::generate;
use crate::dataset::{hdf5, ActionFormat, Dataset, Trajectory};
use crate::error::{Error, Result};
use crate::eval::{chunk_latency, evaluate, Rollouts};
use crate::policy::Policy;
use crate::report::plot::{line_chart, Series, YAxis};
use crate::report::summary::{wilson_95, EvalPoint, Summary};
use crate::report::write_atomic;
use crate::train::{train, Trained};

/// A progress bar (hidden when `show` is false).
pub fn bar(show: bool, len: u64, what: &str) -> ProgressBar {
    let b = if show { ProgressBar::new(len) } else { ProgressBar::hidden() };
    b.set_style(
        ProgressStyle::with_template(&format!(
            "{what:>9} {{bar:30}} {{pos}}/{{len}} {{msg}} [{{elapsed}} < {{eta}}]"
        ))
        .expect("a valid template"),
    );
    b
}

/// Generates the configured number of expert demonstrations into `path`; returns seconds.
pub fn generate_demos(config: &RunConfig, path: &Path, progress: bool) -> Result<f64> {
    let start = Instant::now();
    let b = bar(progress, config.demos as u64, "generate");
    let ds = generate(config.env(), config.demos, config.seed, 0.1, || b.inc(1));
    b.finish();
    hdf5::write(path, &ds)?;
    Ok(start.elapsed().as_secs_f64())
}

/// The train and validation trajectories of a dataset file (split by its masks; without
/// masks, every demo trains).
pub fn load_trajectories(
    path: &Path,
    config: &RunConfig,
) -> Result<(Vec<Trajectory>, Vec<Trajectory>, Dataset)> {
    let ds = hdf5::read(path)?;
    let format = ActionFormat::detect(&ds);
    let external = config.channels() == 6;
    let conv = |idx: Vec<usize>| -> Result<Vec<Trajectory>> {
        idx.into_iter()
            .map(|i| Trajectory::from_demo(path, &ds.demos[i], format, config.resolution, external))
            .collect()
    };
    let train = conv(ds.split("train"))?;
    let valid = if ds.masks.contains_key("valid") { conv(ds.split("valid"))? } else { vec![] };
    if train.is_empty() {
        return Err(Error::Dataset {
            path: path.into(),
            reason: "the train mask selects no demos".into(),
        });
    }
    Ok((train, valid, ds))
}

/// Offline metric: the mean position error (m) of the first executed action over (at most 64)
/// windows of `valid` (sampled in one batched call; actions decoded to absolute poses), and the
/// same error for staying put
/// (the action equal to the current pose), which a policy that fits its data must beat.
pub fn offline_action_error(
    policy: &Policy,
    config: &RunConfig,
    valid: &[Trajectory],
    device: &Device,
) -> Result<(f64, f64)> {
    if valid.is_empty() {
        return Ok((f64::NAN, f64::NAN));
    }
    let spec = crate::train::window_spec(config);
    let b = WindowBatches::new(
        valid.to_vec(),
        spec,
        config.horizon,
        config.n_action_steps,
        1,
        config.crop,
        0,
    )?;
    let off = (config.resolution - config.crop) / 2;
    let dist = |a: [f64; 3], b: [f64; 3]| (0..3).map(|j| (a[j] - b[j]).powi(2)).sum::<f64>().sqrt();
    let windows: Vec<usize> = (0..b.len()).step_by((b.len() / 64).max(1)).collect();
    if windows.is_empty() {
        return Ok((f64::NAN, f64::NAN));
    }
    let (obs, _) = b.gather(&windows, &vec![(off, off); windows.len()], device)?;
    let (mut currents, mut targets) = (vec![], vec![]);
    for &i in &windows {
        let (k, steps) = b.steps(i);
        let now = steps[config.n_obs_steps - 1];
        currents.push(valid[k].poses[now]);
        targets.push(valid[k].actions[now].0.position());
    }
    let pred = policy.predict_absolute_in_parts(&obs, &currents, config.data_parallel)?.actions;
    let (mut err, mut stay, count) = (0.0, 0.0, windows.len());
    for (w, (current, p)) in
        pred.chunks_exact(config.n_action_steps * 10).zip(currents.iter().zip(targets))
    {
        err += dist([w[0] as f64, w[1] as f64, w[2] as f64], p);
        stay += dist(current.position(), p);
    }
    Ok((err / count as f64, stay / count as f64))
}

/// One optimisation step of `metrics.jsonl`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepRecord {
    pub step: usize,
    pub loss: f64,
    /// Wall seconds of the step.
    pub seconds: f64,
}

/// Reads `metrics.jsonl` in step order, one record per step: a step that a resumed run did
/// again (after its last checkpoint) keeps the record written last.
pub fn read_metrics(path: &Path) -> Result<Vec<StepRecord>> {
    let text =
        std::fs::read_to_string(path).map_err(|source| Error::Io { path: path.into(), source })?;
    let mut steps = std::collections::BTreeMap::new();
    for (i, l) in text.lines().enumerate() {
        let bad = |reason: String| Error::Dataset {
            path: path.into(),
            reason: format!("line {}: {reason}", i + 1),
        };
        let v: serde_json::Value = serde_json::from_str(l).map_err(|e| bad(e.to_string()))?;
        match (v["step"].as_u64(), v["loss"].as_f64(), v["seconds"].as_f64()) {
            (Some(s), Some(loss), Some(seconds)) => {
                let step = s as usize;
                steps.insert(step, StepRecord { step, loss, seconds });
            }
            _ => return Err(bad("no step/loss/seconds".into())),
        }
    }
    Ok(steps.into_values().collect())
}

fn append_eval(dir: &Path, point: &EvalPoint) -> Result<()> {
    use std::io::Write;
    let path = dir.join("evals.jsonl");
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .map_err(|source| Error::Io { path: path.clone(), source })?;
    writeln!(f, "{}", serde_json::to_string(point).expect("serialisable"))
        .map_err(|source| Error::Io { path, source })
}

fn read_evals(dir: &Path) -> Vec<EvalPoint> {
    std::fs::read_to_string(dir.join("evals.jsonl"))
        .map(|t| t.lines().filter_map(|l| serde_json::from_str(l).ok()).collect())
        .unwrap_or_default()
}

/// Whether the last `patience` evaluations (success counts out of `episodes`, in step order)
/// all failed to beat the best before them; never with `patience` 0, nor before an evaluation
/// has reached a tenth of its episodes (a policy that has not started to succeed, one lucky
/// episode aside, has not stopped rising: it trains on, up to `--steps`).
pub fn stalled(successes: &[usize], episodes: usize, patience: usize) -> bool {
    if patience == 0 || successes.len() <= patience {
        return false;
    }
    let (before, last) = successes.split_at(successes.len() - patience);
    let best = before.iter().max().copied().unwrap_or(0);
    best > 0 && 10 * best >= episodes && last.iter().all(|&s| s <= best)
}

/// Refuses a folder that already holds a run of another configuration, then writes
/// `config.json` into it.
pub fn claim_dir(dir: &Path, config: &RunConfig) -> Result<()> {
    check_dir(dir, config)?;
    std::fs::create_dir_all(dir).map_err(|source| Error::Io { path: dir.into(), source })?;
    config.save(&dir.join("config.json"))
}

/// Refuses a run folder whose `config.json` is another configuration, naming the first field
/// that differs; a folder without one passes.
pub fn check_dir(dir: &Path, config: &RunConfig) -> Result<()> {
    let path = dir.join("config.json");
    if !path.is_file() {
        return Ok(());
    }
    let old = RunConfig::load(&path)?;
    if &old == config {
        return Ok(());
    }
    let json = |c: &RunConfig| serde_json::to_value(c).expect("a config serialises");
    let (a, b) = (json(&old), json(config));
    let field = a.as_object().and_then(|a| a.iter().find(|(k, v)| b.get(k.as_str()) != Some(v)));
    let field = field.map(|(k, v)| format!(", {k} {v} against {}", b[k.as_str()]));
    Err(Error::Invalid(format!(
        "{} holds a run of another configuration ({}{}); pick another --out or delete it",
        dir.display(),
        old.method(),
        field.unwrap_or_default()
    )))
}

/// Generate (unless `dataset` is given), train with evaluations, evaluate, and write the
/// report into `dir`. Returns the summary.
pub fn run(
    config: &RunConfig,
    dataset: Option<&Path>,
    dir: &Path,
    progress: bool,
) -> Result<Summary> {
    let wall = Instant::now();
    config.validate()?;
    let mut config = config.clone();
    let config = &mut config;
    // A file is read first: the run's configuration records what it trained on.
    let loaded = match dataset {
        Some(d) => {
            if !d.is_file() {
                return Err(Error::Dataset { path: d.into(), reason: "no such file".into() });
            }
            let (train, valid, ds) = load_trajectories(d, config)?;
            config.demos = train.len();
            config.dataset = Some(DatasetSource {
                path: d.to_path_buf(),
                env_name: ds.env_args["env_name"].as_str().unwrap_or("unknown").to_string(),
                train_demos: train.len(),
                valid_demos: valid.len(),
                train_steps: train.iter().map(Trajectory::len).sum(),
                env_args: ds.env_args,
            });
            Some((train, valid))
        }
        None => None,
    };
    let config = &*config;
    claim_dir(dir, config)?;
    let (generate_seconds, (train_set, valid_set)) = match loaded {
        Some(l) => (0.0, l),
        None => {
            let p = dir.join("demos.hdf5");
            let s = if p.is_file() { 0.0 } else { generate_demos(config, &p, progress)? };
            let (train, valid, _) = load_trajectories(&p, config)?;
            (s, (train, valid))
        }
    };
    let device = config.device.device();
    let builtin = dataset.is_none();
    // Offline metrics use the validation demos of a file, or its training demos when it has
    // none; with the built-in task (evaluated in closed loop) 16 training demos show the fit.
    let (offline_split, offline_set) = match (builtin, valid_set.is_empty()) {
        (true, _) => ("train", train_set.iter().take(16).cloned().collect()),
        (false, false) => ("valid", valid_set),
        (false, true) => ("train", train_set.clone()),
    };
    let episodes = config.eval_episodes;
    let on_eval = |step, policy: &Policy| {
        if !builtin || step == config.steps || read_evals(dir).iter().any(|e| e.step == step) {
            return Ok(());
        }
        let r = evaluate(policy, config, episodes, false, &bar(progress, 0, "evaluate"), &device)?;
        append_eval(
            dir,
            &EvalPoint { step, successes: r.success_count(), grasped: r.grasp_count(), episodes },
        )
    };
    let stop = || {
        let successes: Vec<usize> = read_evals(dir).iter().map(|e| e.successes).collect();
        builtin && stalled(&successes, config.eval_episodes, config.patience)
    };
    let trained: Trained = train(config, train_set, dir, progress, on_eval, stop)?;
    let start = Instant::now();
    let rollouts = if builtin {
        let b = bar(progress, 0, "evaluate");
        let r = evaluate(&trained.policy, config, episodes, true, &b, &device)?;
        b.finish();
        // After an early stop the last point is this policy's, evaluated on the same episodes.
        if read_evals(dir).last().is_none_or(|e| e.step != trained.steps) {
            append_eval(
                dir,
                &EvalPoint {
                    step: trained.steps,
                    successes: r.success_count(),
                    grasped: r.grasp_count(),
                    episodes,
                },
            )?;
        }
        r
    } else {
        Rollouts::default()
    };
    let eval_seconds = start.elapsed().as_secs_f64();
    let offline =
        (offline_action_error(&trained.policy, config, &offline_set, &device)?, offline_split);
    let latency = chunk_latency(&trained.policy, config, 5, &device)?;
    let metrics = read_metrics(&dir.join("metrics.jsonl"))?;
    let summary = summarise(
        config,
        dir,
        &metrics,
        &trained,
        &rollouts,
        generate_seconds,
        eval_seconds,
        latency,
        wall.elapsed().as_secs_f64(),
    )?;
    write_report(dir, &metrics, &summary, &rollouts, config, offline)?;
    Ok(summary)
}

#[allow(clippy::too_many_arguments)]
fn summarise(
    config: &RunConfig,
    dir: &Path,
    metrics: &[StepRecord],
    trained: &Trained,
    r: &Rollouts,
    generate_seconds: f64,
    eval_seconds: f64,
    latency: f64,
    wall: f64,
) -> Result<Summary> {
    let tail = &metrics[metrics.len().saturating_sub(50)..];
    let final_loss = tail.iter().map(|m| m.loss).sum::<f64>() / tail.len().max(1) as f64;
    let ok: Vec<usize> =
        r.lengths.iter().zip(&r.successes).filter(|(_, &s)| s).map(|(&l, _)| l).collect();
    let calls = r.calls.len().max(1) as f64;
    Ok(Summary {
        method: config.method(),
        task: config.task.to_string(),
        seed: config.seed,
        demos: config.demos,
        success_rate: r.success_rate(),
        success_ci95: wilson_95(r.success_count(), r.successes.len()),
        successes: r.success_count(),
        grasped: r.grasp_count(),
        failed_grasps: r.failed_grasps(),
        closing_places: r.closing_places(),
        placements: r.placements(&config.task),
        episodes: r.successes.len(),
        mean_episode_length: r.lengths.iter().sum::<usize>() as f64 / r.lengths.len().max(1) as f64,
        mean_success_length: (!ok.is_empty())
            .then(|| ok.iter().sum::<usize>() as f64 / ok.len() as f64),
        evaluations: read_evals(dir),
        train_steps: trained.steps,
        final_loss,
        generate_seconds,
        train_seconds: metrics.iter().filter(|m| m.step <= trained.steps).map(|m| m.seconds).sum(),
        eval_seconds,
        chunk_latency_seconds: latency,
        batched_call_seconds: r.calls.iter().map(|c| c.1).sum::<f64>() / calls,
        batched_call_size: r.calls.iter().map(|c| c.0 as f64).sum::<f64>() / calls,
        parameters: trained.policy.num_params(),
        repaired_rotations: r.repaired_rotations,
        wall_seconds: wall,
        dataset: config.dataset.clone(),
    })
}

/// Writes summary.json, summary.md, loss.png, and (after closed-loop evaluations)
/// success.png and rollout.gif.
pub fn write_report(
    dir: &Path,
    metrics: &[StepRecord],
    s: &Summary,
    r: &Rollouts,
    config: &RunConfig,
    offline: ((f64, f64), &str),
) -> Result<()> {
    let ((e, stay), split) = offline;
    let mut json = serde_json::to_value(s).expect("serialisable");
    json["offline_position_error_m"] = serde_json::json!(e);
    json["offline_stay_put_error_m"] = serde_json::json!(stay);
    json["offline_split"] = serde_json::json!(split);
    write_atomic(
        &dir.join("summary.json"),
        serde_json::to_string_pretty(&json).expect("json").as_bytes(),
    )?;
    let mut md = s.markdown();
    md.push_str(&format!(
        "\nOffline: mean position error of the first executed action on the {split} demos: {e:.4} m (staying put: {stay:.4} m)\n"
    ));
    write_atomic(&dir.join("summary.md"), md.as_bytes())?;
    let window = 25.max(metrics.len() / 100);
    let smooth: Vec<(f64, f64)> = metrics
        .chunks(window)
        .map(|c| {
            (
                c.iter().map(|m| m.step as f64).sum::<f64>() / c.len() as f64,
                c.iter().map(|m| m.loss).sum::<f64>() / c.len() as f64,
            )
        })
        .collect();
    line_chart(
        &dir.join("loss.png"),
        &format!("training loss, {}", s.method),
        "step",
        &format!("loss (mean of {window} steps)"),
        &[Series { label: "denoising MSE".into(), points: smooth }],
        YAxis::Log,
    )?;
    let share = |count: fn(&EvalPoint) -> usize| -> Vec<(f64, f64)> {
        let pct = |e: &EvalPoint| 100.0 * count(e) as f64 / e.episodes.max(1) as f64;
        s.evaluations.iter().map(|e| (e.step as f64, pct(e))).collect()
    };
    if !s.evaluations.is_empty() {
        line_chart(
            &dir.join("success.png"),
            &format!("success over training, {} {}", s.method, s.task),
            "step",
            &format!("% of {} episodes", config.eval_episodes),
            &[
                Series { label: "success".into(), points: share(|e| e.successes) },
                Series { label: "grasped a cube".into(), points: share(|e| e.grasped) },
            ],
            YAxis::Fixed(0.0, 100.0),
        )?;
    }
    if !r.frames.is_empty() {
        crate::report::gif::save_rollout(
            &dir.join("rollout.gif"),
            config.resolution,
            &r.frames,
            3,
            8,
        )?;
    }
    Ok(())
}

/// Evaluates a checkpoint folder on `device` (its config and normalisers come from the
/// checkpoint, with `adjust` applied: evaluation-time settings); writes nothing.
pub fn eval_checkpoint(
    ckpt: &Path,
    episodes: Option<usize>,
    device: crate::config::DeviceKind,
    adjust: impl FnOnce(&mut RunConfig),
    progress: bool,
) -> Result<(RunConfig, Rollouts, f64)> {
    let d = device.device();
    let (config, policy) = crate::train::load_checkpoint_as(ckpt, &d, |c| {
        adjust(c);
        c.device = device;
    })?;
    let n = episodes.unwrap_or(config.eval_episodes);
    let b = bar(progress, 0, "evaluate");
    let r = evaluate(&policy, &config, n, false, &b, &d)?;
    b.finish();
    let latency = chunk_latency(&policy, &config, 3, &d)?;
    Ok((config, r, latency))
}

/// The checkpoint a path names: a `step-N` folder itself, or a run folder's `latest`.
pub fn resolve_checkpoint(path: &Path) -> Result<PathBuf> {
    if path.join("config.json").is_file() && path.join("ema.bpk").is_file() {
        return Ok(path.to_path_buf());
    }
    let latest = path.join("latest");
    let name = std::fs::read_to_string(&latest).map_err(|_| {
        Error::Invalid(format!(
            "{}: neither a checkpoint nor a run folder with a 'latest' checkpoint",
            path.display()
        ))
    })?;
    Ok(path.join(name.trim()))
}

#[cfg(test)]
mod tests {
    use super::{read_metrics, stalled, StepRecord};

    #[test]
    fn metrics_keep_the_last_record_of_a_step_done_again_after_a_resume() {
        let path = std::env::temp_dir().join(format!("equi-metrics-{}.jsonl", std::process::id()));
        let line =
            |s: usize, l: f64| format!("{{\"step\": {s}, \"loss\": {l}, \"seconds\": 0.5}}\n");
        let text = [line(1, 1.0), line(2, 2.0), line(3, 3.0), line(2, 4.0), line(3, 5.0)].concat();
        std::fs::write(&path, text).unwrap();
        let r = |step, loss| StepRecord { step, loss, seconds: 0.5 };
        assert_eq!(read_metrics(&path).unwrap(), [r(1, 1.0), r(2, 4.0), r(3, 5.0)]);
        std::fs::write(&path, format!("{}{{\"step\": 2, \"loss\": 1.0}}\n", line(1, 1.0))).unwrap();
        let e = read_metrics(&path).unwrap_err().to_string();
        std::fs::remove_file(&path).unwrap();
        assert!(e.contains("line 2") && e.contains("seconds"), "{e}");
    }

    #[test]
    fn training_stalls_after_patience_evaluations_without_a_new_best() {
        assert!(!stalled(&[10, 20, 20, 20], 50, 0), "patience 0 never stops");
        assert!(stalled(&[10, 20, 20, 19], 50, 2), "two evaluations at or under the best 20");
        assert!(!stalled(&[10, 20, 19, 21], 50, 2), "21 beats the best before it");
        assert!(!stalled(&[10, 20, 20], 50, 2), "the first evaluation has nothing to beat");
        assert!(stalled(&[30, 10, 5], 50, 2));
        assert!(!stalled(&[0, 0, 0, 0, 0], 50, 2), "no success yet: not stalled");
        assert!(!stalled(&[0, 0, 1, 0, 0], 50, 2), "one success of 50 is not a start");
        assert!(!stalled(&[0, 4, 1, 4], 50, 2), "under a tenth of the episodes");
        assert!(stalled(&[0, 5, 1, 5], 50, 2), "a tenth of the episodes starts the count");
        assert!(stalled(&[0, 1, 1, 1], 10, 2), "1 of 10 is a tenth");
    }
}
