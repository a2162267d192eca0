//! Frame Averaging makes non-equivariant modules (a random MLP on pixels, a random ResNet
//! trunk) C_N-equivariant: exact for quarter turns, approximate at 45 degrees; the unwrapped
//! modules fail the same test.

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use equi_core::{Group, GroupElement};
use equi_nn::encoder::{
    FeatureRepresentation, ImageEncoder, ResNetCnnEncoder, ResNetCnnEncoderConfig,
};
use equi_nn::geometric_tensor::{apply_fibre, transform_image};
use equi_nn::{FieldType, FrameAveraging, FrameAveragingMode, Result};

/// The crate's folder, read when the test runs (cargo sets it then), so a binary built from
/// another checkout in a shared target folder reads this checkout's fixtures.
fn manifest_dir() -> String {
    std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").into())
}

/// A random MLP on flattened pixels: nothing equivariant about it.
#[derive(Module, Debug)]
struct PixelMlp {
    l1: Linear,
    l2: Linear,
    out: usize,
}

impl PixelMlp {
    fn new(pixels: usize, out: usize, dev: &Device) -> Self {
        Self {
            l1: LinearConfig::new(pixels, 64).init(dev),
            l2: LinearConfig::new(64, out).init(dev),
            out,
        }
    }
}

impl ImageEncoder for PixelMlp {
    fn encode(&self, images: Tensor<4>) -> Result<Tensor<2>> {
        let b = images.dims()[0];
        let flat = images.reshape([b as i64, -1]);
        Ok(self.l2.forward(burn::tensor::activation::relu(self.l1.forward(flat))))
    }
    fn output(&self) -> FeatureRepresentation {
        FeatureRepresentation::Plain { dim: self.out }
    }
}

fn dev() -> Device {
    Device::flex()
}

/// Replaces every parameter by deterministic uniform values of the same standard deviation
/// (tensors with none, such as norm affines, are kept), so that a test does not depend on the
/// device RNG that parallel tests share.
struct Reinit(u64);

