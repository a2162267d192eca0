//! ResNet in torchvision's layout: a torchvision-style state_dict (`.pth`) loads through burn's
//! store and gives PyTorch's trunk features and logits; broken files give clear errors.

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use equi_nn::encoder::{Norm, NormKind, ResNet, ResNetConfig};

/// The crate's folder, read when the test runs (cargo sets it then), so a binary built from
/// another checkout in a shared target folder reads this checkout's fixtures.
fn manifest_dir() -> String {
    std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").into())
}

fn fixture(name: &str) -> String {
    format!("{}/tests/reference/{name}", manifest_dir())
}

fn reference(key: &str) -> Vec<f32> {
    let line =
        include_str!("reference/resnet_fixture.txt").lines().find(|l| l.starts_with(key)).unwrap();
    line.split_whitespace().skip(1).map(|v| v.parse().unwrap()).collect()
}

/// The script's deterministic input.
fn pattern(d: &Device) -> Tensor<4> {
    let v: Vec<f32> = (0..2 * 3 * 76 * 76)
        .map(|i| ((0.013 * i as f64).sin() + 0.5 * (0.0071 * i as f64 + 1.0).cos()) as f32)
        .collect();
    Tensor::from_data(TensorData::new(v, [2, 3, 76, 76]), d)
}

fn small(norm: NormKind, d: &Device) -> ResNet {
    ResNetConfig::new()
        .with_width(8)
        .with_blocks([1, 1, 1, 1])
        .with_num_classes(Some(10))
        .with_norm(norm)
        .init(d)
        .unwrap()
}

fn assert_rel(got: Vec<f32>, want: &[f32], what: &str) {
    let scale = want.iter().fold(0f32, |m, v| m.max(v.abs()));
    for (i, (a, b)) in got.iter().zip(want).enumerate() {
        assert!((a - b).abs() <= 1e-4 * scale, "{what}[{i}]: {a} vs torch {b}");
    }
    assert_eq!(got.len(), want.len());
}

#[test]
fn torchvision_state_dict_loads_and_matches_pytorch() {
    let d = Device::flex();
    let net = small(NormKind::Batch, &d).load_torchvision(fixture("resnet_fixture.pth")).unwrap();
    let x = pattern(&d);
    let trunk = net.trunk(x.clone());
    assert_eq!(trunk.dims(), [2, 64, 3, 3]);
    assert_rel(trunk.into_data().try_to_vec().unwrap(), &reference("trunk"), "trunk");
    let logits = net.forward(x).unwrap();
    assert_rel(logits.into_data().try_to_vec().unwrap(), &reference("logits"), "logits");
}

#[test]
fn group_norm_keeps_the_conv_weights_and_fresh_norms() {
    let d = Device::flex();
    let bn = small(NormKind::Batch, &d).load_torchvision(fixture("resnet_fixture.pth")).unwrap();
    let gn = small(NormKind::Group, &d).load_torchvision(fixture("resnet_fixture.pth")).unwrap();
    let diff = (bn.conv1.weight.val() - gn.conv1.weight.val()).abs().max().into_scalar::<f32>();
    assert_eq!(diff, 0.0);
    let Norm::Group(g) = &gn.layer2[0].bn1 else { panic!("GroupNorm expected") };
    let gamma = g.gamma.as_ref().unwrap().val();
    assert_eq!(gamma.clone().min().into_scalar::<f32>(), 1.0);
    assert_eq!(gamma.max().into_scalar::<f32>(), 1.0);
}

#[test]
fn broken_files_are_clear_errors() {
    let d = Device::flex();
    let e = small(NormKind::Batch, &d)
        .load_torchvision(fixture("resnet_fixture_missing.pth"))
        .unwrap_err();
    assert!(e.to_string().contains("missing keys: layer4.0.conv2.weight"), "{e}");
    let e = small(NormKind::Batch, &d)
        .load_torchvision(fixture("resnet_fixture_extra.pth"))
        .unwrap_err();
    assert!(e.to_string().contains("unexpected keys: layer5.0.conv1.weight"), "{e}");
    let e = small(NormKind::Batch, &d)
        .load_torchvision(fixture("resnet_fixture_shape.pth"))
        .unwrap_err();
    assert!(e.to_string().contains("conv1.weight"), "{e}");
    let e = small(NormKind::Batch, &d).load_torchvision(fixture("nope.pth")).unwrap_err();
    assert!(e.to_string().contains("nope.pth: no such file"), "{e}");
}

#[test]
fn resnet18_defaults_are_torchvision() {
    let d = Device::flex();
    // burn counts BatchNorm's running statistics as parameters (2 x 4800 channels).
    let net = ResNetConfig::new().init(&d).unwrap();
    assert_eq!(net.num_params(), 11_689_512 + 9_600);
    let gn = ResNetConfig::new().with_norm(NormKind::Group).init(&d).unwrap();
    assert_eq!(gn.num_params(), 11_689_512);
    let trunk =
        ResNetConfig::new().with_num_classes(None).with_norm(NormKind::Group).init(&d).unwrap();
    assert_eq!(trunk.trunk(Tensor::zeros([1, 3, 76, 76], &d)).dims(), [1, 512, 3, 3]);
    assert!(trunk.forward(Tensor::zeros([1, 3, 76, 76], &d)).is_err());
}
