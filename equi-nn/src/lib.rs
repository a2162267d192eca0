//! equi-nn: equivariant burn modules on the steerable bases of `equi-core`.
//!
//! - [`FieldType`] and [`GeometricTensor`]: feature maps that know how they transform, and the
//!   group action on them;
//! - [`R2Conv`]: G-steerable convolution, exportable to a plain burn `Conv2d`;
//! - pointwise nonlinearities, InnerBatchNorm, (antialiased) pooling, group pooling and
//!   restriction to subgroups;
//! - [`encoder`]: the paper's equivariant ResNet encoder and the CNN baseline;
//! - [`FrameAveraging`]: C_N-equivariance (or invariance) for any image encoder;
//! - [`conv2d`] and [`group_norm`]: burn's conv2d and GroupNorm with their own training backward
//!   on the CPU backends; [`elu`](mod@elu): ELU as one fused operation there.
#![warn(missing_docs)]

// The backend extension names ndarray, which burn 0.22 deprecates in favour of flex.
#[allow(deprecated)]
pub mod conv2d;
pub mod elementwise;
#[allow(deprecated)]
pub mod elu;
pub mod encoder;
pub mod error;
pub mod field_type;
pub mod frame_averaging;
pub mod geometric_tensor;
// The backend extension names ndarray, which burn 0.22 deprecates in favour of flex.
#[allow(deprecated)]
pub mod group_norm;
pub mod normalization;
pub mod pointwise;
pub mod pooling;
pub mod r2conv;
pub mod restriction;
pub mod tiled_conv;

pub use error::{NnError, Result};
pub use field_type::{FieldRun, FieldType};
pub use frame_averaging::{FrameAveraging, FrameAveragingMode};
pub use geometric_tensor::GeometricTensor;
pub use normalization::InnerBatchNorm;
pub use pointwise::{Nonlinearity, PointwiseNonlinearity};
pub use pooling::{AntialiasedPool, GroupPooling, PointwiseMaxPool};
pub use r2conv::{R2Conv, R2ConvConfig};
pub use restriction::RestrictionModule;
