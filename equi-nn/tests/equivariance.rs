//! Equivariance of every layer and of the encoder under explicit group elements, the export,
//! gradients, the parameter count of the paper encoder, and bad input.

use burn::module::Module;
use burn::nn::conv::Conv2dConfig;
use burn::optim::{AdamWConfig, GradientsParams};
use burn::tensor::{Device, Distribution, Tensor};
use equi_core::{Group, GroupElement, IrrepId, Representation};
use equi_nn::encoder::{EquiResNetEncoderConfig, ImageEncoder};
use equi_nn::geometric_tensor::{is_grid_symmetry, transform_image};
use equi_nn::kernels::HostWeights;
use equi_nn::{
    FieldType, GeometricTensor, GroupPooling, NnError, Nonlinearity, PointwiseMaxPool,
    PointwiseNonlinearity, R2ConvConfig,
};

fn device() -> Device {
    let d = Device::flex();
    d.seed(0);
    d
}

fn random(shape: [usize; 4], device: &Device) -> Tensor<4> {
    Tensor::random(shape, Distribution::Normal(0.0, 1.0), device)
}

fn rel_err(a: Tensor<4>, b: Tensor<4>) -> f32 {
    let scale = b.clone().abs().max().into_scalar::<f32>();
    (a - b).abs().max().into_scalar::<f32>() / scale.max(1e-12)
}

/// [`rel_err`] of two feature matrices `[B, F]`.
fn rel_err_2d(a: Tensor<2>, b: Tensor<2>) -> f32 {
    let [n, f] = b.dims();
    rel_err(a.reshape([n, f, 1, 1]), b.reshape([n, f, 1, 1]))
}

/// The elements of `group` that map the pixel grid onto itself.
fn exact_elements(group: Group) -> Vec<GroupElement> {
    group.elements().into_iter().filter(|&g| is_grid_symmetry(group, g)).collect()
}

/// `max over g of |f(g . x) - g . f(x)| / |f(x)|` for a map between geometric tensors.
fn equivariance_error(
    x: &GeometricTensor,
    elements: &[GroupElement],
    f: impl Fn(GeometricTensor) -> GeometricTensor,
) -> f32 {
    let fx = f(x.clone());
    elements
        .iter()
        .map(|&g| rel_err(f(x.transform(g).unwrap()).tensor, fx.transform(g).unwrap().tensor))
        .fold(0.0, f32::max)
}

fn field_types(group: Group) -> Vec<FieldType> {
    let reg = Representation::regular(group);
    let t = Representation::trivial(group);
    let last = *group.irreps().last().unwrap();
    let irrep = Representation::irrep(group, last).unwrap();
    vec![
        FieldType::trivial(group, 3),
        FieldType::regular(group, 2),
        FieldType::new(group, vec![t.clone(), reg.clone(), irrep.clone(), reg, t]).unwrap(),
        FieldType::new(group, vec![irrep.clone(), irrep]).unwrap(),
    ]
}

fn groups() -> Vec<Group> {
    vec![Group::cyclic(4).unwrap(), Group::dihedral(4).unwrap(), Group::cyclic(8).unwrap()]
}

#[test]
fn r2conv_is_equivariant_for_quarter_turns_and_flips() {
    let dev = device();
    for group in groups() {
        let els = exact_elements(group);
        assert!(els.len() >= 4);
        for ti in field_types(group) {
            for to in field_types(group) {
                for (k, pad, stride) in [(3, 1, 1), (5, 2, 1), (3, 0, 2)] {
                    let conv = match R2ConvConfig::new(ti.clone(), to.clone(), k)
                        .with_padding(pad)
                        .with_stride(stride)
                        .init(&dev)
                    {
                        Ok(c) => c,
                        // e.g. trivial -> psi_4 of C8 needs frequency 4 > the k3 cutoff.
                        Err(NnError::Core(equi_core::EquiError::EmptyBasis { .. })) => continue,
                        Err(e) => panic!("{e}"),
                    };
                    // Non-zero bias so that the bias expansion is exercised.
                    let conv = conv.map(&mut RandomiseBias);
                    let x = GeometricTensor::new(random([2, ti.size(), 9, 9], &dev), ti.clone())
                        .unwrap();
                    let err = equivariance_error(&x, &els, |x| conv.forward(x).unwrap());
                    assert!(err < 1e-5, "{group} {ti} -> {to} k{k}: {err:.2e}");
                }
            }
        }
    }
}

