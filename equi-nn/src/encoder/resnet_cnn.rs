//! The Diffusion Policy / robomimic CNN baseline: a ResNet-18 trunk (torchvision layout and
//! parameter names) with every BatchNorm replaced by GroupNorm(C/16 groups), SpatialSoftmax
//! (a 1x1 conv to 32 keypoints, softmax over pixels, expected x/y in [-1, 1]) and a Linear to
//! 64 features per image. For 76x76 the trunk gives 512x3x3.

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, Linear, LinearConfig, PaddingConfig2d};
use burn::tensor::activation::{relu, softmax};
use burn::tensor::module::max_pool2d;
use burn::tensor::ops::MaxPoolOptions;
use burn::tensor::{Device, Tensor, TensorData};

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
    #[config(default = "vec![2, 2, 2, 2]")]
    pub blocks: Vec<usize>,
    /// SpatialSoftmax keypoints.
    #[config(default = 32)]
    pub keypoints: usize,
    /// Output features.
    #[config(default = 64)]
    pub features: usize,
}

fn conv(cin: usize, cout: usize, k: usize, stride: usize, pad: usize, device: &Device) -> Conv2d {
    Conv2dConfig::new([cin, cout], [k, k])
        .with_stride([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
        .with_bias(false)
        .init(device)
}

fn norm(c: usize, device: &Device) -> GroupNorm {
    GroupNormConfig::new((c / 16).max(1), c).init(device)
}

/// torchvision's BasicBlock with GroupNorm.
#[derive(Module, Debug)]
pub struct BasicBlock {
    /// 3x3, stride s.
    pub conv1: Conv2d,
    /// Norm after conv1.
    pub bn1: GroupNorm,
    /// 3x3.
    pub conv2: Conv2d,
    /// Norm after conv2.
    pub bn2: GroupNorm,
    /// 1x1 projection and norm when the shape changes.
    pub downsample: Option<Downsample>,
}

/// The projection shortcut of a BasicBlock.
#[derive(Module, Debug)]
pub struct Downsample {
    /// 1x1, stride s.
    pub conv: Conv2d,
    /// Norm.
    pub bn: GroupNorm,
}

impl BasicBlock {
    fn new(cin: usize, cout: usize, stride: usize, device: &Device) -> Self {
        let downsample = (stride != 1 || cin != cout).then(|| Downsample {
            conv: conv(cin, cout, 1, stride, 0, device),
            bn: norm(cout, device),
        });
        Self {
            conv1: conv(cin, cout, 3, stride, 1, device),
            bn1: norm(cout, device),
            conv2: conv(cout, cout, 3, 1, 1, device),
            bn2: norm(cout, device),
            downsample,
        }
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let shortcut = match &self.downsample {
            Some(d) => d.bn.forward(d.conv.forward(x.clone())),
            None => x.clone(),
        };
        let h = relu(self.bn1.forward(self.conv1.forward(x)));
        relu(self.bn2.forward(self.conv2.forward(h)) + shortcut)
    }
}

/// ResNet trunk + SpatialSoftmax + Linear (see the module docs).
#[derive(Module, Debug)]
pub struct ResNetCnnEncoder {
    /// 7x7 stride-2 stem.
    pub conv1: Conv2d,
    /// Stem norm.
    pub bn1: GroupNorm,
    /// The four stages (`layer1` .. `layer4` in torchvision).
    pub layers: Vec<Vec<BasicBlock>>,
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
        if self.width == 0 || self.keypoints == 0 || self.features == 0 || self.blocks.is_empty() {
            return Err(NnError::Config {
                layer: "ResNetCnnEncoder".into(),
                reason: format!(
                    "width {}, keypoints {}, features {}, {} stages: all must be >= 1",
                    self.width,
                    self.keypoints,
                    self.features,
                    self.blocks.len()
                ),
            });
        }
        let mut layers = vec![];
        let mut c = self.width;
        for (i, &n) in self.blocks.iter().enumerate() {
            let cout = self.width << i;
            let stride = if i == 0 { 1 } else { 2 };
            let stage = (0..n.max(1))
                .map(|j| {
                    let b = BasicBlock::new(c, cout, if j == 0 { stride } else { 1 }, device);
                    c = cout;
                    b
                })
                .collect();
            layers.push(stage);
        }
        Ok(ResNetCnnEncoder {
            conv1: conv(self.in_channels, self.width, 7, 2, 3, device),
            bn1: norm(self.width, device),
            layers,
            keypoint_conv: Conv2dConfig::new([c, self.keypoints], [1, 1]).init(device),
            linear: LinearConfig::new(2 * self.keypoints, self.features).init(device),
            in_channels: self.in_channels,
            features: self.features,
        })
    }
}

impl ResNetCnnEncoder {
    /// The trunk: `[B, C, H, W] -> [B, 8 width, H/32, W/32]` (512x3x3 for 76x76).
    pub fn trunk(&self, x: Tensor<4>) -> Tensor<4> {
        let x = relu(self.bn1.forward(self.conv1.forward(x)));
        let mut x =
            max_pool2d(x, MaxPoolOptions::new([3, 3]).with_stride([2, 2]).with_padding([1, 1]));
        for stage in &self.layers {
            for block in stage {
                x = block.forward(x);
            }
        }
        x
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
