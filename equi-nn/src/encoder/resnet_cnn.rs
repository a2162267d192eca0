//! The Diffusion Policy / robomimic CNN baseline: a ResNet-18 trunk (torchvision layout) with
//! every BatchNorm replaced by GroupNorm(C/16 groups), SpatialSoftmax (a 1x1 conv to 32
//! keypoints, softmax over pixels, expected x/y in [-1, 1]) and a Linear to 64 features per
//! image. For 76x76 the trunk gives 512x3x3.

use burn::config::Config;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::{Device, Tensor};

use super::resnet::{ResNet, ResNetConfig};
use super::spatial_softmax::SpatialSoftmax;
use super::{FeatureRepresentation, ImageEncoder};
use crate::error::NnError;

/// Configuration of a [`ResNetCnnEncoder`]; the defaults are Diffusion Policy's.
#[derive(Config, Debug)]
pub struct ResNetCnnEncoderConfig {
    /// Image channels.
    #[config(default = 3)]
    pub in_channels: usize,
    /// Channels of the first stage (64 in ResNet-18; stages double it).
    #[config(default = 64)]
    pub width: usize,
    /// BasicBlocks per stage.
    #[config(default = "[2, 2, 2, 2]")]
    pub blocks: [usize; 4],
    /// SpatialSoftmax keypoints.
    #[config(default = 32)]
    pub keypoints: usize,
    /// Output features.
    #[config(default = 64)]
    pub features: usize,
}

/// ResNet trunk + SpatialSoftmax + Linear (see the module docs).
#[derive(Module, Debug)]
pub struct ResNetCnnEncoder {
    /// The GroupNorm ResNet trunk (no fc).
    pub resnet: ResNet,
    /// SpatialSoftmax keypoints.
    pub spatial_softmax: SpatialSoftmax,
    /// Keypoints (x, y) -> features.
    pub linear: Linear,
    in_channels: usize,
    features: usize,
}

impl ResNetCnnEncoderConfig {
    /// Builds the encoder.
    pub fn init(&self, device: &Device) -> crate::Result<ResNetCnnEncoder> {
        if self.keypoints == 0 || self.features == 0 {
            return Err(NnError::Config {
                layer: "ResNetCnnEncoder".into(),
                reason: format!(
                    "keypoints {}, features {}: both must be >= 1",
                    self.keypoints, self.features
                ),
            });
        }
        let resnet = ResNetConfig::group_norm_trunk(self.width, self.blocks)
            .with_in_channels(self.in_channels)
            .init(device)?;
        let c = self.width << 3;
        Ok(ResNetCnnEncoder {
            resnet,
            spatial_softmax: SpatialSoftmax::new(c, self.keypoints, device),
            linear: LinearConfig::new(2 * self.keypoints, self.features).init(device),
            in_channels: self.in_channels,
            features: self.features,
        })
    }
}

impl ResNetCnnEncoder {
    /// The trunk: `[B, C, H, W] -> [B, 8 width, H/32, W/32]`.
    pub fn trunk(&self, x: Tensor<4>) -> Tensor<4> {
        self.resnet.trunk(x)
    }

    /// SpatialSoftmax keypoints of a trunk map: `[B, C, H, W] -> [B, 2 K]`.
    pub fn spatial_softmax(&self, x: Tensor<4>) -> Tensor<2> {
        self.spatial_softmax.forward(x)
    }
}

impl ImageEncoder for ResNetCnnEncoder {
    /// `[B, C, H, W] -> [B, features]`.
    fn encode(&self, images: Tensor<4>) -> crate::Result<Tensor<2>> {
        let d = images.dims();
        if d[1] != self.in_channels || d[2] < 32 || d[3] < 32 {
            return Err(NnError::Shape {
                layer: "ResNetCnnEncoder".into(),
                reason: format!(
                    "images {d:?}, expected [batch, {}, >= 32, >= 32]",
                    self.in_channels
                ),
            });
        }
        Ok(self.linear.forward(self.spatial_softmax(self.trunk(images))))
    }

    fn output(&self) -> FeatureRepresentation {
        FeatureRepresentation::Plain { dim: self.features }
    }
}
