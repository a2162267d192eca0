//! Image encoders for the policy, behind one interface: an image batch in, a feature vector
//! out, plus the declared representation of the features.

mod attention_pool;
mod equi_resnet;
mod pretrained_fa;
mod regular_keypoints;
mod resnet;
mod resnet_cnn;
mod spatial_softmax;

pub use attention_pool::{AttentionPool2d, AttentionPool2dConfig};
pub use equi_resnet::{
    EquiResBlock, EquiResNetEncoder, EquiResNetEncoderConfig, ExportedEquiResNet,
    PreparedEquiResNet,
};
pub use pretrained_fa::{
    PreparedFaEncoder, PretrainedFaEncoder, PretrainedFaEncoderConfig, PretrainedTrunk,
    TrunkPooling,
};
pub use regular_keypoints::{ExportedRegularKeypoints, RegularKeypoints};
pub use resnet::{BasicBlock, Downsample, Norm, NormKind, ResNet, ResNetConfig};
pub use resnet_cnn::{PreparedCnnEncoder, ResNetCnnEncoder, ResNetCnnEncoderConfig};
pub use spatial_softmax::SpatialSoftmax;

use burn::tensor::Tensor;

use crate::error::Result;

/// How the output features of an encoder transform.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FeatureRepresentation {
    /// `fields` regular fields of C_N, field-major: feature `f * N + j` belongs to element r^j.
    Regular {
        /// N.
        group_order: usize,
        /// Number of regular fields.
        fields: usize,
    },
    /// Plain features with no declared symmetry.
    Plain {
        /// Feature count.
        dim: usize,
    },
}

impl FeatureRepresentation {
    /// The feature count.
    pub fn dim(&self) -> usize {
        match *self {
            Self::Regular { group_order, fields } => group_order * fields,
            Self::Plain { dim } => dim,
        }
    }
}

/// An image encoder: `[B, C, H, W] -> [B, output().dim()]`.
pub trait ImageEncoder {
    /// Encodes an image batch.
    fn encode(&self, images: Tensor<4>) -> Result<Tensor<2>>;
    /// The representation of the features.
    fn output(&self) -> FeatureRepresentation;
}
