//! DDIMScheduler with diffusers' semantics: deterministic (eta = 0) or stochastic sampling in
//! few steps, `set_alpha_to_one`, `steps_offset`, optional clipping of the predicted x_0.

use burn::config::Config;
use burn::tensor::{Distribution, Tensor};

use super::beta_schedule::{alphas_cumprod, resolve_betas, BetaSchedule};
use super::{PredictionType, StepOutput};
use crate::error::DiffusionError;

/// Configuration of a [`DdimScheduler`].
#[derive(Config, Debug)]
pub struct DdimSchedulerConfig {
    /// Training timesteps T.
    #[config(default = 100)]
    pub num_train_timesteps: usize,
    /// First beta (linear schedules).
    #[config(default = 0.0001)]
    pub beta_start: f64,
    /// Last beta (linear schedules).
    #[config(default = 0.02)]
    pub beta_end: f64,
    /// The beta schedule.
    #[config(default = "BetaSchedule::SquaredCosCapV2")]
    pub beta_schedule: BetaSchedule,
    /// Clip the predicted x_0.
    #[config(default = true)]
    pub clip_sample: bool,
    /// The clipping range.
    #[config(default = 1.0)]
    pub clip_sample_range: f64,
    /// `abar` before the first step is 1 (else `abar_0`).
    #[config(default = true)]
    pub set_alpha_to_one: bool,
    /// Added to every inference timestep.
    #[config(default = 0)]
    pub steps_offset: usize,
    /// What the model predicts.
    #[config(default = "PredictionType::Epsilon")]
    pub prediction_type: PredictionType,
    /// Explicit betas (diffusers' `trained_betas`), overriding the schedule.
    pub trained_betas: Option<Vec<f64>>,
}

/// The DDIM sampler (see the module docs).
#[derive(Clone, Debug)]
pub struct DdimScheduler {
    config: DdimSchedulerConfig,
    alphas_cumprod: Vec<f32>,
    final_alpha_cumprod: f32,
    timesteps: Vec<usize>,
    num_inference_steps: usize,
}

impl DdimSchedulerConfig {
    /// Builds the scheduler with `num_inference_steps` steps.
    pub fn init(&self, num_inference_steps: usize) -> crate::Result<DdimScheduler> {
        let b = resolve_betas(
            self.beta_schedule,
            self.num_train_timesteps,
            self.beta_start,
            self.beta_end,
            self.trained_betas.as_deref(),
        )?;
        let alphas_cumprod = alphas_cumprod(&b);
        let final_alpha_cumprod = if self.set_alpha_to_one { 1.0 } else { alphas_cumprod[0] };
        let mut s = DdimScheduler {
            config: self.clone(),
            alphas_cumprod,
            final_alpha_cumprod,
            timesteps: vec![],
            num_inference_steps: 0,
        };
        s.set_timesteps(num_inference_steps)?;
        Ok(s)
    }
}

impl DdimScheduler {
    /// The inference timesteps, descending.
    pub fn timesteps(&self) -> &[usize] {
        &self.timesteps
    }

    /// `n` steps, "leading": `(0..n) * (T / n)` reversed, plus `steps_offset`.
    pub fn set_timesteps(&mut self, n: usize) -> crate::Result<()> {
        let t = self.config.num_train_timesteps;
        if n == 0 || n > t {
            return Err(DiffusionError::Config {
                what: "DDIM set_timesteps".into(),
                reason: format!("{n} inference steps for {t} training timesteps: need 1..={t}"),
            });
        }
        let ratio = t / n;
        self.timesteps = (0..n).rev().map(|i| i * ratio + self.config.steps_offset).collect();
        self.num_inference_steps = n;
        Ok(())
    }

    /// One reverse step with noise scale `eta` (0: deterministic); `noise` is used when eta > 0
    /// (drawn on the sample's device when `None`).
    pub fn step<const D: usize>(
        &self,
        model_output: Tensor<D>,
        t: usize,
        sample: Tensor<D>,
        eta: f64,
        noise: Option<Tensor<D>>,
    ) -> crate::Result<StepOutput<D>> {
        let total = self.config.num_train_timesteps;
        if t >= total {
            return Err(DiffusionError::Timestep { timestep: t, train_timesteps: total });
        }
        let prev_t = t as i64 - (total / self.num_inference_steps) as i64;
        // Float32 scalars, as diffusers forms them.
        let ab = self.alphas_cumprod[t];
        let ab_prev = if prev_t >= 0 {
            self.alphas_cumprod[prev_t as usize]
        } else {
            self.final_alpha_cumprod
        };
        let bt = 1.0 - ab;
        let (mut x0, eps) = match self.config.prediction_type {
            PredictionType::Epsilon => {
                ((sample.clone() - model_output.clone() * bt.sqrt()) / ab.sqrt(), model_output)
            }
            PredictionType::Sample => {
                let eps = (sample.clone() - model_output.clone() * ab.sqrt()) / bt.sqrt();
                (model_output, eps)
            }
        };
        if self.config.clip_sample {
            let r = self.config.clip_sample_range as f32;
            x0 = x0.clamp(-r, r);
        }
        let variance = (1.0 - ab_prev) / bt * (1.0 - ab / ab_prev);
        let std = eta as f32 * variance.sqrt();
        let direction = eps * (1.0 - ab_prev - std * std).max(0.0).sqrt();
        let mut prev = x0.clone() * ab_prev.sqrt() + direction;
        if eta > 0.0 {
            let n = noise.unwrap_or_else(|| {
                Tensor::random(sample.dims(), Distribution::Normal(0.0, 1.0), &sample.device())
            });
            prev = prev + n * std;
        }
        Ok(StepOutput { prev_sample: prev, pred_original_sample: x0 })
    }
}
