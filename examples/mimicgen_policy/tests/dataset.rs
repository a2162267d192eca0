//! robomimic/MimicGen HDF5 files: round trips of generated demos, the h5py-written fixtures
//! (`tests/fixtures/make_fixtures.py`), and bad input with errors naming file, demo and key.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use mimicgen_policy::dataset::generate::generate;
use mimicgen_policy::dataset::{hdf5, keys, ActionFormat, Array, ArrayData, Dataset, Trajectory};
use mimicgen_policy::sim::{EnvConfig, Level, Task, TaskKind};
use serde_json::Value;

/// The crate's folder, read when the test runs (cargo sets it then), so a binary built from
/// another checkout in a shared target folder reads this checkout's fixtures.
fn manifest_dir() -> String {
    std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").into())
}

fn fixture(name: &str) -> PathBuf {
    Path::new(&manifest_dir()).join("tests/fixtures").join(name)
}

fn expected() -> Value {
    serde_json::from_str(&std::fs::read_to_string(fixture("expected.json")).unwrap()).unwrap()
}

/// A fresh folder under the system's temporary folder, removed when dropped.
struct TmpDir(PathBuf);

impl std::ops::Deref for TmpDir {
    type Target = Path;

    fn deref(&self) -> &Path {
        &self.0
    }
}

