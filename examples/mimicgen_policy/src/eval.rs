//! Closed-loop evaluation: all episodes step together in a [`VecEnv`], and the policy is called
//! once per chunk for every running episode at once (encoder once, then all denoising steps).
//! Each episode keeps the last `n_obs_steps` observations; at the start the first one is
//! repeated, as Diffusion Policy pads.

use std::collections::VecDeque;
use std::time::Instant;

use burn::tensor::{Device, Tensor, TensorData};
use diffusion::policy::{ObservationBatch, SamplingWeights};
use equi_core::se3::Pose;

use crate::config::{ObservationKind, RunConfig};
use crate::dataset::batches::crop_planes;
use crate::dataset::sampler::{gripper_state, push_chw, GRIPPER_STATE};
use crate::error::{Error, Result};
use crate::policy::{with_sampling_weights, Policy};
use crate::report::summary::{ClosingPlaces, FailedGrasps, Placements};
use crate::sim::{Closing, Observation, Release, Task, VecEnv};

/// Evaluation episodes use seeds from here on, apart from the demonstrations' seeds.
pub const EVAL_SEED_OFFSET: u64 = 1_000_000;

/// The outcome of an evaluation.
#[derive(Clone, Debug, Default)]
pub struct Rollouts {
    /// Success per episode.
    pub successes: Vec<bool>,
    /// Whether each episode grasped a cube at some step.
    pub grasps: Vec<bool>,
    /// Every episode's closings on a cube, held or not.
    pub closings: Vec<Closing>,
    /// Every episode's grasped cubes, in order.
    pub picks: Vec<usize>,
    /// Every episode's releases of a held cube.
    pub releases: Vec<Release>,
    /// Steps per episode.
    pub lengths: Vec<usize>,
    /// Seconds of each batched policy call, with its batch size.
    pub calls: Vec<(usize, f64)>,
    /// Sampled rotations that could not be decoded and were replaced by "no turn".
    pub repaired_rotations: usize,
    /// Episode 0's frames (eye-in-hand, external), `n x n x 3` each, if recorded.
    pub frames: Vec<(Vec<u8>, Vec<u8>)>,
}

impl Rollouts {
    /// Successful episodes.
    pub fn success_count(&self) -> usize {
        self.successes.iter().filter(|&&s| s).count()
    }

    /// Episodes that grasped a cube at some step.
    pub fn grasp_count(&self) -> usize {
        self.grasps.iter().filter(|&&g| g).count()
    }

    /// The closings on a cube that held nothing, counted by failed test.
    pub fn failed_grasps(&self) -> FailedGrasps {
        FailedGrasps::count(&self.closings)
    }

    /// Where the closings held a cube or missed it off centre.
    pub fn closing_places(&self) -> ClosingPlaces {
        ClosingPlaces::of(&self.closings)
    }

    /// Releases on and beside their targets, and grasps of cubes `task` does not move.
    pub fn placements(&self, task: &Task) -> Placements {
        Placements::count(task, &self.picks, &self.releases)
    }

    /// Success rate in [0, 1].
    pub fn success_rate(&self) -> f64 {
        self.success_count() as f64 / self.successes.len().max(1) as f64
    }
}

