//! diffusion: the diffusion head of the policy on burn.
//!
//! - [`scheduler`]: DDPM and DDIM with diffusers' numerics (betas, alphas_cumprod, add_noise,
//!   step), checked against vectors produced by diffusers.
//!
//! - [`unet`]: Diffusion Policy's ConditionalUnet1d, loading its state_dicts (safetensors).
//!
//! - [`normalizer`]: Diffusion Policy's LinearNormalizer; [`ema`]: EMAModel's schedule.
//!
//! - [`policy`]: DiffusionPolicy (encoder + proprioception -> U-Net condition; loss; sampling).
//!
//! - [`adamw`]: AdamW in one pass per parameter, bit for bit burn's.
//!
//! - [`trainer`]: AdamW, warm-up + cosine, EMA, global clipping, progress, metrics, atomic
//!   checkpoints and exact resume.
#![warn(missing_docs)]

pub mod adamw;
pub mod ema;
pub mod error;
pub mod normalizer;
pub mod policy;
pub mod scheduler;
pub mod trainer;
pub mod unet;

pub use error::{DiffusionError, Result};
