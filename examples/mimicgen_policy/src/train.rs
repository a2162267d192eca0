//! Training a policy on demonstration trajectories with diffusion's [`Trainer`], with
//! closed-loop evaluations of the EMA policy at fixed steps; every evaluation point is also a
//! checkpoint (its directory holds `config.json`, so it rebuilds its policy alone).

use std::path::Path;

use burn::module::Module;
use burn::tensor::Device;
use diffusion::trainer::{Trainer, TrainerConfig};

use crate::config::{ObservationKind, RunConfig};
use crate::dataset::batches::WindowBatches;
use crate::dataset::sampler::WindowSpec;
use crate::dataset::Trajectory;
use crate::error::{Error, Result};
use crate::policy::{self, Policy};

/// The window specification of a run.
pub fn window_spec(config: &RunConfig) -> WindowSpec {
    WindowSpec {
        n_obs_steps: config.n_obs_steps,
        actions: config.actions.representation(),
        proprio: config.proprio.representation(),
        external: config.observation == ObservationKind::InHandExternal,
    }
}

/// The trainer's configuration for a run.
pub fn trainer_config(config: &RunConfig, progress: bool) -> TrainerConfig {
    TrainerConfig::new(config.steps)
        .with_lr(config.lr)
        .with_warmup_steps(config.warmup_steps)
        .with_noise_samples(config.noise_samples)
        .with_seed(config.seed)
        .with_progress(progress)
}

/// The steps at which the policy is evaluated: every `eval_every` and the last.
pub fn eval_steps(config: &RunConfig) -> Vec<usize> {
    let mut s: Vec<usize> = if config.eval_every == 0 {
        vec![]
    } else {
        (1..).map(|k| k * config.eval_every).take_while(|&s| s < config.steps).collect()
    };
    s.push(config.steps);
    s
}

/// What training produced.
pub struct Trained {
    /// The EMA policy (on the non-autodiff device).
    pub policy: Policy,
    /// Optimisation steps done (fewer than the configured steps after an early stop).
    pub steps: usize,
}

/// Trains on `trajectories` in `dir` (metrics.jsonl, `step-N/` checkpoints), resuming from
/// `dir`'s latest checkpoint when there is one; `on_eval(step, ema_policy)` runs at
/// each of [`eval_steps`] not yet reached, and again at the step a resume starts from (so it
/// must skip a step it has done before); training ends early where `stop()` says so before a
/// segment (it is asked after a resume too, so an early stop survives an interruption).
pub fn train(
    config: &RunConfig,
    trajectories: Vec<Trajectory>,
    dir: &Path,
    progress: bool,
    mut on_eval: impl FnMut(usize, &Policy) -> Result<()>,
    stop: impl Fn() -> bool,
) -> Result<Trained> {
    let device: Device = config.device.device();
    device.seed(config.seed);
    let ad = device.autodiff();
    let mut batches = WindowBatches::new(
        trajectories,
        window_spec(config),
        config.horizon,
        config.n_action_steps,
        config.batch_size,
        config.crop,
        config.seed,
    )?
    .with_rotation_augmentation(config.rotation_augmentation);
    let (actions, proprio) = batches.normalizer_data()?;
    let policy = policy::build(config, &actions, &proprio, &ad)?;
    let mut trainer = Trainer::new(policy, trainer_config(config, progress), ad, dir)?
        .with_data_parallel(config.data_parallel);
    if dir.join("latest").is_file() {
        trainer = trainer.resume()?;
        // An interruption between a checkpoint and its evaluation leaves the evaluation to do.
        if eval_steps(config).contains(&trainer.step) {
            on_eval(trainer.step, &trainer.ema.model)?;
        }
    }
    for step in eval_steps(config) {
        if trainer.step >= step {
            continue;
        }
        if stop() {
            break;
        }
        trainer.train(&mut batches, step)?;
        let checkpoint = trainer.save()?;
        config.save(&checkpoint.join("config.json"))?;
        on_eval(step, &trainer.ema.model)?;
    }
    Ok(Trained { steps: trainer.step, policy: trainer.ema.model })
}

/// Loads the EMA policy of a checkpoint directory (`step-N/` with `config.json` and
/// `ema.bpk`) onto `device`.
pub fn load_checkpoint(dir: &Path, device: &Device) -> Result<(RunConfig, Policy)> {
    load_checkpoint_as(dir, device, |_| {})
}

/// [`load_checkpoint`] with `adjust` applied to the saved configuration before the policy is
/// built: evaluation-time settings (sampler, DDIM steps, executed steps per chunk) that leave
/// the weights as they are. The adjusted configuration must still validate.
pub fn load_checkpoint_as(
    dir: &Path,
    device: &Device,
    adjust: impl FnOnce(&mut RunConfig),
) -> Result<(RunConfig, Policy)> {
    let cfg_path = dir.join("config.json");
    if !cfg_path.is_file() {
        return Err(Error::Invalid(format!(
            "{}: not a checkpoint (no config.json)",
            dir.display()
        )));
    }
    let mut config = RunConfig::load(&cfg_path)?;
    adjust(&mut config);
    config.validate()?;
    let skeleton = policy::untrained(&config, device)?;
    let ema = dir.join("ema.bpk");
    let policy = skeleton.try_load_file(&ema).map_err(|e| Error::Dataset {
        path: ema.clone(),
        reason: format!("does not match the policy of its config.json ({}): {e}", config.method()),
    })?;
    Ok((config, policy))
}