impl Drop for TmpDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn tmp_dir(tag: &str) -> TmpDir {
    let d = std::env::temp_dir().join(format!("equi-dataset-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    TmpDir(d)
}

fn small() -> Dataset {
    let cfg = EnvConfig::new(Task { kind: TaskKind::Stack, level: Level::D1 }, 24);
    generate(cfg, 3, 7, 0.34, || {})
}

fn error_of<T: std::fmt::Debug>(r: mimicgen_policy::Result<T>) -> String {
    r.expect_err("bad input must be an error").to_string()
}

#[test]
fn generated_demos_round_trip_through_hdf5() {
    let ds = small();
    assert_eq!(ds.demos.len(), 3);
    assert_eq!(ds.masks["train"], ["demo_0", "demo_1"]);
    assert_eq!(ds.masks["valid"], ["demo_2"]);
    let dir = tmp_dir("round-trip");
    let path = dir.join("stack.hdf5");
    hdf5::write(&path, &ds).unwrap();
    assert!(!dir.join("stack.hdf5.tmp").exists(), "the temporary file is renamed away");
    let back = hdf5::read(&path).unwrap();
    assert_eq!(back, ds);
    assert_eq!(ActionFormat::detect(&back), ActionFormat::Absolute7);
    let demo = &back.demos[0];
    assert_eq!(demo.obs[keys::IN_HAND].shape, [demo.len(), 24, 24, 3]);
    assert_eq!(demo.obs[keys::EXTERNAL].dtype(), "uint8");
    // Recorded actions are the absolute targets the trajectory reads back.
    let t = Trajectory::from_demo(&path, demo, ActionFormat::Absolute7, 24, true).unwrap();
    assert_eq!(t.len(), demo.len());
    assert_eq!(t.external.as_ref().unwrap().len(), t.in_hand.len());
}

fn image_value(demo: usize, t: usize, r: usize, c: usize, ch: usize, cam: usize) -> u8 {
    ((t * 7 + r * 3 + c * 5 + ch * 11 + demo * 13 + cam * 101) % 256) as u8
}

#[test]
fn the_h5py_osc_delta_fixture_reads_with_the_right_values() {
    let path = fixture("osc_delta.hdf5");
    let ds = hdf5::read(&path).unwrap();
    let names: Vec<&str> = ds.demos.iter().map(|d| d.name.as_str()).collect();
    assert_eq!(names, ["demo_0", "demo_1", "demo_10"], "demos sorted by index");
    assert_eq!(ds.demos.iter().map(|d| d.len()).collect::<Vec<_>>(), [5, 7, 4]);
    assert_eq!(ds.masks["train"], ["demo_0", "demo_10"], "fixed-length byte strings");
    assert_eq!(ds.masks["valid"], ["demo_1"]);
    assert_eq!(ds.split("train"), [0, 2]);
    assert_eq!(ds.env_args["env_name"], "Stack_D1");
    assert_eq!(ActionFormat::detect(&ds), ActionFormat::OscDelta);
    let exp = expected();
    for (k, demo) in ds.demos.iter().enumerate() {
        let d: usize = demo.name.trim_start_matches("demo_").parse().unwrap();
        // gzip-compressed, chunked images: every byte.
        for (cam, key) in [keys::IN_HAND, keys::EXTERNAL].into_iter().enumerate() {
            let img = demo.obs[key].as_u8().unwrap();
            assert_eq!(demo.obs[key].shape, [demo.len(), 16, 16, 3]);
            for (i, &v) in img.iter().enumerate() {
                let (t, r, c, ch) = (i / 768, i / 48 % 16, i / 3 % 16, i % 3);
                assert_eq!(v, image_value(d, t, r, c, ch, cam), "{key} demo {d} byte {i}");
            }
        }
        // float32 observations are read as their float64 values.
        let object = demo.obs["object"].as_f64().unwrap();
        assert!(object.iter().enumerate().all(|(i, &v)| v == i as f64 / 8.0));
        assert_eq!(demo.states.as_ref().unwrap().shape, [demo.len(), 11]);
        let t = Trajectory::from_demo(&path, demo, ActionFormat::OscDelta, 16, false).unwrap();
        let e = &exp[format!("osc/{}", demo.name)];
        for (step, (pose, grip)) in t.actions.iter().enumerate() {
            let want = &e["targets"][step];
            let p = pose.position();
            let m = pose.matrix3();
            for i in 0..3 {
                assert!(
                    (p[i] - want["pos"][i].as_f64().unwrap()).abs() < 1e-9,
                    "{} step {step}",
                    demo.name
                );
                for j in 0..3 {
                    let w = want["rot"][i][j].as_f64().unwrap();
                    assert!((m[(i, j)] - w).abs() < 1e-9, "{} step {step} R[{i}][{j}]", demo.name);
                }
            }
            assert_eq!(*grip, want["gripper"].as_f64().unwrap());
        }
        let _ = k;
    }
}

#[test]
fn the_h5py_abs10_fixture_reads_float32_actions_and_vlen_masks() {
    let path = fixture("abs10.hdf5");
    let ds = hdf5::read(&path).unwrap();
    assert_eq!(ActionFormat::detect(&ds), ActionFormat::Absolute10);
    assert_eq!(ds.masks["train"], ["demo_0"]);
    assert_eq!(ds.masks["valid"], ["demo_1"]);
    let exp = expected();
    for demo in &ds.demos {
        let want = &exp[format!("abs10/{}", demo.name)]["actions"];
        let t = Trajectory::from_demo(&path, demo, ActionFormat::Absolute10, 16, true).unwrap();
        for (step, (pose, grip)) in t.actions.iter().enumerate() {
            let a = pose.action10(*grip);
            for (i, v) in a.iter().enumerate() {
                let w = want[step][i].as_f64().unwrap();
                assert!((v - w).abs() < 1e-6, "{} step {step} [{i}]: {v} vs {w}", demo.name);
            }
        }
    }
}

#[test]
fn missing_truncated_and_non_hdf5_files_are_clear_errors() {
    let dir = tmp_dir("bad-files");
    let e = error_of(hdf5::read(&dir.join("nope.hdf5")));
    assert!(e.contains("nope.hdf5") && e.contains("no such file"), "{e}");
    let text = dir.join("notes.hdf5");
    std::fs::write(&text, "not an hdf5 file").unwrap();
    let e = error_of(hdf5::read(&text));
    assert!(e.contains("notes.hdf5") && e.contains("not a readable HDF5 file"), "{e}");
    let bytes = std::fs::read(fixture("osc_delta.hdf5")).unwrap();
    let cut = dir.join("truncated.hdf5");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = error_of(hdf5::read(&cut));
    assert!(e.contains("truncated.hdf5"), "{e}");
}

fn write_and_read(tag: &str, ds: &Dataset) -> String {
    let dir = tmp_dir(tag);
    let path = dir.join(format!("{tag}.hdf5"));
    hdf5::write(&path, ds).unwrap();
    error_of(hdf5::read(&path))
}

#[test]
fn inconsistent_lengths_and_nan_actions_name_the_demo_and_key() {
    let mut ds = small();
    let demo = &mut ds.demos[1];
    let n = demo.len();
    demo.obs.insert(keys::EEF_POS.into(), Array::f64(vec![n - 1, 3], vec![0.0; (n - 1) * 3]));
    let e = write_and_read("short", &ds);
    assert!(e.contains("data/demo_1/obs/robot0_eef_pos") && e.contains("inconsistent"), "{e}");

    let mut ds = small();
    if let ArrayData::F64(v) = &mut ds.demos[2].actions.data {
        v[7 * 4 + 2] = f64::NAN;
    }
    let e = write_and_read("nan", &ds);
    assert!(e.contains("data/demo_2/actions") && e.contains("step 4, index 2"), "{e}");
}

#[test]
fn a_missing_key_or_a_wrong_image_size_names_the_demo_and_key() {
    let path = fixture("osc_delta.hdf5");
    let ds = hdf5::read(&path).unwrap();
    let e = error_of(Trajectory::from_demo(&path, &ds.demos[1], ActionFormat::OscDelta, 84, false));
    assert!(
        e.contains("osc_delta.hdf5") && e.contains("data/demo_1/obs/robot0_eye_in_hand_image"),
        "{e}"
    );
    assert!(e.contains("[7, 16, 16, 3]") && e.contains("[N, 84, 84, 3]"), "{e}");
    let mut demo = ds.demos[2].clone();
    demo.obs.remove(keys::EEF_QUAT);
    let e = error_of(Trajectory::from_demo(&path, &demo, ActionFormat::OscDelta, 16, false));
    assert!(
        e.contains("data/demo_10") && e.contains("missing observation key obs/robot0_eef_quat"),
        "{e}"
    );
    let e =
        error_of(Trajectory::from_demo(&path, &ds.demos[0], ActionFormat::Absolute10, 16, false));
    assert!(e.contains("data/demo_0/actions") && e.contains("[5, 7]"), "{e}");
}

#[test]
fn a_failed_write_leaves_the_existing_file_and_no_temporary() {
    let dir = tmp_dir("atomic");
    let path = dir.join("keep.hdf5");
    let good = small();
    hdf5::write(&path, &good).unwrap();
    let mut bad = good.clone();
    // An array whose shape disagrees with its values cannot be written.
    bad.demos[0]
        .obs
        .insert("broken".into(), Array { shape: vec![3, 2], data: ArrayData::F64(vec![0.0; 5]) });
    bad.masks = BTreeMap::new();
    assert!(hdf5::write(&path, &bad).is_err());
    assert!(!dir.join("keep.hdf5.tmp").exists());
    assert_eq!(hdf5::read(&path).unwrap(), good, "the earlier file is intact");
}
