//! The Diffusion Policy / robomimic CNN baseline: a ResNet-18 trunk (torchvision layout) with
//! every BatchNorm replaced by GroupNorm(C/16 groups), SpatialSoftmax (a 1x1 conv to 32
//! keypoints, softmax over pixels, expected x/y in [-1, 1]) and a Linear to 64 features per
//! image. For 76x76 the trunk gives 512x3x3.

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::softmax;
use burn::tensor::{Device, Tensor, TensorData};

use super::resnet::{NormKind, ResNet, ResNetConfig};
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
    /// SpatialSoftmax's 1x1 conv to the keypoint maps.
    pub keypoint_conv: Conv2d,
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
        let resnet = ResNetConfig::new()
            .with_in_channels(self.in_channels)
            .with_width(self.width)
            .with_blocks(self.blocks)
            .with_norm(NormKind::Group)
            .with_num_classes(None)
            .init(device)?;
        let c = self.width << 3;
        Ok(ResNetCnnEncoder {
            resnet,
            keypoint_conv: Conv2dConfig::new([c, self.keypoints], [1, 1]).init(device),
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

    /// SpatialSoftmax: `[B, C, H, W] -> [B, 2 K]`, expected (x, y) of each keypoint map, x and
    /// y in [-1, 1] along the columns and rows (robomimic's layout: x0, y0, x1, y1, ...).
    pub fn spatial_softmax(&self, x: Tensor<4>) -> Tensor<2> {
        let maps = self.keypoint_conv.forward(x);
        let [b, k, h, w] = maps.dims();
        let att = softmax(maps.reshape([b, k, h * w]), 2);
        let lin = |n: usize| {
            (0..n).map(move |i| if n == 1 { 0.0 } else { -1.0 + 2.0 * i as f32 / (n - 1) as f32 })
        };
        let px: Vec<f32> = (0..h).flat_map(|_| lin(w)).collect();
        let py: Vec<f32> = lin(h).flat_map(|y| std::iter::repeat_n(y, w)).collect();
        let pos =
            Tensor::<2>::from_data(TensorData::new([px, py].concat(), [2, h * w]), &att.device());
        // [B, K, HW] x [HW, 2] -> [B, K, 2].
        let xy = att.matmul(pos.transpose().unsqueeze_dim::<3>(0));
        xy.reshape([b, 2 * k])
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
