//! ConditionalUnet1d against Diffusion Policy's ConditionalUnet1D: its state_dict (safetensors,
//! original keys) loads and the output for fixed inputs matches PyTorch to 1e-4 relative
//! (`reference/conditional_unet1d.py`).

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use diffusion::unet::ConditionalUnet1dConfig;

/// The crate's folder, read when the test runs (cargo sets it then), so a binary built from
/// another checkout in a shared target folder reads this checkout's fixtures.
fn manifest_dir() -> String {
    std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").into())
}

fn pattern<const D: usize>(shape: [usize; D], seed: f64, d: &Device) -> Tensor<D> {
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|i| (0.29 * i as f64 + seed).sin() as f32).collect();
    Tensor::from_data(TensorData::new(v, shape), d)
}

fn config() -> ConditionalUnet1dConfig {
    ConditionalUnet1dConfig::new(4)
        .with_global_cond_dim(6)
        .with_diffusion_step_embed_dim(8)
        .with_down_dims(vec![8, 16, 32])
        .with_kernel_size(5)
        .with_n_groups(4)
        .with_cond_predict_scale(true)
}

fn fixture() -> String {
    format!("{}/tests/reference/conditional_unet1d.safetensors", manifest_dir())
}

#[test]
fn diffusion_policy_weights_load_and_match_pytorch() {
    let d = Device::flex();
    let net = config().init(&d).unwrap().load_diffusion_policy(fixture()).unwrap();
    let y = net
        .forward(pattern([2, 8, 4], 1.0, &d), &[3.0, 71.0], Some(pattern([2, 6], 2.0, &d)))
        .unwrap();
    assert_eq!(y.dims(), [2, 8, 4]);
    let got: Vec<f32> = y.into_data().try_to_vec().unwrap();
    let line = include_str!("reference/conditional_unet1d.txt");
    let want: Vec<f32> = line.split_whitespace().skip(1).map(|v| v.parse().unwrap()).collect();
    let scale = want.iter().fold(0f32, |m, v| m.max(v.abs()));
    assert_eq!(got.len(), want.len());
    for (i, (a, b)) in got.iter().zip(&want).enumerate() {
        assert!((a - b).abs() <= 1e-4 * scale, "output[{i}]: {a} vs torch {b}");
    }
}

#[test]
fn wrong_files_and_shapes_are_errors() {
    let d = Device::flex();
    // A different architecture: every key mis-shaped or missing.
    let e = config()
        .with_down_dims(vec![8, 16])
        .init(&d)
        .unwrap()
        .load_diffusion_policy(fixture())
        .unwrap_err();
    assert!(e.to_string().contains("loading"), "{e}");
    let e = config().init(&d).unwrap().load_diffusion_policy("nope.safetensors").unwrap_err();
    assert!(e.to_string().contains("no such file"), "{e}");
    let net = config().init(&d).unwrap();
    // Horizon not divisible by 4 (two downsamplings), a missing condition, wrong dims.
    assert!(net
        .forward(pattern([1, 6, 4], 0.0, &d), &[1.0], Some(pattern([1, 6], 0.0, &d)))
        .is_err());
    assert!(net.forward(pattern([1, 8, 4], 0.0, &d), &[1.0], None).is_err());
    assert!(net
        .forward(pattern([1, 8, 3], 0.0, &d), &[1.0], Some(pattern([1, 6], 0.0, &d)))
        .is_err());
    assert!(config().with_kernel_size(4).init(&d).is_err());
    assert!(config().with_down_dims(vec![6, 16]).init(&d).is_err());
    // Same parameter count as the PyTorch module the fixture came from.
    assert_eq!(net.num_params(), 68_516);
}

#[test]
fn prepared_sampling_matches_pytorch_and_the_plain_forward() {
    // The PyTorch reference has timesteps 3 and 71 for its two batch elements; the prepared
    // network takes one timestep per call, so compare element by element.
    let d = Device::flex();
    let net = config().init(&d).unwrap().load_diffusion_policy(fixture()).unwrap();
    let line = include_str!("reference/conditional_unet1d.txt");
    let want: Vec<f32> = line.split_whitespace().skip(1).map(|v| v.parse().unwrap()).collect();
    let scale = want.iter().fold(0f32, |m, v| m.max(v.abs()));
    let sample = pattern([2, 8, 4], 1.0, &d);
    let cond = pattern([2, 6], 2.0, &d);
    for (k, t) in [(0usize, 3usize), (1, 71)] {
        let prepared =
            net.prepare(&[99, 71, 40, 3, 0], Some(cond.clone().narrow(0, k, 1))).unwrap();
        let y = prepared.forward(sample.clone().narrow(0, k, 1), t).unwrap();
        let got: Vec<f32> = y.into_data().try_to_vec().unwrap();
        for (i, (a, b)) in got.iter().zip(&want[k * 32..(k + 1) * 32]).enumerate() {
            assert!((a - b).abs() <= 1e-4 * scale, "element {k} output[{i}]: {a} vs torch {b}");
        }
    }
    // A batch of 3 at one timestep against the plain forward.
    let sample = pattern([3, 8, 4], 0.5, &d);
    let cond = pattern([3, 6], 1.5, &d);
    let plain = net.forward(sample.clone(), &[40.0; 3], Some(cond.clone())).unwrap();
    let prepared = net.prepare(&[99, 40], Some(cond)).unwrap().forward(sample, 40).unwrap();
    let e: f32 = (plain - prepared).abs().max().into_scalar();
    assert!(e < 1e-5, "prepared vs plain: {e}");
}

#[test]
fn prepared_sampling_rejects_what_it_was_not_prepared_for() {
    let d = Device::flex();
    let net = config().init(&d).unwrap();
    let cond = pattern([2, 6], 0.0, &d);
    let e = net.prepare(&[5, 1], None).unwrap_err().to_string();
    assert!(e.contains("missing, expected [B, 6]"), "{e}");
    let e = net.prepare(&[5, 1], Some(pattern([2, 5], 0.0, &d))).unwrap_err().to_string();
    assert!(e.contains("[2, 5]"), "{e}");
    let p = net.prepare(&[5, 1], Some(cond)).unwrap();
    let e = p.forward(pattern([2, 8, 4], 0.0, &d), 3).unwrap_err().to_string();
    assert!(e.contains("timestep 3 was not prepared"), "{e}");
    let e = p.forward(pattern([1, 8, 4], 0.0, &d), 5).unwrap_err().to_string();
    assert!(e.contains("sample [1, 8, 4] with 2 timesteps"), "{e}");
}
