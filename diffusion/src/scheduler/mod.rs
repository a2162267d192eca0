//! Diffusion schedulers with diffusers' numerics: DDPM for training and sampling, DDIM for
//! fast sampling.

mod beta_schedule;
mod ddim;
mod ddpm;

pub use beta_schedule::{alphas_cumprod, betas, resolve_betas, BetaSchedule};
pub use ddim::{DdimScheduler, DdimSchedulerConfig};
pub use ddpm::{DdpmScheduler, DdpmSchedulerConfig};

use burn::config::Config;
use burn::tensor::Tensor;

/// What the denoising model predicts.
#[derive(Config, Debug, Copy, PartialEq)]
pub enum PredictionType {
    /// The noise epsilon (Diffusion Policy's default).
    Epsilon,
    /// The clean sample x_0.
    Sample,
}

/// The result of one reverse step.
#[derive(Clone, Debug)]
pub struct StepOutput<const D: usize> {
    /// `x_{t-1}`.
    pub prev_sample: Tensor<D>,
    /// The predicted `x_0` (after clipping).
    pub pred_original_sample: Tensor<D>,
}
