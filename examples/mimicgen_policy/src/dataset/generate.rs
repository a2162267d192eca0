//! Demonstrations from the scripted experts, recorded in robomimic's layout.

use std::collections::BTreeMap;

use rayon::prelude::*;

use super::demo::{keys, Array, Dataset, Demo};
use super::trajectory::builtin_env_args;
use crate::expert::Expert;
use crate::sim::{Env, EnvConfig};

/// Per observation key: shape of one step, and the bytes or floats of every step.
type Rows<'a> = BTreeMap<&'a str, (Vec<usize>, Vec<u8>, Vec<f64>)>;

/// One expert episode: the recorded demo (observations before each action) and its outcome.
pub struct Episode {
    /// The demo, named `demo_<seed>` until renumbered.
    pub demo: Demo,
    /// Whether the task succeeded before the step limit.
    pub success: bool,
}

/// Runs the expert on episode `seed`; records observations only when `record` (success rates
/// are cheaper without rendering).
pub fn expert_episode(config: EnvConfig, seed: u64, record: bool) -> Episode {
    let mut env = Env::new(config, seed);
    let mut expert = Expert::new(&config.task, &env.world, seed);
    let mut rows: Rows<'_> = BTreeMap::new();
    let mut actions = Vec::new();
    let mut states = Vec::new();
    while !env.done() {
        if record {
            let o = env.observe();
            let n = config.in_hand.resolution;
            push_u8(&mut rows, keys::IN_HAND, &[n, n, 3], &o.in_hand);
            if let (Some(img), Some(cam)) = (&o.external, config.external) {
                let m = cam.resolution;
                push_u8(&mut rows, keys::EXTERNAL, &[m, m, 3], img);
            }
            push_f64(&mut rows, keys::EEF_POS, &o.eef_pos);
            push_f64(&mut rows, keys::EEF_QUAT, &o.eef_quat);
            push_f64(&mut rows, keys::GRIPPER_QPOS, &o.gripper_qpos);
            states.extend(env.state());
        }
        let (target, grip) = expert.act(&env.world);
        actions.extend(target.action7(grip));
        env.step(&target, grip);
    }
    let n = env.steps;
    let obs = rows
        .into_iter()
        .map(|(k, (shape, bytes, floats))| {
            let mut full = vec![n];
            full.extend(shape);
            let a =
                if bytes.is_empty() { Array::f64(full, floats) } else { Array::u8(full, bytes) };
            (k.to_string(), a)
        })
        .collect();
    let state_dim = env.state().len();
    let demo = Demo {
        name: format!("demo_{seed}"),
        actions: Array::f64(vec![n, 7], actions),
        obs,
        states: record.then(|| Array::f64(vec![n, state_dim], states)),
    };
    Episode { demo, success: env.success }
}

fn push_u8<'a>(rows: &mut Rows<'a>, key: &'a str, shape: &[usize], v: &[u8]) {
    let e = rows.entry(key).or_insert_with(|| (shape.to_vec(), vec![], vec![]));
    e.1.extend_from_slice(v);
}

fn push_f64<'a>(rows: &mut Rows<'a>, key: &'a str, v: &[f64]) {
    let e = rows.entry(key).or_insert_with(|| (vec![v.len()], vec![], vec![]));
    e.2.extend_from_slice(v);
}

/// Expert success over episodes `seeds` (no rendering).
pub fn expert_success_rate(config: EnvConfig, seeds: std::ops::Range<u64>) -> (usize, usize) {
    let n = seeds.end - seeds.start;
    let ok = seeds.into_par_iter().filter(|&s| expert_episode(config, s, false).success).count();
    (ok, n as usize)
}

/// `n` successful demos from episodes `seed, seed + 1, ...` (failed episodes are skipped, as
/// MimicGen keeps only successes), renamed `demo_0..n`, with a `valid` mask of about
/// `valid_fraction` of them and `train` the rest. `progress` is called with each kept demo.
pub fn generate(
    config: EnvConfig,
    n: usize,
    seed: u64,
    valid_fraction: f64,
    progress: impl Fn() + Sync,
) -> Dataset {
    let mut demos = Vec::with_capacity(n);
    let mut next = seed;
    while demos.len() < n {
        let want = n - demos.len();
        let batch: Vec<Episode> = (next..next + want as u64)
            .into_par_iter()
            .map(|s| {
                let e = expert_episode(config, s, true);
                if e.success {
                    progress();
                }
                e
            })
            .collect();
        next += want as u64;
        demos.extend(batch.into_iter().filter(|e| e.success).map(|e| e.demo));
    }
    for (i, d) in demos.iter_mut().enumerate() {
        d.name = format!("demo_{i}");
    }
    let n_valid = ((n as f64) * valid_fraction).round() as usize;
    let names: Vec<String> = demos.iter().map(|d| d.name.clone()).collect();
    let masks = BTreeMap::from([
        ("train".to_string(), names[..n - n_valid].to_vec()),
        ("valid".to_string(), names[n - n_valid..].to_vec()),
    ]);
    Dataset { env_args: builtin_env_args(&config), demos, masks }
}
