//! Diffusion Policy's conditional 1-D U-Net.

mod blocks;
mod conditional_unet1d;
// The backend extension names ndarray, which burn 0.22 deprecates in favour of flex.
#[allow(deprecated)]
mod conv1d_op;
mod matmul_conv;
// The backend extension names ndarray, which burn 0.22 deprecates in favour of flex.
#[allow(deprecated)]
pub mod mish;
mod prepared;
mod skinny_matmul;

pub use blocks::{
    sinusoidal_embedding, ConditionalResidualBlock1d, Conv1dBlock, ResidualBlockConvs,
};
pub use conditional_unet1d::{
    ConditionalUnet1d, ConditionalUnet1dConfig, DownLevel, UnetConvs, UpLevel,
};
pub use matmul_conv::MatmulConv1d;
pub use prepared::PreparedUnet1d;
