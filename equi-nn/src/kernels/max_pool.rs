//! 2-D max pooling for inference on flex, as two passes over contiguous runs.
//!
//! burn-flex's `max_pool2d` computes every window's argmax too (one scalar pass with a branch
//! per value) and drops it when no gradient is wanted; in the ResNet-18 trunk of Frame
//! Averaging that was a seventh of an observation's inference. Here each plane is pooled along
//! its rows first (`r[i][ow] = max_kw x[i][ow s + kw - p]`) and then along its columns
//! (`y[oh][ow] = max_kh r[oh s + kh - p][ow]`), both passes vectorised over `ow`. The window's
//! first maximum in burn's row-major order wins at both passes, so the output is burn's bit for
//! bit (a NaN anywhere in a window gives NaN, a window of padding only gives `-inf`; tested).
//!
//! [`max_pool2d`] takes this path for f32 tensors on flex without autodiff, dilation 1, floor
//! mode and symmetric padding; everything else is burn's `max_pool2d`.

use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Backend, Flex, TensorMetadata};
use burn::tensor::ops::MaxPoolOptions;
use burn::tensor::{Shape, Tensor, TensorData};
use rayon::prelude::*;

use super::{plain_flex_f32, values_of};

/// One pooling's sizes per axis (rows, then columns).
#[derive(Debug, Clone, Copy)]
pub struct Pool {
    kernel: [usize; 2],
    stride: [usize; 2],
    padding: [usize; 2],
}

/// The two-pass pooling as a flex operation.
#[backend_extension(Flex)]
pub trait MaxPoolBackend: Backend {
    /// `[B, C, H, W] -> [B, C, H', W']`.
    fn max_pool2d_rows_then_columns(x: FloatTensor<Self>, pool: Pool) -> FloatTensor<Self> {
        let [b, c, h, w] = x.shape().dims::<4>();
        let device = x.device();
        let (y, [ho, wo]) = pool_planes(&values_of::<Self>(&x), [h, w], pool);
        Self::float_from_data(TensorData::new(y, Shape::new([b, c, ho, wo])), &device)
    }
}

impl MaxPoolBackend for Flex {}

/// `max_pool2d(x, options)`: the two-pass path where it applies (see the module docs), burn's
/// operation elsewhere.
pub fn max_pool2d(x: Tensor<4>, options: MaxPoolOptions<2>) -> Tensor<4> {
    let [_, _, h, w] = x.dims();
    let symmetric = options.padding.iter().all(|&(a, b)| a == b);
    let padding = options.padding.map(|(a, _)| a);
    let covered = (0..2).all(|i| [h, w][i] + 2 * padding[i] >= options.kernel_size[i]);
    if !(plain_flex_f32(&x)
        && options.dilation == [1, 1]
        && !options.ceil_mode
        && symmetric
        && covered
        && h * w > 0)
    {
        return burn::tensor::module::max_pool2d(x, options);
    }
    let pool = Pool { kernel: options.kernel_size, stride: options.stride, padding };
    Tensor::from_dispatch(
        <burn::backend::Dispatch as MaxPoolBackend>::max_pool2d_rows_then_columns(
            x.into_dispatch(),
            pool,
        ),
    )
}

/// Every `[h, w]` plane of `x` pooled, in parallel over the planes; returns the values and
/// `[H', W']`.
fn pool_planes(x: &[f32], [h, w]: [usize; 2], pool: Pool) -> (Vec<f32>, [usize; 2]) {
    let Pool { kernel: k, stride: s, padding: p } = pool;
    let (ho, wo) = ((h + 2 * p[0] - k[0]) / s[0] + 1, (w + 2 * p[1] - k[1]) / s[1] + 1);
    let mut y = vec![0f32; x.len() / (h * w) * ho * wo];
    y.par_chunks_mut(ho * wo).zip(x.par_chunks(h * w)).for_each_init(
        || vec![0f32; h * wo],
        |rows, (out, plane)| {
            for (line, r) in plane.chunks_exact(w).zip(rows.chunks_exact_mut(wo)) {
                // A constant stride in each arm, so the strided reads vectorise.
                match s[1] {
                    1 => pool_run(line, r, k[1], 1, p[1]),
                    2 => pool_run(line, r, k[1], 2, p[1]),
                    stride => pool_run(line, r, k[1], stride, p[1]),
                }
            }
            for (oh, o) in out.chunks_exact_mut(wo).enumerate() {
                o.fill(f32::NEG_INFINITY);
                for kh in 0..k[0] {
                    let Some(i) = (oh * s[0] + kh).checked_sub(p[0]).filter(|&i| i < h) else {
                        continue;
                    };
                    for (m, &v) in o.iter_mut().zip(&rows[i * wo..][..wo]) {
                        *m = pick(*m, v);
                    }
                }
            }
        },
    );
    (y, [ho, wo])
}

