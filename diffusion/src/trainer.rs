//! The training loop of a DiffusionPolicy: AdamW ([`FusedAdamW`]) with the paper's settings,
//! linear warm-up from 0 then cosine decay to 0 (Diffusion Policy's `get_scheduler("cosine")`),
//! optional global gradient-norm clipping (burn's own clipping is per tensor), EMA, a progress
//! bar (step, loss, learning rate, samples per second), a JSON-lines metrics log, and atomic
//! checkpoints from which training resumes exactly.
//!
//! Exact resume: every step reseeds the device with `seed + step` before drawing noise and
//! timesteps, batches come from a [`BatchSource`] indexed by step, and a checkpoint holds the
//! model, the EMA copy, the optimizer state and the step. A checkpoint is written to
//! `step-NNNNNNNN.tmp/`, renamed to `step-NNNNNNNN/`, then `latest` is replaced by a rename.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::config::Config;
use burn::module::{Module, ModuleDisplay, ModuleVisitor, Param};
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor};
use equi_nn::encoder::ImageEncoder;
use rayon::prelude::*;

use crate::adamw::FusedAdamW;
use crate::ema::{Ema, EmaConfig};
use crate::error::DiffusionError;
use crate::policy::{part_bounds, DiffusionPolicy, ObservationBatch};

/// Training hyper-parameters; defaults are the paper's.
#[derive(Config, Debug)]
pub struct TrainerConfig {
    /// Total optimisation steps (the cosine reaches 0 here).
    pub total_steps: usize,
    /// Peak learning rate.
    #[config(default = 1e-4)]
    pub lr: f64,
    /// AdamW beta 1.
    #[config(default = 0.95)]
    pub beta_1: f32,
    /// AdamW beta 2.
    #[config(default = 0.999)]
    pub beta_2: f32,
    /// AdamW epsilon.
    #[config(default = 1e-8)]
    pub epsilon: f32,
    /// AdamW weight decay.
    #[config(default = 1e-6)]
    pub weight_decay: f32,
    /// Linear warm-up steps from 0.
    #[config(default = 500)]
    pub warmup_steps: usize,
    /// Noise draws (noise and timestep) per training window: the loss averages the `K` draws,
    /// and the observation is encoded once for all of them (1: Diffusion Policy's).
    #[config(default = 1)]
    pub noise_samples: usize,
    /// Global gradient-norm clipping.
    pub max_grad_norm: Option<f64>,
    /// EMA schedule.
    #[config(default = "EmaConfig::new()")]
    pub ema: EmaConfig,
    /// Write a checkpoint every this many steps (0: never).
    #[config(default = 0)]
    pub checkpoint_every: usize,
    /// Seed of every random draw (reseeded per step).
    #[config(default = 42)]
    pub seed: u64,
    /// Show a progress bar.
    #[config(default = true)]
    pub progress: bool,
}

impl TrainerConfig {
    /// The learning rate at `step`: `lr * step / warmup`, then
    /// `lr * 0.5 (1 + cos(pi * (step - warmup) / (total - warmup)))`.
    pub fn lr_at(&self, step: usize) -> f64 {
        if step < self.warmup_steps {
            return self.lr * step as f64 / self.warmup_steps.max(1) as f64;
        }
        let span = self.total_steps.saturating_sub(self.warmup_steps).max(1) as f64;
        let p = ((step - self.warmup_steps) as f64 / span).min(1.0);
        self.lr * 0.5 * (1.0 + (std::f64::consts::PI * p).cos())
    }
}

/// Where training batches come from: `(observations, actions)` for a step, deterministic in the
/// step so that a resumed run sees the same data.
pub trait BatchSource {
    /// The batch of optimisation step `step`.
    fn batch(
        &mut self,
        step: usize,
        device: &Device,
    ) -> crate::Result<(ObservationBatch, Tensor<3>)>;
}

/// The training state (see the module docs).
pub struct Trainer<E: ImageEncoder + Module> {
    /// The online policy (on an autodiff device).
    pub policy: DiffusionPolicy<E>,
    /// The EMA copy used for evaluation.
    pub ema: Ema<DiffusionPolicy<E>>,
    /// Completed optimisation steps.
    pub step: usize,
    optim: ModuleOptimizer,
    config: TrainerConfig,
    device: Device,
    dir: PathBuf,
    data_parallel: usize,
}