impl burn::module::ModuleMapper for Reinit {
    fn map_float<const D: usize>(
        &mut self,
        p: burn::module::Param<Tensor<D>>,
    ) -> burn::module::Param<Tensor<D>> {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut s = self.0;
        p.map(|t| {
            let dims = t.dims();
            let vals: Vec<f32> = t.clone().into_data().try_to_vec().unwrap();
            let n = vals.len() as f32;
            let mean = vals.iter().sum::<f32>() / n;
            let std = (vals.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / n).sqrt();
            if std == 0.0 {
                return t;
            }
            let a = 3f32.sqrt() * std;
            let new: Vec<f32> = (0..vals.len())
                .map(|_| {
                    s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    ((s >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0) * a
                })
                .collect();
            Tensor::from_data(TensorData::new(new, dims), &t.device())
        })
    }
}

fn rel(a: Tensor<2>, b: Tensor<2>) -> f32 {
    let scale = b.clone().abs().max().into_scalar::<f32>();
    (a - b).abs().max().into_scalar::<f32>() / scale.max(1e-12)
}

/// `rho(g)` on `[B, fields * N]` regular features.
fn act_regular(y: Tensor<2>, n: usize, g: GroupElement) -> Tensor<2> {
    let [b, d] = y.dims();
    let ft = FieldType::regular(Group::cyclic(n).unwrap(), d / n);
    apply_fibre(y.reshape([b, d, 1, 1]), &ft, g).reshape([b, d])
}

/// Max relative equivariance error of `enc` under the quarter turns of C_n (regular output) or
/// its invariance (plain output).
fn quarter_turn_error<E: ImageEncoder>(enc: &E, n: usize, x: &Tensor<4>) -> f32 {
    let group = Group::cyclic(n).unwrap();
    let y = enc.encode(x.clone()).unwrap();
    (0..n)
        .filter(|k| (4 * k) % n == 0)
        .map(|k| {
            let g = GroupElement::rotation(k);
            let lhs = enc.encode(transform_image(x.clone(), group, g)).unwrap();
            let rhs = match enc.output() {
                FeatureRepresentation::Regular { group_order, .. } => {
                    act_regular(y.clone(), group_order, g)
                }
                FeatureRepresentation::Plain { .. } => y.clone(),
            };
            rel(lhs, rhs)
        })
        .fold(0.0, f32::max)
}

#[test]
fn frame_averaging_makes_an_mlp_and_a_resnet_equivariant() {
    let d = dev();
    let x = Tensor::<4>::random([2, 3, 32, 32], Distribution::Normal(0.0, 1.0), &d);
    for n in [4, 8] {
        let mlp = PixelMlp::new(3 * 32 * 32, 16, &d);
        // Negative control: the MLP itself is neither invariant nor equivariant.
        let fake = FrameAveraging::new(mlp.clone(), n, FrameAveragingMode::Regular).unwrap();
        let raw = fake.inner.encode(x.clone()).unwrap();
        let moved = fake
            .inner
            .encode(transform_image(
                x.clone(),
                Group::cyclic(n).unwrap(),
                GroupElement::rotation(n / 4),
            ))
            .unwrap();
        assert!(
            rel(moved.clone(), act_regular(raw.clone(), n, GroupElement::rotation(n / 4))) > 0.1
        );
        assert!(rel(moved, raw) > 0.1);
        for mode in [
            FrameAveragingMode::Invariant,
            FrameAveragingMode::Regular,
            FrameAveragingMode::Stacked,
        ] {
            let fa = FrameAveraging::new(mlp.clone(), n, mode).unwrap();
            let err = quarter_turn_error(&fa, n, &x);
            assert!(err < 1e-5, "MLP C{n} {mode:?}: {err:.2e}");
        }
    }
    let resnet: ResNetCnnEncoder =
        ResNetCnnEncoderConfig::new().with_width(8).with_features(16).init(&d).unwrap();
    let fa = FrameAveraging::new(resnet, 8, FrameAveragingMode::Regular).unwrap();
    assert_eq!(fa.output(), FeatureRepresentation::Regular { group_order: 8, fields: 2 });
    let err = quarter_turn_error(&fa, 8, &x);
    assert!(err < 1e-5, "ResNet C8 regular: {err:.2e}");
    let inv = FrameAveraging::new(fa.inner.clone(), 4, FrameAveragingMode::Invariant).unwrap();
    assert!(quarter_turn_error(&inv, 4, &x) < 1e-5);
    assert!(FrameAveraging::new(PixelMlp::new(12, 6, &d), 4, FrameAveragingMode::Regular).is_err());
}

/// A smooth image: wide Gaussian bumps, evaluated at `a^-1 x`.
fn smooth(size: usize, a: nalgebra::Matrix2<f64>, d: &Device) -> Tensor<4> {
    let c = (size as f64 - 1.0) / 2.0;
    let inv = a.try_inverse().unwrap();
    let mut v = vec![];
    for ch in 0..3 {
        for row in 0..size {
            for col in 0..size {
                let p = inv * nalgebra::Vector2::new(col as f64 - c, c - row as f64);
                let val: f64 = (0..4)
                    .map(|i| {
                        let t = (ch * 4 + i) as f64;
                        let (bx, by) = (0.3 * c * (1.3 * t).sin(), 0.3 * c * (2.1 * t).cos());
                        (0.7 * t).cos()
                            * (-((p.x - bx).powi(2) + (p.y - by).powi(2)) / (2.0 * 16.0)).exp()
                    })
                    .sum();
                v.push(val as f32);
            }
        }
    }
    Tensor::from_data(TensorData::new(v, [1, 3, size, size]), d)
}

/// Relative L2 error of FA at the 45-degree elements on a smooth input of `size`.
fn error_at_45<E: ImageEncoder>(fa: &FrameAveraging<E>, size: usize, d: &Device) -> f32 {
    let c8 = Group::cyclic(8).unwrap();
    let y = fa.encode(smooth(size, nalgebra::Matrix2::identity(), d)).unwrap();
    [1, 3, 5]
        .iter()
        .map(|&k| {
            let g = GroupElement::rotation(k);
            let lhs = fa.encode(smooth(size, c8.action_matrix(g), d)).unwrap();
            let rhs = act_regular(y.clone(), 8, g);
            ((lhs - rhs.clone()).powf_scalar(2.0).sum().into_scalar::<f32>()
                / rhs.powf_scalar(2.0).sum().into_scalar::<f32>())
            .sqrt()
        })
        .fold(0.0, f32::max)
}

#[test]
fn frame_averaging_at_45_degrees_is_within_2_percent() {
    // Five fixed initialisations of each module (the error depends on the weights).
    let d = dev();
    for seed in 0..5 {
        let mlp = PixelMlp::new(3 * 33 * 33, 16, &d).map(&mut Reinit(seed));
        let mlp = FrameAveraging::new(mlp, 8, FrameAveragingMode::Regular).unwrap();
        let err = error_at_45(&mlp, 33, &d);
        println!("FA(MLP) at 45 degrees, init {seed}: {:.3}%", 100.0 * err);
        assert!(err < 0.02, "MLP init {seed}: {:.3}%", 100.0 * err);
        let resnet =
            ResNetCnnEncoderConfig::new().with_width(8).with_features(16).init(&d).unwrap();
        let fa = FrameAveraging::new(
            resnet.map(&mut Reinit(100 + seed)),
            8,
            FrameAveragingMode::Regular,
        )
        .unwrap();
        let err = error_at_45(&fa, 65, &d);
        println!("FA(ResNet) at 45 degrees, init {seed}: {:.3}%", 100.0 * err);
        assert!(err < 0.02, "ResNet init {seed}: {:.3}%", 100.0 * err);
    }
}

#[test]
fn pretrained_fa_encoder_is_equivariant_and_loads_torchvision_weights() {
    use equi_nn::encoder::{PretrainedFaEncoderConfig, TrunkPooling};
    let d = dev();
    let c8 = Group::cyclic(8).unwrap();
    let x = Tensor::<4>::random([2, 3, 84, 84], Distribution::Default, &d);
    for pooling in [TrunkPooling::Attention, TrunkPooling::SpatialSoftmax] {
        let enc = PretrainedFaEncoderConfig::new()
            .with_width(8)
            .with_blocks([1, 1, 1, 1])
            .with_features(16)
            .with_pooling(pooling)
            .init(&d)
            .unwrap();
        assert_eq!(enc.output(), FeatureRepresentation::Regular { group_order: 8, fields: 2 });
        let y = enc.encode(x.clone()).unwrap();
        assert_eq!(y.dims(), [2, 16]);
        for k in [2, 4, 6] {
            let g = GroupElement::rotation(k);
            let lhs = enc.encode(transform_image(x.clone(), c8, g)).unwrap();
            let err = rel(lhs, act_regular(y.clone(), 8, g));
            assert!(err < 1e-5, "{pooling:?} r^{k}: {err:.2e}");
        }
    }
    // torchvision weights go into the GroupNorm trunk (the fixture is width 8, [1, 1, 1, 1]).
    let path = format!("{}/tests/reference/resnet_fixture.pth", manifest_dir());
    let enc = PretrainedFaEncoderConfig::new()
        .with_width(8)
        .with_blocks([1, 1, 1, 1])
        .with_features(16)
        .init(&d)
        .unwrap();
    let before = enc.fa.inner.resnet.conv1.weight.val();
    let enc = enc.load_torchvision(&path).unwrap();
    let after = enc.fa.inner.resnet.conv1.weight.val();
    assert!((before - after).abs().max().into_scalar::<f32>() > 1e-3);
    // Random crops move with each call and stay inside the image.
    let mut train = enc;
    train.random_crop = true;
    let a = train.crop(x.clone());
    assert_eq!(a.dims(), [2, 3, 76, 76]);
    let e = train.encode(Tensor::zeros([1, 3, 76, 76], &d)).unwrap_err();
    assert!(e.to_string().contains("expected [batch, 3, 84, 84]"), "{e}");
}

/// The prepared FA8 ResNet-18 (Winograd filters transformed once) gives the encoder's features
/// within f32 rounding: the 3x3 blocks run the same Winograd code on the same filters, the last
/// stride-2 layers (3x3 outputs) one product over the 8 copies instead of one per copy.
#[test]
fn prepared_pretrained_fa_encoder_gives_the_same_features() {
    use equi_nn::encoder::PretrainedFaEncoderConfig;
    let d = dev();
    let enc = PretrainedFaEncoderConfig::new().with_input_size(76).init(&d).unwrap();
    let x = Tensor::<4>::random([1, 3, 76, 76], Distribution::Default, &d);
    let y = enc.encode(x.clone()).unwrap().into_data().try_to_vec::<f32>().unwrap();
    let prepared = enc.prepare();
    assert_eq!(prepared.output(), enc.output());
    let p = prepared.encode(x).unwrap().into_data().try_to_vec::<f32>().unwrap();
    let scale = y.iter().fold(0f32, |m, v| m.max(v.abs()));
    let err = y.iter().zip(&p).fold(0f32, |m, (a, b)| m.max((a - b).abs()));
    assert!(err <= 1e-5 * scale, "{err:.2e} of features up to {scale:.2e}");
    let e = prepared.encode(Tensor::zeros([1, 3, 84, 84], &d)).unwrap_err();
    assert!(e.to_string().contains("expected [batch, 3, 76, 76]"), "{e}");
}
