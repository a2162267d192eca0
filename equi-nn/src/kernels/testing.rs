//! Fixed test values and comparisons shared by the kernels' tests against burn's operations.

use burn::tensor::{Device, Tensor, TensorData};

/// Deterministic values in [-scale, scale) (the device's generator is shared by parallel tests).
pub fn values<const D: usize>(
    shape: [usize; D],
    seed: u64,
    scale: f32,
    device: &Device,
) -> Tensor<D> {
    let v = host_values(shape.iter().product(), seed, scale);
    Tensor::from_data(TensorData::new(v, shape), device)
}

/// [`values`] on the host: `n` of them.
pub fn host_values(n: usize, seed: u64, scale: f32) -> Vec<f32> {
    let mut state = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            scale * (2.0 * ((state >> 40) as f32 / (1u64 << 24) as f32) - 1.0)
        })
        .collect()
}

/// How many values of `a` differ from `b` in their bit pattern.
pub fn differing_bits(a: &[f32], b: &[f32]) -> usize {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).filter(|(p, q)| p.to_bits() != q.to_bits()).count()
}

/// The largest absolute difference of `a` from `b`, relative to the largest magnitude in `b`.
pub fn max_rel(a: &[f32], b: &[f32]) -> f32 {
    let scale = b.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-6);
    a.iter().zip(b).fold(0f32, |m, (p, q)| m.max((p - q).abs())) / scale
}