/// Fills every rank-2 parameter with random values (the bias starts at zero).
struct RandomiseBias;
impl burn::module::ModuleMapper for RandomiseBias {
    fn map_float<const D: usize>(
        &mut self,
        param: burn::module::Param<Tensor<D>>,
    ) -> burn::module::Param<Tensor<D>> {
        param.map(|t| t.random_like(Distribution::Normal(0.0, 0.5)))
    }
}

#[test]
fn negative_control_a_plain_conv2d_is_not_equivariant() {
    let dev = device();
    let group = Group::cyclic(4).unwrap();
    let ft = FieldType::regular(group, 2);
    let conv = Conv2dConfig::new([8, 8], [3, 3]).init(&dev);
    let x = GeometricTensor::new(random([1, 8, 9, 9], &dev), ft.clone()).unwrap();
    let err = equivariance_error(&x, &exact_elements(group), |x| {
        GeometricTensor::new(conv.forward(x.tensor), ft.clone()).unwrap()
    });
    assert!(err > 0.1, "a plain Conv2d passed: {err:.2e}");
}

#[test]
fn pointwise_and_pooling_layers_are_equivariant() {
    let dev = device();
    for group in groups() {
        let els = exact_elements(group);
        let ft = FieldType::new(
            group,
            vec![Representation::trivial(group), Representation::regular(group)],
        )
        .unwrap();
        let x = GeometricTensor::new(random([2, ft.size(), 8, 8], &dev), ft.clone()).unwrap();
        for kind in [Nonlinearity::Relu, Nonlinearity::Elu(1.0)] {
            let nl = PointwiseNonlinearity::new(ft.clone(), kind).unwrap();
            assert!(equivariance_error(&x, &els, |x| nl.forward(x).unwrap()) < 1e-6);
        }
        let pool = PointwiseMaxPool::new(ft.clone(), 2).unwrap();
        assert!(equivariance_error(&x, &els, |x| pool.forward(x).unwrap()) < 1e-6);
        let gp = GroupPooling::new(ft.clone()).unwrap();
        let y = gp.forward(x.clone()).unwrap();
        assert_eq!(y.tensor.dims(), [2, 2, 8, 8]);
        // Invariant fibres: only the pixels move.
        for &g in &els {
            let lhs = gp.forward(x.transform(g).unwrap()).unwrap().tensor;
            let rhs = transform_image(y.tensor.clone(), group, g);
            assert!(rel_err(lhs, rhs) < 1e-6);
        }
    }
}

#[test]
fn export_gives_the_same_output() {
    let dev = device();
    let group = Group::dihedral(4).unwrap();
    for ti in field_types(group) {
        for to in field_types(group) {
            let Ok(conv) = R2ConvConfig::new(ti.clone(), to.clone(), 3).with_padding(1).init(&dev)
            else {
                continue;
            };
            let conv = conv.map(&mut RandomiseBias);
            let x = random([2, ti.size(), 7, 7], &dev);
            let a =
                conv.forward(GeometricTensor::new(x.clone(), ti.clone()).unwrap()).unwrap().tensor;
            let b = conv.export().forward(x);
            let err = (a - b).abs().max().into_scalar::<f32>();
            assert!(err < 1e-6, "{ti} -> {to}: {err:.2e}");
        }
    }
}

