//! diffusion: the diffusion head of the policy on burn.
//!
//! - [`scheduler`]: DDPM and DDIM with diffusers' numerics (betas, alphas_cumprod, add_noise,
//!   step), checked against vectors produced by diffusers.
//!
//! - [`unet`]: Diffusion Policy's ConditionalUnet1d, loading its state_dicts (safetensors);
//!   [`kernels`]: the CPU fast paths its layers call.
//!
//! - [`normalizer`]: Diffusion Policy's LinearNormalizer; [`ema`]: EMAModel's schedule.
//!
//! - [`policy`]: DiffusionPolicy (encoder + proprioception -> U-Net condition; loss; sampling).
//!
//! - [`adamw`]: AdamW in one pass per parameter, bit for bit burn's.
//!
//! - [`trainer`]: AdamW, warm-up + cosine, EMA, global clipping, progress, metrics, atomic
//!   checkpoints and exact resume.
//!
//! A sampler run with a model that always predicts the clean sample lands on it:
//!
//! ```
//! use burn::tensor::{Device, Distribution, Tensor};
//! use diffusion::scheduler::{DdimSchedulerConfig, PredictionType};
//!
//! # fn main() -> diffusion::Result<()> {
//! let device = Device::flex();
//! // Diffusion Policy's defaults: 100 training timesteps, squaredcos_cap_v2 betas; 8 DDIM steps.
//! let ddim = DdimSchedulerConfig::new().with_prediction_type(PredictionType::Sample).init(8)?;
//! assert_eq!(ddim.timesteps(), &[84, 72, 60, 48, 36, 24, 12, 0]);
//! let clean = Tensor::<3>::random([2, 16, 10], Distribution::Uniform(-1.0, 1.0), &device);
//! let mut x = Tensor::random([2, 16, 10], Distribution::Normal(0.0, 1.0), &device);
//! for &t in ddim.timesteps() {
//!     x = ddim.step(clean.clone(), t, x, 0.0, None)?.prev_sample; // [batch, horizon, action]
//! }
//! let diff: f32 = (x - clean).abs().max().into_scalar();
//! assert!(diff < 1e-5);
//! # Ok(())
//! # }
//! ```
#![warn(missing_docs)]

pub mod adamw;
pub mod ema;
pub mod error;
pub mod kernels;
pub mod normalizer;
pub mod policy;
pub mod scheduler;
pub mod trainer;
pub mod unet;

pub use error::{DiffusionError, Result};
