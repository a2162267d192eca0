//! DDPMScheduler with diffusers' semantics (the one Diffusion Policy trains and samples with):
//! fixed_small variance (posterior variance clamped at 1e-20), optional clipping of the
//! predicted x_0, epsilon or sample prediction, "leading" timestep spacing.

use burn::config::Config;
use burn::tensor::{Distribution, Tensor, TensorData};

use super::beta_schedule::{alphas_cumprod, resolve_betas, BetaSchedule};
use super::{PredictionType, StepOutput};
use crate::error::DiffusionError;

/// Configuration of a [`DdpmScheduler`]; defaults are Diffusion Policy's.
#[derive(Config, Debug)]
pub struct DdpmSchedulerConfig {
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
    /// Clip the predicted x_0 to `[-clip_sample_range, clip_sample_range]`.
    #[config(default = true)]
    pub clip_sample: bool,
    /// The clipping range.
    #[config(default = 1.0)]
    pub clip_sample_range: f64,
    /// What the model predicts.
    #[config(default = "PredictionType::Epsilon")]
    pub prediction_type: PredictionType,
    /// Explicit betas (diffusers' `trained_betas`), overriding the schedule.
    pub trained_betas: Option<Vec<f64>>,
}

/// The DDPM sampler and forward process (see the module docs).
#[derive(Clone, Debug)]
pub struct DdpmScheduler {
    config: DdpmSchedulerConfig,
    betas: Vec<f64>,
    alphas_cumprod: Vec<f32>,
    timesteps: Vec<usize>,
}

impl DdpmSchedulerConfig {
    /// Builds the scheduler with `num_train_timesteps` inference steps.
    pub fn init(&self) -> crate::Result<DdpmScheduler> {
        let betas = resolve_betas(
            self.beta_schedule,
            self.num_train_timesteps,
            self.beta_start,
            self.beta_end,
            self.trained_betas.as_deref(),
        )?;
        let alphas_cumprod = alphas_cumprod(&betas);
        let mut s =
            DdpmScheduler { config: self.clone(), betas, alphas_cumprod, timesteps: vec![] };
        s.set_timesteps(self.num_train_timesteps)?;
        Ok(s)
    }
}

impl DdpmScheduler {
    /// The betas.
    pub fn betas(&self) -> &[f64] {
        &self.betas
    }

    /// `alpha_bar_t` (float32, as diffusers keeps it).
    pub fn alphas_cumprod(&self) -> &[f32] {
        &self.alphas_cumprod
    }

    /// The configuration.
    pub fn config(&self) -> &DdpmSchedulerConfig {
        &self.config
    }

    /// The inference timesteps, descending.
    pub fn timesteps(&self) -> &[usize] {
        &self.timesteps
    }

    /// `n` inference steps, "leading": `(0..n) * (T / n)` reversed.
    pub fn set_timesteps(&mut self, n: usize) -> crate::Result<()> {
        let t = self.config.num_train_timesteps;
        if n == 0 || n > t {
            return Err(DiffusionError::Config {
                what: "DDPM set_timesteps".into(),
                reason: format!("{n} inference steps for {t} training timesteps: need 1..={t}"),
            });
        }
        let ratio = t / n;
        self.timesteps = (0..n).rev().map(|i| i * ratio).collect();
        Ok(())
    }

    fn check(&self, t: usize) -> crate::Result<()> {
        if t >= self.config.num_train_timesteps {
            return Err(DiffusionError::Timestep {
                timestep: t,
                train_timesteps: self.config.num_train_timesteps,
            });
        }
        Ok(())
    }

    /// The timestep that follows `t` in the inference schedule (`None` after the last); an
    /// error for a timestep the schedule does not hold, as diffusers raises.
    pub fn previous_timestep(&self, t: usize) -> crate::Result<Option<usize>> {
        self.check(t)?;
        let Some(i) = self.timesteps.iter().position(|&x| x == t) else {
            let ts = &self.timesteps;
            let schedule = match ts.len() {
                0..=6 => format!("{ts:?}"),
                n => format!("{n} steps: {}, {}, {}, ..., {}", ts[0], ts[1], ts[2], ts[n - 1]),
            };
            return Err(DiffusionError::OffSchedule {
                timestep: t,
                sampler: "DDPM".into(),
                schedule,
            });
        };
        Ok(self.timesteps.get(i + 1).copied())
    }

    /// The forward process `sqrt(abar_t) x_0 + sqrt(1 - abar_t) noise`, one timestep per batch
    /// element (`x0`, `noise`: `[B, ...]`).
    pub fn add_noise<const D: usize>(
        &self,
        x0: Tensor<D>,
        noise: Tensor<D>,
        timesteps: &[usize],
    ) -> crate::Result<Tensor<D>> {
        let dims = x0.dims();
        if timesteps.len() != dims[0] || noise.dims() != dims {
            return Err(DiffusionError::Shape {
                what: "add_noise".into(),
                reason: format!(
                    "x0 {dims:?}, noise {:?}, {} timesteps",
                    noise.dims(),
                    timesteps.len()
                ),
            });
        }
        for &t in timesteps {
            self.check(t)?;
        }
        let mut shape = [1usize; D];
        shape[0] = dims[0];
        let col = |f: &dyn Fn(f32) -> f32| {
            let v: Vec<f32> = timesteps.iter().map(|&t| f(self.alphas_cumprod[t])).collect();
            Tensor::<D>::from_data(TensorData::new(v, shape), &x0.device())
        };
        let a = col(&|ab| ab.sqrt());
        let b = col(&|ab| (1.0 - ab).sqrt());
        Ok(x0 * a + noise * b)
    }