#[test]
fn encoder_is_equivariant_and_its_export_matches() {
    let dev = device();
    let enc = EquiResNetEncoderConfig::cpu().init(&dev).unwrap();
    let x = random([2, 3, 76, 76], &dev);
    let y = enc.encode(x.clone()).unwrap();
    assert_eq!(y.dims(), [2, 32 * 8]);
    for (g, lhs, rhs) in transformed_features(&enc, &x) {
        let err = rel_err(lhs, rhs);
        assert!(err < 1e-5, "{g:?}: {err:.2e}");
    }
    let exported = enc.export();
    let err = rel_err_2d(exported.forward(x.clone()), y.clone());
    assert!(err < 1e-5, "export differs by {err:.2e}");
    let err = rel_err_2d(exported.prepare().forward(x), y);
    assert!(err < 1e-5, "prepared export differs by {err:.2e}");
}

/// The paper's encoder at batch 1, the case the prepared export is for: Winograd on prepared
/// filters in the 3x3 blocks, one product for the head (3x3 on its 3x3 map).
#[test]
fn paper_encoder_prepared_export_matches() {
    let dev = device();
    let enc = EquiResNetEncoderConfig::new().init(&dev).unwrap();
    let x = random([1, 3, 76, 76], &dev);
    let y = enc.encode(x.clone()).unwrap();
    let exported = enc.export();
    let plain = exported.encode(x.clone()).unwrap();
    let prepared = exported.prepare();
    let err = rel_err_2d(prepared.encode(x.clone()).unwrap(), plain.clone());
    // Winograd's transforms round differently from the direct product. The weights and the
    // image come from burn's shared random stream, which this binary's tests draw from in any
    // order: over such draws the two exports differed by 5.6e-7 to 1.2e-6 of the largest feature.
    assert!(err < 1e-5, "prepared export differs from the export by {err:.2e}");
    let err = rel_err_2d(plain.clone(), y);
    assert!(err < 1e-5, "export differs by {err:.2e}");
    assert_eq!((exported.output(), prepared.output()), (enc.output(), enc.output()));
    // bfloat16 products (the Winograd layers and, with AVX512-BF16, the stem): the features
    // move by the operands' rounding (3.9e-3 here), and are equivariant to that rounding under
    // the exact elements (3.2e-3 with the stem in bf16, 2.9e-3 without).
    let bf16 = exported.prepare().with_host_weights(HostWeights::Bf16);
    let err = rel_err_2d(bf16.encode(x.clone()).unwrap(), plain.clone());
    assert!(err < 1e-2, "bf16 products differ by {err:.2e}");
    let err = encoder_equivariance_error(&bf16, &x);
    assert!(err < 1e-2, "bf16 products: equivariance error {err:.2e}");
    for e in [
        exported.encode(random([1, 3, 72, 76], &dev)),
        prepared.encode(random([1, 1, 76, 76], &dev)),
    ] {
        let e = e.unwrap_err().to_string();
        assert!(e.contains("expected [batch, 3, 76, 76]"), "{e}");
    }
}

#[test]
fn elu_encoder_keeps_negative_responses_is_equivariant_and_its_export_matches() {
    let dev = device();
    let elu = Nonlinearity::Elu(1.0);
    let enc = EquiResNetEncoderConfig::cpu().with_nonlinearity(elu).init(&dev).unwrap();
    let x = random([2, 3, 76, 76], &dev);
    // The stem's map keeps what the filters answer negatively, bounded by -1; ReLU's does not.
    let stem_min = |e: &equi_nn::encoder::EquiResNetEncoder| {
        e.stage_maps(x.clone()).unwrap()[0].tensor.clone().min().into_scalar::<f32>()
    };
    let m = stem_min(&enc);
    assert!((-1.0..-1e-3).contains(&m), "ELU stem minimum {m}");
    let relu = EquiResNetEncoderConfig::cpu().init(&dev).unwrap();
    assert_eq!(stem_min(&relu), 0.0);
    let err = encoder_equivariance_error(&enc, &x);
    assert!(err < 1e-5, "{err:.2e}");
    let y = enc.encode(x.clone()).unwrap();
    let err = rel_err_2d(enc.export().forward(x), y);
    assert!(err < 1e-5, "export differs by {err:.2e}");
}