struct GradNorm<'a> {
    grads: &'a GradientsParams,
    sum: f64,
}

impl ModuleVisitor for GradNorm<'_> {
    fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(p.id) {
            self.sum += g.powf_scalar(2.0).sum().into_scalar::<f32>() as f64;
        }
    }
}

struct Scale<'a> {
    grads: &'a mut GradientsParams,
    factor: f32,
    ids: Vec<burn::module::ParamId>,
}

impl ModuleVisitor for Scale<'_> {
    fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.remove::<D>(p.id) {
            self.grads.register(p.id, g * self.factor);
            self.ids.push(p.id);
        }
    }
}

/// Adds every part's gradient of each visited parameter into `total`.
struct SumGradients<'a> {
    total: &'a mut GradientsParams,
    parts: Vec<GradientsParams>,
}

impl ModuleVisitor for SumGradients<'_> {
    fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
        let mut acc = self.total.remove::<D>(p.id);
        for part in &mut self.parts {
            if let Some(g) = part.remove::<D>(p.id) {
                acc = Some(match acc {
                    Some(a) => a + g,
                    None => g,
                });
            }
        }
        if let Some(a) = acc {
            self.total.register(p.id, a);
        }
    }
}

fn io_err(what: &str, e: impl std::fmt::Display) -> DiffusionError {
    DiffusionError::Config { what: what.into(), reason: e.to_string() }
}

impl<E: ImageEncoder + Module + ModuleDisplay> Trainer<E> {
    /// Starts training `policy` (built on an autodiff `device`), writing logs and checkpoints to
    /// `dir`.
    pub fn new(
        policy: DiffusionPolicy<E>,
        config: TrainerConfig,
        device: Device,
        dir: impl AsRef<Path>,
    ) -> crate::Result<Self> {
        if config.total_steps == 0 {
            return Err(DiffusionError::Config {
                what: "Trainer".into(),
                reason: "total_steps must be >= 1".into(),
            });
        }
        let dir = dir.as_ref().to_path_buf();
        fs::create_dir_all(&dir).map_err(|e| io_err(&format!("creating {}", dir.display()), e))?;
        let optim = ModuleOptimizer::from(FusedAdamW::new(
            config.beta_1,
            config.beta_2,
            config.epsilon,
            config.weight_decay,
        ));
        let ema = Ema::new(&policy, config.ema.clone());
        Ok(Self { policy, ema, step: 0, optim, config, device, dir, data_parallel: 1 })
    }

    /// Data parallelism on one device (1, the default: none): each step's batch is cut into
    /// `parts` near-equal parts whose forward and backward passes run on rayon's pool, each on
    /// a fork of the policy (its own autodiff graph), and their gradients are summed, weighted
    /// by part size. Noise and timesteps are drawn for the whole batch first, so every sample
    /// sees the draws it sees with one part; only the order of the gradient sums differs. The
    /// encoder must not use batch statistics (batch norm would see the parts) or random draws
    /// in training. A compute setting, not a hyper-parameter: checkpoints do not record it.
    pub fn with_data_parallel(mut self, parts: usize) -> Self {
        self.data_parallel = parts.max(1);
        self
    }

    /// One optimisation step; returns the loss.
    pub fn train_step(&mut self, source: &mut impl BatchSource) -> crate::Result<f32> {
        self.device.seed(self.config.seed.wrapping_add(self.step as u64));
        let (obs, actions) = source.batch(self.step, &self.device)?;
        let (value, mut grads) = self.gradients(&obs, actions)?;
        if let Some(max) = self.config.max_grad_norm {
            let mut n = GradNorm { grads: &grads, sum: 0.0 };
            self.policy.visit(&mut n);
            let norm = n.sum.sqrt();
            if norm > max {
                let mut s =
                    Scale { grads: &mut grads, factor: (max / (norm + 1e-6)) as f32, ids: vec![] };
                self.policy.visit(&mut s);
            }
        }
        let lr = self.config.lr_at(self.step);
        // The optimizer gets the only handle on the online weights (the EMA copy holds the
        // place), so it can update them without copying them first.
        let online = std::mem::replace(&mut self.policy, self.ema.model.clone());
        self.policy = self.optim.step(lr, online, grads);
        self.ema.update(&self.policy);
        self.step += 1;
        Ok(value)
    }

