//! Demonstrations from the scripted experts, recorded in robomimic's layout.

use std::collections::BTreeMap;

use rayon::prelude::*;

use super::demo::{keys, Array, Dataset, Demo};
use super::trajectory::builtin_env_args;
use crate::expert::Expert;
use crate::sim::{Closing, Env, EnvConfig};

/// Per observation key: shape of one step, and the bytes or floats of every step.
type Rows<'a> = BTreeMap<&'a str, (Vec<usize>, Vec<u8>, Vec<f64>)>;

/// Steps recorded past a success, at most.
pub const TAIL_STEPS: usize = 12;

/// One expert episode: the recorded demo (observations before each action) and its outcome.
pub struct Episode {
    /// The demo, named `demo_<seed>` until renumbered.
    pub demo: Demo,
    /// Whether the task succeeded before the step limit.
    pub success: bool,
    /// The closings on a cube before the episode ended.
    pub closings: Vec<Closing>,
}

/// Runs the [perturbed](Expert::perturbed) expert on episode `seed`; records its clean actions,
/// and observations only when `record` (success rates are cheaper without rendering).
///
/// A successful demonstration goes on to the end of the expert's script (the rest of the
/// release and the retreat), at most [`TAIL_STEPS`] steps past the success. Ending at the
/// success step would leave one opening command per Stack demonstration, too rare for a policy
/// to learn when to let go.
pub fn expert_episode(config: EnvConfig, seed: u64, record: bool) -> Episode {
    let mut env = Env::new(config, seed);
    let mut expert = Expert::new(&config.task, &env.world, seed).perturbed(seed);
    let mut rows: Rows<'_> = BTreeMap::new();
    let mut actions = Vec::new();
    let mut states = Vec::new();
    let mut tail = 0;
    while !env.done() || (env.success && !expert.done() && tail < TAIL_STEPS) {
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
        let executed = expert.executed();
        if env.done() {
            // Past the success (an evaluation episode would have stopped): the world alone.
            env.world.step(&executed, grip);
            tail += 1;
        } else {
            env.step(&executed, grip);
        }
    }
    let n = env.steps + tail;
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
    Episode { demo, success: env.success, closings: env.closings }
}

fn push_u8<'a>(rows: &mut Rows<'a>, key: &'a str, shape: &[usize], v: &[u8]) {
    let e = rows.entry(key).or_insert_with(|| (shape.to_vec(), vec![], vec![]));
    e.1.extend_from_slice(v);
}

fn push_f64<'a>(rows: &mut Rows<'a>, key: &'a str, v: &[f64]) {
    let e = rows.entry(key).or_insert_with(|| (vec![v.len()], vec![], vec![]));
    e.2.extend_from_slice(v);
}

/// Expert successes over episodes `seeds` (no rendering), and every episode's closings.
pub fn expert_outcomes(config: EnvConfig, seeds: std::ops::Range<u64>) -> (usize, Vec<Closing>) {
    let episodes: Vec<Episode> =
        seeds.into_par_iter().map(|s| expert_episode(config, s, false)).collect();
    let ok = episodes.iter().filter(|e| e.success).count();
    (ok, episodes.into_iter().flat_map(|e| e.closings).collect())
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::{Level, Task, TaskKind};

    #[test]
    fn a_stack_demo_records_the_release_and_the_retreat() {
        let task = Task { kind: TaskKind::Stack, level: Level::D1 };
        let config = EnvConfig::new(task, 16);
        for seed in 0..4 {
            let e = expert_episode(config, seed, true);
            assert!(e.success, "seed {seed}");
            let actions = e.demo.actions.as_f64().unwrap();
            let n = actions.len() / 7;
            let states = e.demo.states.as_ref().unwrap().as_f64().unwrap();
            assert_eq!(states.len() % n, 0);
            let held = |t: usize| states[(t + 1) * (states.len() / n) - 1] >= 0.0;
            // The last step that held a cube, then at least 3 recorded steps with the gripper
            // open: the release and the retreat, not only the success step.
            let last_held = (0..n).rev().find(|&t| held(t)).unwrap();
            let open_after = (last_held..n).filter(|&t| actions[t * 7 + 6] < 0.0).count();
            assert!(open_after >= 3, "seed {seed}: {open_after} opening steps after the grasp");
            assert!(n - last_held <= TAIL_STEPS + 1, "seed {seed}");
        }
    }
}