#[test]
fn keypoints_are_regular_fields_and_their_export_matches() {
    let dev = device();
    let enc = EquiResNetEncoderConfig::cpu().with_keypoint_fields(3).init(&dev).unwrap();
    assert_eq!(enc.output().dim(), (32 + 6) * 8);
    let x = random([2, 3, 76, 76], &dev);
    // Sharpen the keypoint maps so that their positions move with the image.
    let enc = enc.map(&mut RandomiseTrainable);
    let y = enc.encode(x.clone()).unwrap();
    let keypoints = y.clone().narrow(1, 32 * 8, 6 * 8);
    // The keypoints alone (the head's features are far larger): g moves them as 6 regular fields.
    for (g, lhs, rhs) in transformed_features(&enc, &x) {
        let err =
            (lhs.narrow(1, 256, 48) - rhs.narrow(1, 256, 48)).abs().max().into_scalar::<f32>();
        assert!(err < 1e-5, "keypoints under {g:?}: {err:.2e}");
    }
    let err = encoder_equivariance_error(&enc, &x);
    assert!(err < 1e-5, "{err:.2e}");
    assert!(keypoints.clone().abs().max().into_scalar::<f32>() <= 1.0 + 1e-6);
    assert!(keypoints.abs().sum().into_scalar::<f32>() > 1e-3, "keypoints all at the centre");
    let err = rel_err_2d(enc.export().forward(x), y);
    assert!(err < 1e-5, "export differs by {err:.2e}");
}

/// `(g, encode(g x), g encode(x))` for the exact elements g of C8, features as `[B, C, 1, 1]`
/// regular fields.
fn transformed_features(
    enc: &impl ImageEncoder,
    x: &Tensor<4>,
) -> Vec<(GroupElement, Tensor<4>, Tensor<4>)> {
    let group = Group::cyclic(8).unwrap();
    let y = enc.encode(x.clone()).unwrap();
    let [b, c] = y.dims();
    let fields = FieldType::regular(group, c / 8);
    let features = GeometricTensor::new(y.reshape([b, c, 1, 1]), fields).unwrap();
    exact_elements(group)
        .into_iter()
        .map(|g| {
            let lhs =
                enc.encode(transform_image(x.clone(), group, g)).unwrap().reshape([b, c, 1, 1]);
            (g, lhs, features.transform(g).unwrap().tensor)
        })
        .collect()
}

/// `max over the exact elements g of |encode(g x) - g encode(x)| / |encode(x)|`.
fn encoder_equivariance_error(enc: &impl ImageEncoder, x: &Tensor<4>) -> f32 {
    transformed_features(enc, x)
        .into_iter()
        .map(|(_, lhs, rhs)| rel_err(lhs, rhs))
        .fold(0.0, f32::max)
}

/// Fills every trainable parameter with random values; buffers such as batch-norm running
/// statistics (no gradient) keep theirs.
struct RandomiseTrainable;
impl burn::module::ModuleMapper for RandomiseTrainable {
    fn map_float<const D: usize>(
        &mut self,
        param: burn::module::Param<Tensor<D>>,
    ) -> burn::module::Param<Tensor<D>> {
        if param.is_require_grad() {
            param.map(|t| t.random_like(Distribution::Normal(0.0, 0.5)).require_grad())
        } else {
            param
        }
    }
}

