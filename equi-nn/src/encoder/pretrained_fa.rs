//! The paper's best encoder, "Pretrain + FA": ImageNet normalisation, a crop (random per image
//! in training, centre in evaluation), the N rotations of Frame Averaging through a ResNet-18
//! trunk with GroupNorm (torchvision weights via `load_torchvision`), AttentionPool2d per copy
//! (CLIP style, 8 heads, 512 out) or SpatialSoftmax, and FA in regular mode: 512 features =
//! 64 regular fields of C8.

use burn::config::Config;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use std::path::Path;

use super::attention_pool::{AttentionPool2d, AttentionPool2dConfig};
use super::resnet::{ResNet, ResNetConfig};
use super::spatial_softmax::SpatialSoftmax;
use super::{FeatureRepresentation, ImageEncoder};
use crate::error::NnError;
use crate::frame_averaging::{FrameAveraging, FrameAveragingMode};
use crate::kernels::{on_workers, HostWeights, PreparedConvs};

/// How the trunk's feature map is pooled.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum TrunkPooling {
    /// CLIP's AttentionPool2d.
    Attention,
    /// SpatialSoftmax keypoints and a Linear.
    SpatialSoftmax,
}

/// Configuration of a [`PretrainedFaEncoder`]; defaults are the paper's.
#[derive(Config, Debug)]
pub struct PretrainedFaEncoderConfig {
    /// N of C_N.
    #[config(default = 8)]
    pub group_order: usize,
    /// Input image size (square).
    #[config(default = 84)]
    pub input_size: usize,
    /// Crop size fed to the trunk.
    #[config(default = 76)]
    pub crop_size: usize,
    /// ResNet width (64: ResNet-18).
    #[config(default = 64)]
    pub width: usize,
    /// BasicBlocks per stage.
    #[config(default = "[2, 2, 2, 2]")]
    pub blocks: [usize; 4],
    /// Pooling of the trunk's map.
    #[config(default = "TrunkPooling::Attention")]
    pub pooling: TrunkPooling,
    /// Attention heads.
    #[config(default = 8)]
    pub heads: usize,
    /// Output features (a multiple of N).
    #[config(default = 512)]
    pub features: usize,
}

/// The per-copy network Phi: normalisation, trunk, pooling.
#[derive(Module, Debug)]
pub struct PretrainedTrunk {
    /// The GroupNorm ResNet trunk.
    pub resnet: ResNet,
    /// Attention pooling (when chosen).
    pub attention: Option<AttentionPool2d>,
    /// SpatialSoftmax keypoints and a linear (when chosen).
    pub keypoints: Option<(SpatialSoftmax, Linear)>,
    features: usize,
}

const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

impl PretrainedTrunk {
    /// [`encode`](ImageEncoder::encode) with `trunk` in place of the ResNet's trunk.
    fn encode_with(
        &self,
        images: Tensor<4>,
        trunk: impl Fn(Tensor<4>) -> Tensor<4>,
    ) -> crate::Result<Tensor<2>> {
        let d = images.device();
        let mean =
            Tensor::<4>::from_data(TensorData::new(IMAGENET_MEAN.to_vec(), [1, 3, 1, 1]), &d);
        let std = Tensor::<4>::from_data(TensorData::new(IMAGENET_STD.to_vec(), [1, 3, 1, 1]), &d);
        let map = trunk((images - mean) / std);
        if let Some(att) = &self.attention {
            return att.forward(map);
        }
        let (keypoints, linear) = self.keypoints.as_ref().expect("one pooling is set");
        Ok(linear.forward(keypoints.forward(map)))
    }
}

impl ImageEncoder for PretrainedTrunk {
    /// `[B, 3, H, W]` in [0, 1] -> `[B, features]`.
    fn encode(&self, images: Tensor<4>) -> crate::Result<Tensor<2>> {
        self.encode_with(images, |x| self.resnet.trunk(x))
    }

    fn output(&self) -> FeatureRepresentation {
        FeatureRepresentation::Plain { dim: self.features }
    }
}

/// Crop + Frame Averaging over [`PretrainedTrunk`] (see the module docs).
#[derive(Module, Debug)]
pub struct PretrainedFaEncoder {
    /// The frame-averaged trunk.
    pub fa: FrameAveraging<PretrainedTrunk>,
    input_size: usize,
    crop_size: usize,
    /// Random crops (training) or centre crops (evaluation).
    pub random_crop: bool,
}

impl PretrainedFaEncoderConfig {
    /// Builds the encoder (random weights; see [`PretrainedFaEncoder::load_torchvision`]).
    pub fn init(&self, device: &Device) -> crate::Result<PretrainedFaEncoder> {
        let bad = |reason: String| NnError::Config { layer: "PretrainedFaEncoder".into(), reason };
        if self.crop_size > self.input_size || self.crop_size < 32 {
            return Err(bad(format!(
                "crop {} must be in [32, input {}]",
                self.crop_size, self.input_size
            )));
        }
        let resnet = ResNetConfig::group_norm_trunk(self.width, self.blocks).init(device)?;
        let c = self.width << 3;
        let side = ResNet::trunk_size(self.crop_size);
        let (attention, keypoints) = match self.pooling {
            TrunkPooling::Attention => (
                Some(
                    AttentionPool2dConfig::new(side, c, self.heads)
                        .with_output_dim(Some(self.features))
                        .init(device)?,
                ),
                None,
            ),
            TrunkPooling::SpatialSoftmax => (
                None,
                Some((
                    SpatialSoftmax::new(c, 32, device),
                    LinearConfig::new(64, self.features).init(device),
                )),
            ),
        };
        let trunk = PretrainedTrunk { resnet, attention, keypoints, features: self.features };
        let fa = FrameAveraging::new(trunk, self.group_order, FrameAveragingMode::Regular)?;
        Ok(PretrainedFaEncoder {
            fa,
            input_size: self.input_size,
            crop_size: self.crop_size,
            random_crop: false,
        })
    }
}