/// `out[o] = max_kw line[o stride + kw - pad]` over the in-bounds `kw` (`-inf` if none).
#[inline(always)]
fn pool_run(line: &[f32], out: &mut [f32], kernel: usize, stride: usize, pad: usize) {
    out.fill(f32::NEG_INFINITY);
    let n = line.len();
    for kw in 0..kernel {
        // Outputs whose column `o stride + kw - pad` lies in `[0, n)`.
        let lo = pad.saturating_sub(kw).div_ceil(stride);
        let hi = if n + pad > kw { ((n + pad - kw - 1) / stride + 1).min(out.len()) } else { 0 };
        for o in lo..hi {
            out[o] = pick(out[o], line[o * stride + kw - pad]);
        }
    }
}

/// burn's update of a running maximum: a larger value or a NaN replaces it.
#[inline(always)]
fn pick(m: f32, v: f32) -> f32 {
    if v > m || v.is_nan() {
        v
    } else {
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::testing::values;
    use burn::tensor::Device;

    fn bits(t: Tensor<4>) -> Vec<u32> {
        t.into_data().try_to_vec::<f32>().unwrap().iter().map(|v| v.to_bits()).collect()
    }

    #[test]
    fn equals_burns_max_pool_bit_for_bit() {
        let device = Device::flex();
        // ResNet's stem pool, the equivariant encoders' 2x2 and 3x3 pools, stride 1 with
        // padding, odd sizes with windows cut at the edges, a window larger than its stride.
        let cases = [
            ([2, 3, 38, 38], [3, 3], [2, 2], [1, 1]),
            ([1, 4, 20, 20], [2, 2], [2, 2], [0, 0]),
            ([1, 5, 11, 9], [3, 3], [3, 3], [0, 0]),
            ([2, 2, 7, 6], [3, 3], [1, 1], [1, 1]),
            ([1, 3, 9, 13], [4, 3], [3, 2], [2, 1]),
            ([1, 1, 5, 5], [5, 5], [1, 1], [0, 0]),
        ];
        for (xs, k, s, p) in cases {
            let x = values(xs, 7, 1.0, &device);
            let options = MaxPoolOptions::new(k).with_stride(s).with_padding(p);
            let ours = max_pool2d(x.clone(), options.clone());
            let burns = burn::tensor::module::max_pool2d(x, options);
            assert_eq!(ours.dims(), burns.dims(), "x{xs:?} k{k:?} s{s:?} p{p:?}");
            assert_eq!(bits(ours), bits(burns), "x{xs:?} k{k:?} s{s:?} p{p:?}");
        }
    }

    #[test]
    fn ties_nan_and_infinities_are_burns() {
        let device = Device::flex();
        // Signed zeros tie (the first in row-major order wins), a NaN wins its windows, -inf
        // inputs stay -inf.
        let mut v: Vec<f32> = (0..36).map(|i| ((i * 7) % 11) as f32 - 5.0).collect();
        v[..4].copy_from_slice(&[-0.0, 0.0, 0.0, -0.0]);
        v[8] = f32::NAN;
        v[20..23].fill(f32::NEG_INFINITY);
        v[30] = f32::INFINITY;
        let x = Tensor::<4>::from_data(TensorData::new(v, [1, 1, 6, 6]), &device);
        for options in [
            MaxPoolOptions::new([2, 2]),
            MaxPoolOptions::new([3, 3]).with_stride([2, 2]).with_padding([1, 1]),
            MaxPoolOptions::new([2, 2]).with_stride([1, 1]),
        ] {
            let ours = bits(max_pool2d(x.clone(), options.clone()));
            let burns = bits(burn::tensor::module::max_pool2d(x.clone(), options));
            let same = |a: u32, b: u32| {
                a == b || (f32::from_bits(a).is_nan() && f32::from_bits(b).is_nan())
            };
            assert!(ours.iter().zip(&burns).all(|(&a, &b)| same(a, b)), "{ours:?} {burns:?}");
        }
    }

    #[test]
    fn other_cases_are_left_to_burn() {
        // Autodiff (the gradient needs burn's indices), dilation and ceil mode give burn's
        // results through burn's operation.
        let device = Device::flex().autodiff();
        let x = values([1, 2, 9, 9], 3, 1.0, &device).require_grad();
        let options = MaxPoolOptions::new([3, 3]).with_stride([2, 2]).with_padding([1, 1]);
        let y = max_pool2d(x.clone(), options.clone());
        let grads = y.sum().backward();
        assert!(x.grad(&grads).is_some(), "the autodiff path keeps its gradient");
        let flex = Device::flex();
        let x = values([1, 2, 9, 9], 3, 1.0, &flex);
        for options in [
            MaxPoolOptions::new([3, 3]).with_dilation([2, 2]),
            MaxPoolOptions::new([2, 2]).with_ceil_mode(true),
        ] {
            let ours = max_pool2d(x.clone(), options.clone());
            assert_eq!(bits(ours), bits(burn::tensor::module::max_pool2d(x.clone(), options)));
        }
    }
}