    /// A fork of the policy with its own autodiff graph; `train()` re-marks every trainable
    /// parameter as requiring gradients (a fork keeps each tensor's flag, which parameters
    /// loaded by `resume` do not carry).
    fn replica(&self) -> DiffusionPolicy<E> {
        self.policy.clone().fork(&self.device).train()
    }

    fn check_loss(&self, value: f32) -> crate::Result<()> {
        if value.is_finite() {
            return Ok(());
        }
        Err(DiffusionError::Config {
            what: "Trainer".into(),
            reason: format!("loss is {value} at step {}", self.step),
        })
    }

    /// The loss and gradients of a batch cut into `data_parallel` parts (see
    /// [`with_data_parallel`](Self::with_data_parallel); one part is the whole batch).
    fn gradients(
        &self,
        obs: &ObservationBatch,
        actions: Tensor<3>,
    ) -> crate::Result<(f32, GradientsParams)> {
        let b = actions.dims()[0];
        let observations = obs.batch_size()?;
        if observations != b {
            return Err(DiffusionError::Shape {
                what: "Trainer batch".into(),
                reason: format!("{observations} observations for {b} action windows"),
            });
        }
        let k = self.config.noise_samples.max(1);
        let (noise, timesteps) = self.policy.draw_noise(b * k, &self.device);
        let jobs: Vec<_> = part_bounds(b, self.data_parallel)
            .map(|(start, len)| {
                let part = |t: Tensor<3>| t.narrow(0, start, len);
                let obs = obs.narrow(start, len);
                let draws = (
                    noise.clone().narrow(0, k * start, k * len),
                    timesteps[k * start..k * (start + len)].to_vec(),
                );
                let weight = len as f32 / b as f32;
                (self.replica(), obs, part(actions.clone()), draws, weight)
            })
            .collect();
        // On rayon's pool, so that the backend's own parallel loops run inside each part.
        let results: Vec<crate::Result<(f32, GradientsParams)>> = jobs
            .into_par_iter()
            .map(|(replica, obs, actions, (noise, timesteps), weight)| {
                let loss = replica.loss_with(&obs, actions, noise, &timesteps)? * weight;
                let value = loss.clone().into_scalar::<f32>();
                Ok((value, GradientsParams::from_grads(loss.backward(), &replica)))
            })
            .collect();
        let mut value = 0.0;
        let mut parts = Vec::with_capacity(results.len());
        for r in results {
            let (v, g) = r?;
            value += v;
            parts.push(g);
        }
        self.check_loss(value)?;
        let mut total = parts.remove(0);
        let mut sum = SumGradients { total: &mut total, parts };
        self.policy.visit(&mut sum);
        Ok((value, total))
    }

