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
use crate::kernels::{on_workers, HostWeights, PreparedConvs};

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

impl ResNetCnnEncoder {
    /// [`encode`](ImageEncoder::encode) with `trunk` in place of the ResNet's trunk.
    fn encode_with(
        &self,
        layer: &str,
        images: Tensor<4>,
        trunk: impl Fn(Tensor<4>) -> Tensor<4>,
    ) -> crate::Result<Tensor<2>> {
        let d = images.dims();
        if d[1] != self.in_channels || d[2] < 32 || d[3] < 32 {
            return Err(NnError::Shape {
                layer: layer.into(),
                reason: format!(
                    "images {d:?}, expected [batch, {}, >= 32, >= 32]",
                    self.in_channels
                ),
            });
        }
        Ok(self.linear.forward(self.spatial_softmax(trunk(images))))
    }

    /// The encoder with the trunk's convolutions prepared for inference on fixed weights
    /// ([`ResNet::prepare`]): the same function as [`encode`](ImageEncoder::encode).
    pub fn prepare(&self) -> PreparedCnnEncoder<'_> {
        PreparedCnnEncoder { encoder: self, convs: self.resnet.prepare() }
    }
}

impl ImageEncoder for ResNetCnnEncoder {
    /// `[B, C, H, W] -> [B, features]`.
    fn encode(&self, images: Tensor<4>) -> crate::Result<Tensor<2>> {
        self.encode_with("ResNetCnnEncoder", images, |x| self.trunk(x))
    }

    fn output(&self) -> FeatureRepresentation {
        FeatureRepresentation::Plain { dim: self.features }
    }
}

/// [`ResNetCnnEncoder`] with the trunk's convolutions prepared ([`ResNetCnnEncoder::prepare`]);
/// it borrows the encoder, whose weights therefore stay as they were prepared.
#[derive(Debug)]
pub struct PreparedCnnEncoder<'a> {
    encoder: &'a ResNetCnnEncoder,
    convs: PreparedConvs<'a>,
}

impl PreparedCnnEncoder<'_> {
    /// The same encoder with its Winograd layers' products in `precision`
    /// ([`PreparedConvs::with_host_weights`]).
    pub fn with_host_weights(self, precision: HostWeights) -> Self {
        Self { convs: self.convs.with_host_weights(precision), ..self }
    }
}

impl ImageEncoder for PreparedCnnEncoder<'_> {
    /// `[B, C, H, W] -> [B, features]`, as [`ResNetCnnEncoder`]'s, on the thread pool's workers
    /// ([`on_workers`]).
    fn encode(&self, images: Tensor<4>) -> crate::Result<Tensor<2>> {
        let e = self.encoder;
        on_workers(|| {
            e.encode_with("PreparedCnnEncoder", images, |x| e.resnet.prepared_trunk(&self.convs, x))
        })
    }

    fn output(&self) -> FeatureRepresentation {
        self.encoder.output()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    /// The prepared encoder gives the encoder's features within f32 rounding and checks its
    /// input as the encoder does.
    #[test]
    fn prepared_encoder_gives_the_same_features() {
        let d = Device::flex();
        d.seed(1);
        let enc = ResNetCnnEncoderConfig::new().with_width(8).init(&d).unwrap();
        let x = Tensor::<4>::random([2, 3, 40, 40], Distribution::Uniform(-1.0, 1.0), &d);
        let values = |t: Tensor<2>| t.into_data().try_to_vec::<f32>().unwrap();
        let prepared = enc.prepare();
        let (y, p) = (values(enc.encode(x.clone()).unwrap()), values(prepared.encode(x).unwrap()));
        assert_eq!(y.len(), 2 * 64);
        // Its small layers are one product over the batch: the same sums, in another order.
        let scale = y.iter().fold(0f32, |m, v| m.max(v.abs()));
        let err = y.iter().zip(&p).fold(0f32, |m, (a, b)| m.max((a - b).abs()));
        assert!(err <= 1e-5 * scale, "{err:.2e} of features up to {scale:.2e}");
        assert_eq!(prepared.output(), enc.output());
        let e = prepared.encode(Tensor::zeros([1, 1, 40, 40], &d)).unwrap_err().to_string();
        assert!(e.contains("PreparedCnnEncoder") && e.contains("expected [batch, 3, >= 32"), "{e}");
    }
}