#[test]
fn batch_normed_encoder_is_equivariant_and_its_export_folds_the_norms() {
    let dev = device();
    let ad = dev.clone().autodiff();
    let config = EquiResNetEncoderConfig::cpu().with_batch_norm(true);
    let plain = EquiResNetEncoderConfig::cpu().init(&dev).unwrap().num_params();
    let enc = config.init(&ad).unwrap().map(&mut RandomiseTrainable);
    // Per field: gamma, beta and the two running statistics (burn counts those too); the stem's
    // 4 fields, then 2 norms in each of the 8 blocks.
    assert_eq!(enc.num_params() - plain, 4 * (4 + 2 * 2 * (4 + 8 + 8 + 16)));
    // Training: batch statistics, shared over each field's channels.
    let x = random([3, 3, 76, 76], &ad) * 0.5 + 0.3;
    let err = encoder_equivariance_error(&enc, &x);
    assert!(err < 1e-5, "training mode: {err:.2e}");
    let mean = enc.stem_norm.as_ref().unwrap().norms[0].running_mean.value();
    assert!(mean.abs().max().into_scalar::<f32>() > 1e-3, "running statistics did not move");
    // Inference: running statistics, and the export with them folded into the convolutions.
    let eval = enc.valid();
    let xe = random([2, 3, 76, 76], &dev);
    let err = encoder_equivariance_error(&eval, &xe);
    assert!(err < 1e-5, "inference mode: {err:.2e}");
    let y = eval.encode(xe.clone()).unwrap();
    let err = rel_err_2d(eval.export().forward(xe), y);
    assert!(err < 1e-5, "export differs by {err:.2e}");
    // A convolution with other output channels than the norm's fields is refused by name.
    let norm = eval.stem_norm.as_ref().unwrap();
    let msg = norm.fold_into(eval.blocks[2].conv1.export()).unwrap_err().to_string();
    assert!(msg.contains("fold_into") && msg.contains("64 output channels"), "{msg}");
}

#[test]
fn zero_init_residual_blocks_start_as_their_shortcut_and_learn() {
    let dev = device().autodiff();
    // cpu(): stem 4 fields, stage 1 of 4 fields (identity shortcuts), max pool 2.
    let enc = EquiResNetEncoderConfig::cpu().with_zero_init_residual(true).init(&dev).unwrap();
    let x = random([2, 3, 76, 76], &dev);
    let maps = enc.stage_maps(x.clone()).unwrap();
    let pooled = burn::tensor::module::max_pool2d(
        maps[0].tensor.clone(),
        burn::tensor::ops::MaxPoolOptions::new([2, 2]),
    );
    assert_eq!((maps[1].tensor.clone() - pooled).abs().max().into_scalar::<f32>(), 0.0);
    let y = enc.encode(x.clone()).unwrap();
    assert!(y.clone().abs().max().into_scalar::<f32>() > 0.0, "the features are all zero");
    let err = encoder_equivariance_error(&enc, &x);
    assert!(err < 1e-5, "{err:.2e}");
    // The zeroed convolutions still get a gradient (their input is not zero).
    let grads = y.powf_scalar(2.0).mean().backward();
    let g = enc.blocks[0].conv2.weights[0].grad(&grads).expect("conv2 has a gradient");
    assert!(g.abs().max().into_scalar::<f32>() > 0.0);
    // Same parameter count as the He-initialised encoder.
    let he = EquiResNetEncoderConfig::cpu().init(&device()).unwrap();
    assert_eq!(enc.num_params(), he.num_params());
}

#[test]
fn paper_encoder_has_1331056_parameters() {
    let enc = EquiResNetEncoderConfig::new().init(&device()).unwrap();
    assert_eq!(enc.num_params(), 1_331_056);
}