/// The policy input for a batch of observation histories (oldest first): images `[B, n_obs, C,
/// crop, crop]` (centre crop) and proprioception `[B, n_obs, P]`, plus the current poses.
pub fn observation_batch(
    config: &RunConfig,
    histories: &[&VecDeque<Observation>],
    device: &Device,
) -> Result<(ObservationBatch, Vec<Pose>)> {
    let (n, s) = (config.resolution, config.crop);
    let off = (n - s) / 2;
    let proprio_rep = config.proprio.representation();
    let (mut images, mut proprio, mut currents) = (vec![], vec![], vec![]);
    for h in histories {
        for o in h.iter() {
            let mut planes = Vec::with_capacity(config.channels() * n * n);
            push_chw(&mut planes, &o.in_hand);
            if config.observation == ObservationKind::InHandExternal {
                let ext = o
                    .external
                    .as_ref()
                    .ok_or_else(|| Error::Invalid("the external camera is not rendered".into()))?;
                push_chw(&mut planes, ext);
            }
            images.extend(crop_planes(&planes, n, s, off, off));
        }
        let poses: Vec<Pose> = h.iter().map(Observation::eef_pose).collect();
        let gripper: Vec<f64> = h
            .iter()
            .zip(&poses)
            .flat_map(|(o, pose)| gripper_state(o.gripper_qpos, pose))
            .collect();
        let p = proprio_rep
            .encode(&poses, &gripper, GRIPPER_STATE)
            .map_err(|e| Error::Invalid(format!("proprioception: {e}")))?;
        proprio.extend(p.into_iter().map(|v| v as f32));
        currents.push(*poses.last().expect("a non-empty history"));
    }
    let (b, o, c) = (histories.len(), config.n_obs_steps, config.channels());
    let p = proprio.len() / (b * o);
    Ok((
        ObservationBatch {
            images: Tensor::from_data(TensorData::new(images, [b, o, c, s, s]), device),
            proprio: Tensor::from_data(TensorData::new(proprio, [b, o, p]), device),
        },
        currents,
    ))
}

/// Runs `episodes` episodes (seeds `EVAL_SEED_OFFSET + seed + i`) of the configured task with
/// `policy`, recording episode 0's frames when `record`. The sampler's noise is seeded too, so
/// a checkpoint evaluates the same after training and alone. The weights are laid out once
/// for every chunk ([`with_sampling_weights`]).
pub fn evaluate(
    policy: &Policy,
    config: &RunConfig,
    episodes: usize,
    record: bool,
    bar: &indicatif::ProgressBar,
    device: &Device,
) -> Result<Rollouts> {
    if episodes == 0 {
        return Err(Error::Invalid("evaluation needs at least 1 episode, got 0".into()));
    }
    with_sampling_weights(policy, |weights| {
        rollouts(policy, weights, config, episodes, record, bar, device)
    })
}

