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

/// The convolution `sum_{c, i, j} f(w[o][c][i][j]) f(x[b][c][s oy + i - p][s ox + j - p])`
/// summed in f64 (`x [B, C_in, H, W]`, `w [C_out, C_in, k_h, k_w]`, stride `s` and padding `p`
/// on both axes, `f` applied to each operand): the reference the kernels are measured against.
pub fn direct_f64(
    x: &[f32],
    xs: [usize; 4],
    w: &[f32],
    ws: [usize; 4],
    [s, p]: [usize; 2],
    f: impl Fn(f32) -> f32,
) -> Vec<f32> {
    let [batch, c_in, h, wd] = xs;
    let [c_out, _, kh, kw] = ws;
    let (ho, wo) = ((h + 2 * p - kh) / s + 1, (wd + 2 * p - kw) / s + 1);
    let mut y = vec![0f32; batch * c_out * ho * wo];
    for (k, out) in y.iter_mut().enumerate() {
        let (b, o, oy, ox) = (k / (c_out * ho * wo), k / (ho * wo) % c_out, k / wo % ho, k % wo);
        let mut sum = 0f64;
        for c in 0..c_in {
            for i in 0..kh {
                let iy = (oy * s + i) as isize - p as isize;
                for j in 0..kw {
                    let ix = (ox * s + j) as isize - p as isize;
                    if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < wd {
                        let xv = f(x[((b * c_in + c) * h + iy as usize) * wd + ix as usize]);
                        sum += xv as f64 * f(w[((o * c_in + c) * kh + i) * kw + j]) as f64;
                    }
                }
            }
        }
        *out = sum as f32;
    }
    y
}
