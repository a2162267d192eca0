//! Diffusion Policy's conditional 1-D U-Net.

mod blocks;
mod conditional_unet1d;
mod prepared;

pub use blocks::{
    sinusoidal_embedding, ConditionalResidualBlock1d, Conv1dBlock, ResidualBlockConvs,
};
pub use conditional_unet1d::{
    ConditionalUnet1d, ConditionalUnet1dConfig, DownLevel, UnetConvs, UpLevel,
};
pub use prepared::PreparedUnet1d;
