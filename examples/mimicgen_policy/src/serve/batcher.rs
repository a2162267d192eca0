//! The policy worker: one thread owns the policy and answers every connection's requests.
//! Requests that wait while it samples are taken together into one batched call (encoder
//! once, then every denoising step for the whole batch), so several clients share each pass
//! over the weights.
//!
//! Each request's diffusion noise (`x_T` and DDPM's per-step noise, `[horizon, 10]` each) is
//! drawn from its own seed, so its actions do not depend on which requests share its batch
//! beyond the order of floating-point sums.

use std::collections::VecDeque;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Instant;

use burn::tensor::{Device, Tensor, TensorData};
use diffusion::policy::SamplingWeights;
use equi_core::se3::{Pose, ACTION_DIM};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

use crate::config::RunConfig;
use crate::error::{Error, Result};
use crate::eval::observation_batch;
use crate::policy::{with_sampling_weights, Policy};
use crate::sim::Observation;

/// Values of one executed action: `[pos, axis-angle, gripper]`.
pub const ACTION7: usize = 7;

/// The noise of one request: `1 + noised_steps` arrays of `horizon * 10` standard normals
/// (`x_T`, then each noised DDPM step's), from `seed`.
pub fn request_noise(seed: u64, horizon: usize, noised_steps: usize) -> Vec<Vec<f32>> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    (0..=noised_steps)
        .map(|_| (0..horizon * ACTION_DIM).map(|_| StandardNormal.sample(&mut rng)).collect())
        .collect()
}

/// Samples one chunk per history (each `n_obs_steps` observations, oldest first) with the
/// noise of its seed: `[n_action_steps, 7]` absolute world-frame `[pos, axis-angle, gripper]`
/// actions per history, flat, with `weights` laid out once for every call (as [`work`] does).
pub fn infer(
    policy: &Policy,
    weights: &SamplingWeights,
    config: &RunConfig,
    histories: &[&VecDeque<Observation>],
    seeds: &[u64],
    device: &Device,
) -> Result<Vec<Vec<f32>>> {
    let (b, h) = (histories.len(), config.horizon);
    let (batch, currents) = observation_batch(config, histories, device)?;
    let noised = policy.noised_steps();
    let draws: Vec<Vec<Vec<f32>>> = seeds.iter().map(|&s| request_noise(s, h, noised)).collect();
    let tensor = |k: usize| -> Tensor<3> {
        let values: Vec<f32> = draws.iter().flat_map(|d| d[k].iter().copied()).collect();
        Tensor::from_data(TensorData::new(values, [b, h, ACTION_DIM]), device)
    };
    let noise: Vec<Tensor<3>> = (1..=noised).map(&tensor).collect();
    let sampled =
        policy.sample_horizon_with(weights, &batch, tensor(0), &noise, config.data_parallel)?;
    let chunk = policy.decode_chunk(sampled, &currents)?;
    chunk
        .actions
        .chunks_exact(config.n_action_steps * ACTION_DIM)
        .map(|c| {
            c.chunks_exact(ACTION_DIM)
                .map(|a| {
                    let v: Vec<f64> = a.iter().map(|&x| x as f64).collect();
                    let (pose, g) = Pose::from_action10(&v)
                        .map_err(|e| Error::Invalid(format!("policy action: {e}")))?;
                    Ok(pose.action7(g).map(|x| x as f32))
                })
                .collect::<Result<Vec<[f32; ACTION7]>>>()
                .map(|steps| steps.concat())
        })
        .collect()
}

/// A request for one chunk.
pub struct Job {
    /// The connection's last `n_obs_steps` observations, oldest first.
    pub history: VecDeque<Observation>,
    /// Its noise seed.
    pub seed: u64,
    /// When it was queued.
    pub queued: Instant,
    /// Where the answer goes.
    pub reply: mpsc::Sender<std::result::Result<Chunk, String>>,
}

/// The answer to a [`Job`].
#[derive(Clone, Debug)]
pub struct Chunk {
    /// `[n_action_steps, 7]` actions, flat.
    pub actions: Vec<f32>,
    /// Milliseconds of the batched policy call.
    pub infer_ms: f64,
    /// Milliseconds the request waited for the worker.
    pub queue_ms: f64,
    /// Requests answered by the same call.
    pub batch_size: usize,
}

/// Starts the worker on its own thread (see [`work`]).
pub fn spawn(
    policy: Policy,
    config: RunConfig,
    device: Device,
    max_batch: usize,
) -> (mpsc::Sender<Job>, JoinHandle<()>) {
    let (tx, rx) = mpsc::channel::<Job>();
    let handle = std::thread::spawn(move || work(&rx, &policy, &config, &device, max_batch));
    (tx, handle)
}

