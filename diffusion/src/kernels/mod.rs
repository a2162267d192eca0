//! CPU fast paths of the U-Net: each computes what burn's operations compute (tested against
//! them), with weights laid out once and fewer copies. The U-Net's layers call them through the
//! items re-exported here; wgpu and dtypes other than f32 take burn's operations.
//!
//! - [`MatmulConv1d`]: a 1-D (transposed) convolution as one matrix product, its weight laid out
//!   once; on the CPU its product is one differentiable operation (`conv1d_op.rs`), and one with
//!   a few columns, as batch-1 sampling runs, reads the weights once, packed in row panels
//!   (equi-nn's `kernels::skinny_matmul`), in f32 or, by choice ([`HostWeights`]), in bfloat16.
//! - [`mish`](mod@mish): Mish as one pass with one `exp` per element, forward and backward.

// The backend extensions name ndarray, which burn 0.22 deprecates in favour of flex.
#[allow(deprecated)]
mod conv1d_op;
mod matmul_conv;
#[allow(deprecated)]
pub mod mish;
use equi_nn::kernels::skinny_matmul;

pub use equi_nn::kernels::HostWeights;
pub use matmul_conv::MatmulConv1d;
pub use mish::mish;
