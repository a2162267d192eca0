//! equi-nn: equivariant burn modules on the steerable bases of `equi-core`.
//!
//! - [`FieldType`] and [`GeometricTensor`]: feature maps that know how they transform, and the
//!   group action on them;
//! - [`R2Conv`]: G-steerable convolution, exportable to a plain burn `Conv2d`;
//! - pointwise nonlinearities, InnerBatchNorm, (antialiased) pooling, group pooling and
//!   restriction to subgroups;
//! - [`encoder`]: the paper's equivariant ResNet encoder and the CNN baseline;
//! - [`FrameAveraging`]: C_N-equivariance (or invariance) for any image encoder;
//! - [`kernels`]: CPU fast paths (conv2d and its backward, GroupNorm, ELU) that the layers call,
//!   each computing what burn's operation computes.
//!
//! An [`R2Conv`] commutes with the group: transforming the input by `g` transforms the output
//! by `g` (exactly for quarter turns of the pixel grid):
//!
//! ```
//! use burn::tensor::{Device, Distribution, Tensor};
//! use equi_core::Group;
//! use equi_nn::{FieldType, GeometricTensor, R2ConvConfig};
//!
//! # fn main() -> equi_nn::Result<()> {
//! let device = Device::flex();
//! let c8 = Group::cyclic(8)?;
//! let (rgb, hidden) = (FieldType::trivial(c8, 3), FieldType::regular(c8, 2));
//! let conv = R2ConvConfig::new(rgb.clone(), hidden, 3).with_padding(1).init(&device)?;
//! let x = GeometricTensor::new(Tensor::random([1, 3, 16, 16], Distribution::Default, &device), rgb)?;
//! let g = c8.element(2)?; // a quarter turn
//! let gy = conv.forward(x.clone())?.transform(g)?.tensor; // g . conv(x): [1, 16, 16, 16]
//! let yg = conv.forward(x.transform(g)?)?.tensor; // conv(g . x)
//! let diff: f32 = (gy - yg).abs().max().into_scalar();
//! assert!(diff < 1e-4);
//! # Ok(())
//! # }
//! ```
#![warn(missing_docs)]

pub mod encoder;
pub mod error;
pub mod field_type;
pub mod frame_averaging;
pub mod geometric_tensor;
// The backend extensions name ndarray, which burn 0.22 deprecates in favour of flex.
#[allow(deprecated)]
pub mod kernels;
pub mod normalization;
pub mod pointwise;
pub mod pooling;
pub mod r2conv;
pub mod restriction;

pub use error::{NnError, Result};
pub use field_type::{FieldRun, FieldType};
pub use frame_averaging::{FrameAveraging, FrameAveragingMode};
pub use geometric_tensor::GeometricTensor;
pub use normalization::InnerBatchNorm;
pub use pointwise::{Nonlinearity, PointwiseNonlinearity};
pub use pooling::{AntialiasedPool, GroupPooling, PointwiseMaxPool};
pub use r2conv::{R2Conv, R2ConvConfig};
pub use restriction::RestrictionModule;