#[test]
fn gradients_reach_the_basis_weights() {
    let dev = device().autodiff();
    let group = Group::cyclic(4).unwrap();
    let (ti, to) = (FieldType::trivial(group, 1), FieldType::regular(group, 2));
    let mut conv = R2ConvConfig::new(ti.clone(), to, 3).with_padding(1).init(&dev).unwrap();
    let x = random([4, 1, 8, 8], &dev);
    let target = random([4, 8, 8, 8], &dev);
    let mut optim = AdamWConfig::new().with_weight_decay(0.0).init();
    let loss_of = |c: &equi_nn::R2Conv| {
        let y = c.forward(GeometricTensor::new(x.clone(), ti.clone()).unwrap()).unwrap().tensor;
        (y - target.clone()).powf_scalar(2.0).mean()
    };
    let first = loss_of(&conv).into_scalar::<f32>();
    for _ in 0..20 {
        let loss = loss_of(&conv);
        let grads = GradientsParams::from_grads(loss.backward(), &conv);
        conv = optim.step(0.05, conv, grads);
    }
    let last = loss_of(&conv).into_scalar::<f32>();
    assert!(last < 0.9 * first, "loss {first} -> {last}");
}

#[test]
fn bad_input_is_a_clear_error() {
    let dev = device();
    let c4 = Group::cyclic(4).unwrap();
    let conv = R2ConvConfig::new(FieldType::regular(c4, 2), FieldType::regular(c4, 1), 5)
        .init(&dev)
        .unwrap();
    // Wrong channel count.
    let e =
        GeometricTensor::new(random([1, 7, 9, 9], &dev), FieldType::regular(c4, 2)).unwrap_err();
    assert!(e.to_string().contains("has 7 channels"), "{e}");
    // Wrong field type.
    let other = FieldType::new(c4, vec![Representation::trivial(c4); 8]).unwrap();
    let e =
        conv.forward(GeometricTensor::new(random([1, 8, 9, 9], &dev), other).unwrap()).unwrap_err();
    assert!(
        matches!(e, NnError::FieldTypeMismatch { .. }) && e.to_string().contains("R2Conv"),
        "{e}"
    );
    // A kernel larger than the padded input.
    let e = conv
        .forward(
            GeometricTensor::new(random([1, 8, 3, 3], &dev), FieldType::regular(c4, 2)).unwrap(),
        )
        .unwrap_err();
    assert!(
        e.to_string().contains("input 3x3 with padding 0 is smaller than the dilated kernel (5x5)"),
        "{e}"
    );
    // ReLU on a non-permutation field.
    let p1 =
        FieldType::new(c4, vec![Representation::irrep(c4, IrrepId::cyclic(1)).unwrap()]).unwrap();
    let e = PointwiseNonlinearity::new(p1, Nonlinearity::Relu).unwrap_err();
    assert!(matches!(e, NnError::NotPointwise { .. }), "{e}");
    // An input size that does not pool evenly, and a wrong image shape.
    let e = EquiResNetEncoderConfig::new().with_input_size(80).init(&dev).unwrap_err();
    assert!(e.to_string().contains("is not a multiple of its pool size"), "{e}");
    let enc = EquiResNetEncoderConfig::cpu().init(&dev).unwrap();
    let e = enc.encode(random([1, 3, 64, 64], &dev)).unwrap_err();
    assert!(e.to_string().contains("expected [batch, 3, 76, 76]"), "{e}");
    // Mismatched groups.
    let e = R2ConvConfig::new(
        FieldType::regular(c4, 1),
        FieldType::regular(Group::cyclic(8).unwrap(), 1),
        3,
    )
    .init(&dev)
    .unwrap_err();
    assert!(e.to_string().contains("input on C4 but output on C8"), "{e}");
}