/// [`evaluate`] with the weights laid out.
fn rollouts(
    policy: &Policy,
    weights: &SamplingWeights,
    config: &RunConfig,
    episodes: usize,
    record: bool,
    bar: &indicatif::ProgressBar,
    device: &Device,
) -> Result<Rollouts> {
    let mut env_config = config.env();
    if record && env_config.external.is_none() {
        env_config.external = Some(crate::render::CameraConfig {
            samples: config.render_samples,
            ..crate::render::CameraConfig::new(config.resolution, 60.0)
        });
    }
    let base = EVAL_SEED_OFFSET + config.seed;
    device.seed(base);
    let mut envs = VecEnv::new(env_config, base..base + episodes as u64);
    let mut histories: Vec<VecDeque<Observation>> = vec![VecDeque::new(); episodes];
    let mut chunks: Vec<Vec<(Pose, f64)>> = vec![vec![]; episodes];
    let mut out = Rollouts::default();
    let max = config.task.max_steps();
    bar.set_length(max as u64);
    for t in 0..max {
        if envs.all_done() {
            break;
        }
        let obs = envs.observe();
        for (h, o) in histories.iter_mut().zip(obs) {
            while h.len() < config.n_obs_steps {
                h.push_back(o.clone());
            }
            h.push_back(o);
            h.pop_front();
        }
        if record && !envs.envs[0].done() {
            let o = histories[0].back().expect("observed");
            out.frames.push((o.in_hand.clone(), o.external.clone().unwrap_or_default()));
        }
        let active: Vec<usize> = (0..episodes).filter(|&i| !envs.envs[i].done()).collect();
        let replan: Vec<usize> = active.iter().copied().filter(|&i| chunks[i].is_empty()).collect();
        if !replan.is_empty() {
            let start = Instant::now();
            let hs: Vec<&VecDeque<Observation>> = replan.iter().map(|&i| &histories[i]).collect();
            let (batch, currents) = observation_batch(config, &hs, device)?;
            let chunk =
                policy.predict_absolute_with(weights, &batch, &currents, config.data_parallel)?;
            out.calls.push((replan.len(), start.elapsed().as_secs_f64()));
            out.repaired_rotations += chunk.repaired_rotations;
            let flat = chunk.actions;
            for (k, &i) in replan.iter().enumerate() {
                let per = config.n_action_steps * 10;
                chunks[i] = flat[k * per..(k + 1) * per]
                    .chunks_exact(10)
                    .rev()
                    .map(|a| {
                        let v: Vec<f64> = a.iter().map(|&x| x as f64).collect();
                        Pose::from_action10(&v)
                            .map_err(|e| Error::Invalid(format!("policy action: {e}")))
                    })
                    .collect::<Result<_>>()?;
            }
        }
        let actions: Vec<(Pose, f64)> = (0..episodes)
            .map(|i| chunks[i].pop().unwrap_or_else(|| (envs.envs[i].world.gripper.pose(), -1.0)))
            .collect();
        envs.step(&actions);
        bar.set_position(t as u64 + 1);
        let done = envs.envs.iter().filter(|e| e.success).count();
        bar.set_message(format!("{done}/{episodes} succeeded"));
    }
    out.successes = envs.envs.iter().map(|e| e.success).collect();
    out.grasps = envs.envs.iter().map(|e| e.grasped).collect();
    out.closings = envs.envs.iter().flat_map(|e| e.closings.iter().copied()).collect();
    out.picks = envs.envs.iter().flat_map(|e| e.picks.iter().copied()).collect();
    out.releases = envs.envs.iter().flat_map(|e| e.releases.iter().copied()).collect();
    out.lengths = envs.envs.iter().map(|e| e.steps).collect();
    Ok(out)
}

/// The policy input at the start of `envs`' episodes: each environment's current observation
/// repeated over the `n_obs_steps` history, as evaluation starts an episode.
pub fn first_observation_batch(
    config: &RunConfig,
    envs: &mut VecEnv,
    device: &Device,
) -> Result<(ObservationBatch, Vec<Pose>)> {
    let histories: Vec<VecDeque<Observation>> = envs
        .observe()
        .into_iter()
        .map(|o| std::iter::repeat_n(o, config.n_obs_steps).collect())
        .collect();
    let refs: Vec<&VecDeque<Observation>> = histories.iter().collect();
    observation_batch(config, &refs, device)
}

/// Seconds per action chunk at batch 1 (encoder once and every denoising step, the weights
/// laid out beforehand as `serve` does), the median of `reps` calls on a real first
/// observation.
pub fn chunk_latency(
    policy: &Policy,
    config: &RunConfig,
    reps: usize,
    device: &Device,
) -> Result<f64> {
    let mut envs = VecEnv::new(config.env(), [EVAL_SEED_OFFSET]);
    let (batch, currents) = first_observation_batch(config, &mut envs, device)?;
    let mut times: Vec<f64> = with_sampling_weights(policy, |weights| {
        (0..reps.max(1))
            .map(|_| {
                let start = Instant::now();
                let chunk = policy.predict_absolute_with(weights, &batch, &currents, 1);
                Ok(chunk.map(|_| start.elapsed().as_secs_f64())?)
            })
            .collect()
    })?;
    times.sort_by(f64::total_cmp);
    Ok(times[times.len() / 2])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Preset;

    #[test]
    fn an_evaluation_of_no_episodes_is_refused() {
        let config = RunConfig::preset(Preset::Cpu);
        let device = Device::flex();
        let policy = crate::policy::untrained(&config, &device).unwrap();
        let bar = indicatif::ProgressBar::hidden();
        let e = evaluate(&policy, &config, 0, false, &bar, &device).unwrap_err().to_string();
        assert!(e.contains("at least 1 episode"), "{e}");
    }
}