    /// The posterior variance `(1 - abar_prev) / (1 - abar_t) beta_t`, clamped at 1e-20.
    pub fn variance(&self, t: usize) -> crate::Result<f32> {
        let (ab, ab_prev) = self.alpha_pair(t)?;
        Ok(posterior_variance(ab, ab_prev))
    }

    /// `(abar_t, abar_prev)` in float32: diffusers forms every coefficient in float32, and
    /// `1 - abar_t / abar_prev` cancels, so matching it means doing the same.
    fn alpha_pair(&self, t: usize) -> crate::Result<(f32, f32)> {
        let prev = self.previous_timestep(t)?.map(|p| self.alphas_cumprod[p]).unwrap_or(1.0);
        Ok((self.alphas_cumprod[t], prev))
    }

    /// One reverse step from `sample` at timestep `t`. `noise` is the Gaussian draw for t > 0
    /// (drawn on the sample's device when `None`).
    pub fn step<const D: usize>(
        &self,
        model_output: Tensor<D>,
        t: usize,
        sample: Tensor<D>,
        noise: Option<Tensor<D>>,
    ) -> crate::Result<StepOutput<D>> {
        self.check(t)?;
        if model_output.dims() != sample.dims() {
            return Err(DiffusionError::Shape {
                what: "DDPM step".into(),
                reason: format!(
                    "model output {:?} vs sample {:?}",
                    model_output.dims(),
                    sample.dims()
                ),
            });
        }
        let (ab, ab_prev) = self.alpha_pair(t)?;
        let (bt, bt_prev) = (1.0 - ab, 1.0 - ab_prev);
        let alpha_t = ab / ab_prev;
        let beta_t = 1.0 - alpha_t;
        let mut x0 = match self.config.prediction_type {
            PredictionType::Epsilon => (sample.clone() - model_output * bt.sqrt()) / ab.sqrt(),
            PredictionType::Sample => model_output,
        };
        if self.config.clip_sample {
            let r = self.config.clip_sample_range as f32;
            x0 = x0.clamp(-r, r);
        }
        let c0 = ab_prev.sqrt() * beta_t / bt;
        let ct = alpha_t.sqrt() * bt_prev / bt;
        let mut prev = x0.clone() * c0 + sample.clone() * ct;
        if t > 0 {
            let eps = noise.unwrap_or_else(|| {
                Tensor::random(sample.dims(), Distribution::Normal(0.0, 1.0), &sample.device())
            });
            prev = prev + eps * posterior_variance(ab, ab_prev).sqrt();
        }
        Ok(StepOutput { prev_sample: prev, pred_original_sample: x0 })
    }
}

/// `(1 - abar_prev) / (1 - abar_t) beta_t` with `beta_t = 1 - abar_t / abar_prev`, clamped at
/// 1e-20 (float32, as diffusers forms it).
fn posterior_variance(ab: f32, ab_prev: f32) -> f32 {
    let beta_t = 1.0 - ab / ab_prev;
    ((1.0 - ab_prev) / (1.0 - ab) * beta_t).max(1e-20)
}

#[cfg(test)]
mod tests {
    use burn::tensor::{Device, Tensor};

    use super::*;

    #[test]
    fn a_step_off_the_inference_schedule_is_refused_by_name() {
        let device = Device::flex();
        let mut s = DdpmSchedulerConfig::new().init().unwrap();
        s.set_timesteps(10).unwrap(); // 90, 80, ..., 0
        let x = || Tensor::<3>::zeros([1, 2, 3], &device);
        // On the schedule: the step after 90 is 80, and 0 is the last.
        assert_eq!(s.previous_timestep(90).unwrap(), Some(80));
        assert_eq!(s.previous_timestep(0).unwrap(), None);
        assert!(s.step(x(), 90, x(), Some(x())).is_ok());
        // In range, off the schedule: diffusers raises; treating it as the last step (abar_prev
        // = 1) would return a wrong sample.
        let err = s.step(x(), 95, x(), Some(x())).unwrap_err();
        assert!(matches!(err, DiffusionError::OffSchedule { timestep: 95, .. }), "{err}");
        let msg = err.to_string();
        assert!(
            msg.contains("timestep 95") && msg.contains("10 steps: 90, 80, 70, ..., 0"),
            "{msg}"
        );
        assert!(s.variance(95).is_err());
        // Out of range stays the range error.
        let err = s.step(x(), 100, x(), None).unwrap_err();
        assert!(matches!(err, DiffusionError::Timestep { timestep: 100, .. }), "{err}");
    }
}