#[test]
fn inner_batch_norm_antialiased_pools_and_restriction_are_equivariant() {
    use equi_nn::{AntialiasedPool, InnerBatchNorm, RestrictionModule};
    let dev = device();
    let ad = dev.clone().autodiff();
    for group in groups() {
        let els = exact_elements(group);
        let ft = FieldType::new(
            group,
            vec![
                Representation::trivial(group),
                Representation::regular(group),
                Representation::regular(group),
            ],
        )
        .unwrap();
        // Batch statistics (training on an autodiff device), then running statistics.
        let bn = InnerBatchNorm::new(ft.clone(), &ad).unwrap().map(&mut RandomiseBias);
        let x = GeometricTensor::new(random([3, ft.size(), 8, 8], &ad) * 2.0 + 1.0, ft.clone())
            .unwrap();
        assert!(equivariance_error(&x, &els, |x| bn.forward(x).unwrap()) < 1e-5);
        let bn_eval = bn.valid();
        let xe = GeometricTensor::new(random([2, ft.size(), 8, 8], &dev), ft.clone()).unwrap();
        assert!(equivariance_error(&xe, &els, |x| bn_eval.forward(x).unwrap()) < 1e-5);
        let avg = AntialiasedPool::avg(ft.clone(), 0.6, 2, &dev).unwrap();
        let x9 = GeometricTensor::new(random([2, ft.size(), 9, 9], &dev), ft.clone()).unwrap();
        assert_eq!(avg.forward(x9.clone()).unwrap().tensor.dims()[2], 5);
        assert!(equivariance_error(&x9, &els, |x| avg.forward(x).unwrap()) < 1e-5);
        let max = AntialiasedPool::max(ft.clone(), 2, 0.6, 2, &dev).unwrap();
        let x10 = GeometricTensor::new(random([2, ft.size(), 10, 10], &dev), ft.clone()).unwrap();
        assert!(equivariance_error(&x10, &els, |x| max.forward(x).unwrap()) < 1e-5);
    }
    // Restriction C8 -> C4: acting with h in C4 on the restricted tensor is acting with its
    // image in C8 on the original.
    let c8 = Group::cyclic(8).unwrap();
    let ft = FieldType::regular(c8, 2);
    let res = RestrictionModule::new(ft.clone(), 4).unwrap();
    let x = GeometricTensor::new(random([1, 16, 6, 6], &dev), ft).unwrap();
    let y = res.forward(x.clone()).unwrap();
    for h in Group::cyclic(4).unwrap().elements() {
        let a = y.transform(h).unwrap().tensor;
        let b = x.transform(c8.embed(4, h)).unwrap().tensor;
        assert!(rel_err(a, b) < 1e-6);
    }
    assert!(RestrictionModule::new(FieldType::regular(c8, 1), 3).is_err());
}

#[test]
fn cnn_baseline_shapes_and_torchvision_parameter_count() {
    use equi_nn::encoder::{FeatureRepresentation, ResNetCnnEncoderConfig};
    let dev = device();
    let enc = ResNetCnnEncoderConfig::new().init(&dev).unwrap();
    // torchvision resnet18 without fc: 11,176,512 (GroupNorm has BatchNorm's affine pairs);
    // SpatialSoftmax 1x1 conv 512 -> 32 (+bias) and Linear 64 -> 64.
    let trunk = 11_176_512;
    assert_eq!(enc.num_params(), trunk + 512 * 32 + 32 + 64 * 64 + 64);
    let x = random([2, 3, 76, 76], &dev);
    assert_eq!(enc.trunk(x.clone()).dims(), [2, 512, 3, 3]);
    let y = enc.encode(x).unwrap();
    assert_eq!(y.dims(), [2, 64]);
    assert_eq!(enc.output(), FeatureRepresentation::Plain { dim: 64 });
    // Keypoints are expectations of positions: inside [-1, 1].
    let small = ResNetCnnEncoderConfig::new().with_width(8).init(&dev).unwrap();
    let kp = small.spatial_softmax(small.trunk(random([1, 3, 76, 76], &dev)));
    assert_eq!(kp.dims(), [1, 64]);
    let m = kp.abs().max().into_scalar::<f32>();
    assert!(m <= 1.0, "{m}");
    assert!(small.encode(random([1, 4, 76, 76], &dev)).is_err());
}