/// Answers jobs until every sender of `rx` is dropped: each call takes the first waiting job
/// and up to `max_batch - 1` more that wait behind it. The encoder's and the U-Net's weights
/// are laid out once for every chunk served ([`with_sampling_weights`]).
pub fn work(
    rx: &mpsc::Receiver<Job>,
    policy: &Policy,
    config: &RunConfig,
    device: &Device,
    max_batch: usize,
) {
    let served = with_sampling_weights(policy, |weights| {
        answer(rx, Ok(weights), policy, config, device, max_batch);
        Ok(())
    });
    if let Err(e) = served {
        answer(rx, Err(format!("the policy's weights: {e}")), policy, config, device, max_batch);
    }
}

/// [`work`]'s loop, with the weights laid out (or why they could not be, the answer to every
/// job).
fn answer(
    rx: &mpsc::Receiver<Job>,
    weights: std::result::Result<&SamplingWeights, String>,
    policy: &Policy,
    config: &RunConfig,
    device: &Device,
    max_batch: usize,
) {
    while let Ok(first) = rx.recv() {
        let mut jobs = vec![first];
        while jobs.len() < max_batch.max(1) {
            match rx.try_recv() {
                Ok(j) => jobs.push(j),
                Err(_) => break,
            }
        }
        let start = Instant::now();
        let histories: Vec<&VecDeque<Observation>> = jobs.iter().map(|j| &j.history).collect();
        let seeds: Vec<u64> = jobs.iter().map(|j| j.seed).collect();
        let result = match &weights {
            Ok(weights) => catch_unwind(AssertUnwindSafe(|| {
                infer(policy, weights, config, &histories, &seeds, device)
            })),
            Err(e) => Ok(Err(Error::Invalid(e.clone()))),
        };
        let infer_ms = 1e3 * start.elapsed().as_secs_f64();
        let result = match result {
            Ok(r) => r.map_err(|e| e.to_string()),
            Err(p) => Err(format!(
                "the policy call failed: {}",
                p.downcast_ref::<String>()
                    .map(String::as_str)
                    .or_else(|| p.downcast_ref::<&str>().copied())
                    .unwrap_or("a panic")
            )),
        };
        let n = jobs.len();
        match result {
            Ok(chunks) => {
                for (j, actions) in jobs.into_iter().zip(chunks) {
                    let queue_ms = 1e3 * start.saturating_duration_since(j.queued).as_secs_f64();
                    let _ = j.reply.send(Ok(Chunk { actions, infer_ms, queue_ms, batch_size: n }));
                }
            }
            Err(e) => {
                for j in jobs {
                    let _ = j.reply.send(Err(e.clone()));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Preset;
    use crate::sim::Env;

    #[test]
    fn noise_is_the_seeds_and_standard_normal() {
        let a = request_noise(3, 16, 2);
        assert_eq!((a.len(), a[0].len()), (3, 160));
        assert_eq!(a, request_noise(3, 16, 2));
        assert_ne!(a[0], request_noise(4, 16, 2)[0]);
        let all: Vec<f64> = a.iter().flatten().map(|&v| v as f64).collect();
        let mean = all.iter().sum::<f64>() / all.len() as f64;
        let var = all.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / all.len() as f64;
        assert!(mean.abs() < 0.15 && (var - 1.0).abs() < 0.2, "mean {mean}, variance {var}");
    }

    /// Jobs that wait together are answered by one call, each as if it were alone (to the
    /// narrow-matrix kernel's summation order).
    #[test]
    fn waiting_jobs_share_one_call_and_keep_their_own_noise() {
        let config = RunConfig::preset(Preset::Cpu);
        let device = Device::flex();
        device.seed(5);
        let policy = crate::policy::untrained(&config, &device).unwrap();
        let env = |seed| Env::new(config.env(), seed).observe();
        let histories: Vec<VecDeque<Observation>> =
            (0..3).map(|s| VecDeque::from(vec![env(s)])).collect();
        let (tx, rx) = mpsc::channel();
        let mut replies = vec![];
        for (i, h) in histories.iter().enumerate() {
            let (rtx, rrx) = mpsc::channel();
            let seed = 10 + i as u64;
            tx.send(Job { history: h.clone(), seed, queued: Instant::now(), reply: rtx }).unwrap();
            replies.push(rrx);
        }
        drop(tx);
        work(&rx, &policy, &config, &device, 8);
        for (i, r) in replies.into_iter().enumerate() {
            let chunk = r.recv().unwrap().unwrap();
            assert_eq!(chunk.batch_size, 3);
            assert_eq!(chunk.actions.len(), config.n_action_steps * ACTION7);
            let alone = with_sampling_weights(&policy, |w| {
                infer(&policy, w, &config, &[&histories[i]], &[10 + i as u64], &device)
            })
            .unwrap();
            // Over the untrained weights of 16 unseeded runs the rounding reached 2.2e-5 (actions
            // up to 3 in size); another job's noise moves them by 0.1 or more.
            for (a, b) in chunk.actions.iter().zip(&alone[0]) {
                assert!((a - b).abs() <= 2e-5 * (1.0 + b.abs()), "job {i}: {a} batched, {b} alone");
            }
        }
    }
}