    /// Trains until `until` steps are done (at most `total_steps`), logging every step to
    /// `metrics.jsonl` and checkpointing every `checkpoint_every` steps.
    pub fn train(&mut self, source: &mut impl BatchSource, until: usize) -> crate::Result<()> {
        let until = until.min(self.config.total_steps);
        let log_path = self.dir.join("metrics.jsonl");
        let mut log = fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log_path)
            .map_err(|e| io_err(&format!("opening {}", log_path.display()), e))?;
        let bar = if self.config.progress {
            indicatif::ProgressBar::new(until as u64)
        } else {
            indicatif::ProgressBar::hidden()
        };
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:30} {pos}/{len} {msg} [{elapsed} < {eta}]",
            )
            .expect("a valid template"),
        );
        bar.set_position(self.step as u64);
        while self.step < until {
            let start = Instant::now();
            let lr = self.config.lr_at(self.step);
            let loss = self.train_step(source)?;
            let secs = start.elapsed().as_secs_f64();
            writeln!(
                log,
                "{{\"step\": {}, \"loss\": {loss}, \"lr\": {lr}, \"seconds\": {secs:.4}}}",
                self.step
            )
            .map_err(|e| io_err("writing metrics.jsonl", e))?;
            bar.set_position(self.step as u64);
            bar.set_message(format!(
                "loss {loss:.4} lr {lr:.2e} {:.1} steps/s",
                1.0 / secs.max(1e-9)
            ));
            if self.config.checkpoint_every > 0
                && self.step.is_multiple_of(self.config.checkpoint_every)
            {
                self.save()?;
            }
        }
        bar.finish();
        Ok(())
    }

    /// Writes a checkpoint of the current step atomically and points `latest` at it.
    pub fn save(&self) -> crate::Result<PathBuf> {
        let name = format!("step-{:08}", self.step);
        let tmp = self.dir.join(format!("{name}.tmp"));
        let done = self.dir.join(&name);
        let ctx = |what: &str| format!("checkpoint {}: {what}", done.display());
        let _ = fs::remove_dir_all(&tmp);
        fs::create_dir_all(&tmp).map_err(|e| io_err(&ctx("creating"), e))?;
        self.policy
            .clone()
            .save_file(tmp.join("model.bpk"))
            .map_err(|e| io_err(&ctx("model"), e))?;
        self.ema
            .model
            .clone()
            .save_file(tmp.join("ema.bpk"))
            .map_err(|e| io_err(&ctx("ema"), e))?;
        self.optim.save(tmp.join("optim.bpk")).map_err(|e| io_err(&ctx("optimizer"), e))?;
        fs::write(
            tmp.join("state.txt"),
            format!("step {}\nema_step {}\n", self.step, self.ema.step),
        )
        .map_err(|e| io_err(&ctx("state"), e))?;
        self.config.save(tmp.join("trainer.json")).map_err(|e| io_err(&ctx("config"), e))?;
        let _ = fs::remove_dir_all(&done);
        fs::rename(&tmp, &done).map_err(|e| io_err(&ctx("rename"), e))?;
        let latest_tmp = self.dir.join("latest.tmp");
        fs::write(&latest_tmp, &name).map_err(|e| io_err(&ctx("latest"), e))?;
        fs::rename(&latest_tmp, self.dir.join("latest")).map_err(|e| io_err(&ctx("latest"), e))?;
        Ok(done)
    }

    /// Restores the latest checkpoint of `dir` into a trainer built like the saved one.
    pub fn resume(mut self) -> crate::Result<Self> {
        let latest = fs::read_to_string(self.dir.join("latest"))
            .map_err(|e| io_err(&format!("{}/latest", self.dir.display()), e))?;
        let ckpt = self.dir.join(latest.trim());
        let ctx = |what: &str| format!("resuming from {}: {what}", ckpt.display());
        let mut saved = TrainerConfig::load(ckpt.join("trainer.json"))
            .map_err(|e| io_err(&ctx("trainer.json"), e))?;
        // Whether a progress bar shows is no part of the training.
        saved.progress = self.config.progress;
        if saved.to_string() != self.config.to_string() {
            return Err(DiffusionError::Config {
                what: ctx("trainer config"),
                reason: format!("checkpoint has {saved}, this run {}", self.config),
            });
        }
        let state =
            fs::read_to_string(ckpt.join("state.txt")).map_err(|e| io_err(&ctx("state.txt"), e))?;
        let field = |k: &str| -> crate::Result<usize> {
            state
                .lines()
                .find_map(|l| l.strip_prefix(k).and_then(|v| v.trim().parse().ok()))
                .ok_or_else(|| io_err(&ctx("state.txt"), format!("no '{k}' entry")))
        };
        let (step, ema_step) = (field("step ")?, field("ema_step ")?);
        self.policy = self
            .policy
            .try_load_file(ckpt.join("model.bpk"))
            .map_err(|e| io_err(&ctx("model.bpk (another model configuration?)"), e))?;
        self.ema.model = self
            .ema
            .model
            .clone()
            .try_load_file(ckpt.join("ema.bpk"))
            .map_err(|e| io_err(&ctx("ema.bpk"), e))?;
        self.ema.step = ema_step;
        self.optim =
            self.optim.load(ckpt.join("optim.bpk")).map_err(|e| io_err(&ctx("optim.bpk"), e))?;
        self.step = step;
        Ok(self)
    }
}