impl PretrainedFaEncoder {
    /// Reads torchvision ResNet weights (e.g. `resnet18-f37072fd.pth`) into the trunk's convs;
    /// the GroupNorms stay freshly initialised, as in the paper.
    pub fn load_torchvision(mut self, path: impl AsRef<Path>) -> crate::Result<Self> {
        self.fa.inner.resnet = self.fa.inner.resnet.load_torchvision(path)?;
        Ok(self)
    }

    /// Crops `[B, C, S, S]` to the crop size: centre, or a random offset per image.
    pub fn crop(&self, images: Tensor<4>) -> Tensor<4> {
        let [b, _, h, w] = images.dims();
        let c = self.crop_size;
        if !self.random_crop {
            let (t, l) = ((h - c) / 2, (w - c) / 2);
            return images.narrow(2, t, c).narrow(3, l, c);
        }
        let span = (h - c + 1).min(w - c + 1) as f64;
        let offsets: Vec<f32> =
            Tensor::<1>::random([2 * b], Distribution::Uniform(0.0, span), &images.device())
                .into_data()
                .try_to_vec()
                .expect("float offsets");
        let crops = (0..b)
            .map(|i| {
                let (t, l) = (offsets[2 * i] as usize, offsets[2 * i + 1] as usize);
                images.clone().narrow(0, i, 1).narrow(2, t.min(h - c), c).narrow(3, l.min(w - c), c)
            })
            .collect();
        Tensor::cat(crops, 0)
    }
}

impl PretrainedFaEncoder {
    /// The input checked against the configured size, then cropped.
    fn checked_crop(&self, images: Tensor<4>) -> crate::Result<Tensor<4>> {
        let d = images.dims();
        if d[1] != 3 || d[2] != self.input_size || d[3] != self.input_size {
            return Err(NnError::Shape {
                layer: "PretrainedFaEncoder".into(),
                reason: format!("images {d:?}, expected [batch, 3, {0}, {0}]", self.input_size),
            });
        }
        Ok(self.crop(images))
    }

    /// The encoder with the trunk's convolutions prepared for inference on fixed weights
    /// ([`ResNet::prepare`]): the same function as [`encode`](ImageEncoder::encode).
    pub fn prepare(&self) -> PreparedFaEncoder<'_> {
        let trunk = &self.fa.inner;
        PreparedFaEncoder {
            encoder: self,
            trunk: PreparedTrunk { trunk, convs: trunk.resnet.prepare() },
        }
    }
}

impl ImageEncoder for PretrainedFaEncoder {
    /// `[B, 3, S, S]` in [0, 1] -> `[B, features]`, regular fields of C_N.
    fn encode(&self, images: Tensor<4>) -> crate::Result<Tensor<2>> {
        self.fa.encode(self.checked_crop(images)?)
    }

    fn output(&self) -> FeatureRepresentation {
        self.fa.output()
    }
}

/// [`PretrainedTrunk`] with its ResNet's convolutions prepared.
#[derive(Debug)]
struct PreparedTrunk<'a> {
    trunk: &'a PretrainedTrunk,
    convs: PreparedConvs<'a>,
}

impl ImageEncoder for PreparedTrunk<'_> {
    fn encode(&self, images: Tensor<4>) -> crate::Result<Tensor<2>> {
        self.trunk.encode_with(images, |x| self.trunk.resnet.prepared_trunk(&self.convs, x))
    }

    fn output(&self) -> FeatureRepresentation {
        self.trunk.output()
    }
}

/// [`PretrainedFaEncoder`] with the trunk's convolutions prepared
/// ([`PretrainedFaEncoder::prepare`]); it borrows the encoder, whose weights therefore stay as
/// they were prepared.
#[derive(Debug)]
pub struct PreparedFaEncoder<'a> {
    encoder: &'a PretrainedFaEncoder,
    trunk: PreparedTrunk<'a>,
}

impl PreparedFaEncoder<'_> {
    /// The same encoder with its trunk's products in `precision`
    /// ([`PreparedConvs::with_host_weights`]).
    pub fn with_host_weights(self, precision: HostWeights) -> Self {
        let PreparedTrunk { trunk, convs } = self.trunk;
        let trunk = PreparedTrunk { trunk, convs: convs.with_host_weights(precision) };
        Self { trunk, ..self }
    }
}

impl ImageEncoder for PreparedFaEncoder<'_> {
    /// `[B, 3, S, S]` in [0, 1] -> `[B, features]`, as [`PretrainedFaEncoder`]'s, on the thread
    /// pool's workers ([`on_workers`]).
    fn encode(&self, images: Tensor<4>) -> crate::Result<Tensor<2>> {
        let crop = self.encoder.checked_crop(images)?;
        on_workers(|| self.encoder.fa.encode_with(&self.trunk, crop))
    }

    fn output(&self) -> FeatureRepresentation {
        self.encoder.output()
    }
}
