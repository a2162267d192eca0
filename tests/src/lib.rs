//! Shared helpers of equi's cross-crate integration tests (the tests are in `tests/`).
//!
//! Backend parity: [`parity_devices`] lists every backend compiled into the workspace (flex,
//! ndarray, wgpu); a test builds the same computation on each from the same host data and
//! compares with [`assert_close`]. wgpu runs on Mesa's lavapipe where there is no GPU
//! (`apt-get install mesa-vulkan-drivers libvulkan1`, done by `.ci/run`).

use burn::tensor::{Device, DeviceKind, Tensor, TensorData};

/// `(name, device)` for every backend: flex first (the reference), then ndarray and wgpu.
#[allow(deprecated)] // burn 0.22 deprecates ndarray in favour of flex; parity still covers it.
pub fn parity_devices() -> Vec<(&'static str, Device)> {
    vec![
        ("flex", Device::flex()),
        ("ndarray", Device::ndarray()),
        ("wgpu", Device::wgpu(DeviceKind::DefaultDevice)),
    ]
}

/// A tensor on `device` from host values (the same numbers on every backend).
pub fn tensor<const D: usize>(values: &[f32], shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(values.to_vec(), shape), device)
}

/// The values of a tensor, on the host.
pub fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().expect("a float tensor")
}

/// Deterministic pseudo-random values in [-1, 1) (no RNG dependency, same on every backend).
pub fn pseudo_random(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed ^ 0x9E37_79B9_7F4A_7C15;
    (0..n)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

/// Panics with the first offending index unless `|a - b| <= atol + rtol |b|` everywhere.
pub fn assert_close(a: &[f32], b: &[f32], atol: f32, rtol: f32, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths differ");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= atol + rtol * y.abs(),
            "{what}: index {i}: {x} vs {y} (atol {atol}, rtol {rtol})"
        );
    }
}

/// The README's library tour, compiled and run as doctests: the README cannot drift from the
/// API.
#[doc = include_str!("../../README.md")]
#[cfg(doctest)]
pub struct ReadmeDoctests;
