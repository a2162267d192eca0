//! burn-flex's im2col convolution, bit for bit, with cheaper copies.
//!
//! For `y = x * w` (`x: [B, C_in, H, W]`, `w: [C_out, C_in, k_h, k_w]`, one group) burn-flex
//! converts `x` to NHWC, then for each image and each tile of 512 output positions builds the
//! patches `cols: [tile, k_h k_w C_in]` (kernel row, kernel column, channel) and calls
//! `gemm(w_flat [C_out, k_h k_w C_in], cols^T) -> [C_out, tile]`. Its patch loop copies one
//! value at a time and its write-back is strided in both arrays; on the CPU preset that is
//! more time than the products. Here the patches are filled one in-bounds kernel row at a time
//! (`k_w C_in` contiguous NHWC values for stride and dilation 1), each tile's product is
//! written in place into the output's rows, and the NHWC conversion and the filter layout run
//! in parallel (over blocks of pixels, over output channels). The matrices handed to `gemm`,
//! its arguments and the bias addition are burn-flex's, so the output is bit for bit its own
//! (tested for every layer shape of the CPU preset's encoder and its weight gradients).
//!
//! [`takes_tiled_path`] is burn-flex's choice of this path (it has faster special cases for
//! 1x1 kernels, depthwise and few-channel layers, which keep burn's code).

use burn::tensor::ops::ConvOptions;
use rayon::prelude::*;

use super::Shared;

/// Output positions per patch tile (burn-flex's `TILE_SIZE`).
const TILE: usize = 512;

/// burn-flex's thresholds for its few-channel path: at most this many input channels ...
const SMALL_CHANNELS_IN: usize = 4;
/// ... and at most this many output channels.
const SMALL_CHANNELS_OUT: usize = 16;

/// Output size along one axis: `(n + 2 p - d (k - 1) - 1) / s + 1`.
fn out_size(n: usize, k: usize, s: usize, p: usize, d: usize) -> usize {
    (n + 2 * p - d * (k - 1) - 1) / s + 1
}

/// `[H', W']` of a convolution with symmetric padding.
pub fn out_hw(x: [usize; 4], w: [usize; 4], options: &ConvOptions<2>) -> [usize; 2] {
    let (s, p, d) = (options.stride, options.padding, options.dilation);
    [0, 1].map(|i| out_size(x[2 + i], w[2 + i], s[i], p[i].0, d[i]))
}

/// A product over the patches of every image, `[C_out, B H' W']` (`spatial = H' W'`), plus
/// the bias, moved to `[B, C_out, H', W']`.
pub fn images_of(
    product: &[f32],
    batch: usize,
    c_out: usize,
    spatial: usize,
    bias: Option<&[f32]>,
) -> Vec<f32> {
    let n = batch * spatial;
    assert_eq!(product.len(), c_out * n, "product values against their shape");
    let mut out = vec![0f32; batch * c_out * spatial];
    out.par_chunks_mut(c_out * spatial).enumerate().for_each(|(b, image)| {
        for (o, plane) in image.chunks_exact_mut(spatial).enumerate() {
            let add = bias.map_or(0.0, |bias| bias[o]);
            for (v, &y) in plane.iter_mut().zip(&product[o * n + b * spatial..][..spatial]) {
                *v = y + add;
            }
        }
    });
    out
}

/// Whether burn-flex's `conv2d` for f32 takes its generic im2col path for these shapes: one
/// group, symmetric padding, not a stride-1 unpadded 1x1 kernel, not a depthwise layer, not
/// its few-channel case, not a 1-D row (its direct path), and a non-empty output.
pub fn takes_tiled_path(x: [usize; 4], w: [usize; 4], options: &ConvOptions<2>) -> bool {
    let [_, c_in, h, wd] = x;
    let [c_out, per_group, kh, kw] = w;
    let symmetric = options.padding.iter().all(|&(a, b)| a == b);
    if options.groups != 1 || per_group != c_in || !symmetric {
        return false;
    }
    let pad = [options.padding[0].0, options.padding[1].0];
    let one_by_one = kh == 1 && kw == 1 && options.stride == [1, 1] && pad == [0, 0];
    let depthwise = per_group == 1 && c_out == c_in;
    let small = c_in <= SMALL_CHANNELS_IN && c_out <= SMALL_CHANNELS_OUT;
    let row = kh == 1 && h == 1;
    let fits = (0..2).all(|i| {
        let n = [h, wd][i] + 2 * pad[i];
        n > options.dilation[i] * ([kh, kw][i] - 1)
    });
    !(one_by_one || depthwise || small || row) && fits && x[0] > 0 && c_in > 0 && c_out > 0
}

/// `conv2d(x, w) + bias` on host data in burn-flex's arithmetic (see the module docs); the
/// caller checks [`takes_tiled_path`]. Returns `[B, C_out, H', W']` row-major.
pub fn conv2d(
    x: &[f32],
    x_shape: [usize; 4],
    w: &[f32],
    w_shape: [usize; 4],
    bias: Option<&[f32]>,
    options: &ConvOptions<2>,
) -> Vec<f32> {
    let [batch, c_in, h, wd] = x_shape;
    let [c_out, _, kh, kw] = w_shape;
    let [s, d] = [options.stride, options.dilation];
    let p = [options.padding[0].0, options.padding[1].0];
    let [ho, wo] = out_hw(x_shape, w_shape, options);
    let (spatial, col_len) = (ho * wo, c_in * kh * kw);

    // [C_out, C_in, k_h, k_w] -> [C_out, k_h, k_w, C_in].
    let mut w_flat = vec![0f32; c_out * col_len];
    w_flat.par_chunks_mut(col_len).zip(w.par_chunks(col_len)).for_each(|(dst, src)| {
        for (c, taps) in src.chunks_exact(kh * kw).enumerate() {
            for (k, &v) in taps.iter().enumerate() {
                dst[k * c_in + c] = v;
            }
        }
    });
    let image = c_in * h * wd;
    let nhwc = to_nhwc(x, c_in, h * wd);

    let tiles = spatial.div_ceil(TILE);
    let mut out = vec![0f32; batch * c_out * spatial];
    let dst = Shared(out.as_mut_ptr());
    // One job per (image, tile); each writes the columns `start..end` of its image's rows.
    (0..batch * tiles).into_par_iter().for_each(|job| {
        let (b, t) = (job / tiles, job % tiles);
        let (start, end) = (t * TILE, ((t + 1) * TILE).min(spatial));
        let n = end - start;
        let mut cols = vec![0f32; n * col_len];
        let src = &nhwc[b * image..(b + 1) * image];
        for (row, q) in cols.chunks_exact_mut(col_len).zip(start..end) {
            let (oy, ox) = (q / wo, q % wo);
            for i in 0..kh {
                let iy = (oy * s[0] + i * d[0]) as isize - p[0] as isize;
                if iy < 0 || iy >= h as isize {
                    continue;
                }
                let line = &src[iy as usize * wd * c_in..(iy as usize + 1) * wd * c_in];
                let dst = &mut row[i * kw * c_in..(i + 1) * kw * c_in];
                let x0 = (ox * s[1]) as isize - p[1] as isize;
                if d[1] == 1 {
                    // Kernel columns j with 0 <= x0 + j < W, copied as one run.
                    let j0 = (-x0).max(0) as usize;
                    let j1 = ((wd as isize - x0).min(kw as isize)).max(0) as usize;
                    if j0 < j1 {
                        let from = (x0 + j0 as isize) as usize * c_in;
                        dst[j0 * c_in..j1 * c_in]
                            .copy_from_slice(&line[from..from + (j1 - j0) * c_in]);
                    }
                } else {
                    for j in 0..kw {
                        let ix = x0 + (j * d[1]) as isize;
                        if ix >= 0 && ix < wd as isize {
                            let from = ix as usize * c_in;
                            dst[j * c_in..(j + 1) * c_in].copy_from_slice(&line[from..from + c_in]);
                        }
                    }
                }
            }
        }
        // SAFETY: this job's block of `out` is rows `b C_out ..` (row stride `spatial`),
        // columns `start..end`, which no other job writes.
        unsafe {
            gemm(&w_flat, &cols, c_out, col_len, n, dst.at(b * c_out * spatial + start), spatial)
        };
    });
    if let Some(bias) = bias {
        for (row, channel) in out.chunks_exact_mut(spatial).zip(bias.iter().cycle()) {
            row.iter_mut().for_each(|v| *v += channel);
        }
    }
    out
}

/// Pixels per job of [`to_nhwc`]: one cache line of each input plane.
const PIXELS: usize = 16;

/// `x [B, C, Q]` as `[B, Q, C]` (row-major), in jobs of [`PIXELS`] pixels of one image, so
/// that a batch of one splits over the threads too and each job reads whole cache lines.
fn to_nhwc(x: &[f32], c: usize, q: usize) -> Vec<f32> {
    let mut nhwc = vec![0f32; x.len()];
    nhwc.par_chunks_mut(c * q).zip(x.par_chunks(c * q)).for_each(|(dst, src)| {
        dst.par_chunks_mut(PIXELS * c).enumerate().for_each(|(job, block)| {
            let q0 = job * PIXELS;
            for (k, plane) in src.chunks_exact(q).enumerate() {
                for (px, v) in block.chunks_exact_mut(c).zip(&plane[q0..]) {
                    px[k] = *v;
                }
            }
        });
    });
    nhwc
}

/// burn-flex's `gemm_f32` for its convolution: `a [m, k] x b^T` with `b: [n, k]` row-major,
/// `[m, n]` written at `c` with row stride `c_rs`, the products split over threads from
/// `192^3` multiply-adds (its arithmetic does not depend on where the result goes).
///
/// # Safety
/// `c` points at `m` rows of `n` writable values, `c_rs` apart, that nothing else accesses.
pub(crate) unsafe fn gemm(
    a: &[f32],
    b: &[f32],
    m: usize,
    k: usize,
    n: usize,
    c: *mut f32,
    c_rs: usize,
) {
    let parallelism = if m * n * k >= 192 * 192 * 192 {
        gemm::Parallelism::Rayon(0)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: `a` holds m x k, `b` n x k values with the strides given; `c` is the caller's.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c,
            1,
            c_rs as isize,
            false,
            a.as_ptr(),
            1,
            k as isize,
            b.as_ptr(),
            k as isize,
            1,
            0.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::testing::{differing_bits, values};
    use burn::tensor::{Device, Tensor};

    fn burns(x: &Tensor<4>, w: &Tensor<4>, b: Option<&Tensor<1>>, o: &ConvOptions<2>) -> Vec<f32> {
        burn::tensor::module::conv2d(x.clone(), w.clone(), b.cloned(), o.clone())
            .into_data()
            .try_to_vec::<f32>()
            .unwrap()
    }

    #[test]
    fn equals_burn_flex_bit_for_bit() {
        let device = Device::flex();
        let cases = [
            // The CPU preset's encoder at batch 8: 3x3 blocks at 40, 20, 10, 5 px ...
            ([8, 16, 40, 40], [16, 16, 3, 3], 1, 1, 1),
            ([8, 16, 20, 20], [32, 16, 3, 3], 1, 1, 1),
            ([8, 64, 10, 10], [64, 64, 3, 3], 1, 1, 1),
            ([8, 128, 5, 5], [256, 128, 3, 3], 1, 1, 1),
            // ... their weight gradients (batch and channels swapped, the output gradient as
            // the filter, stride and dilation swapped) ...
            ([16, 8, 40, 40], [16, 8, 40, 40], 1, 1, 1),
            ([3, 8, 40, 40], [16, 8, 40, 40], 1, 2, 1),
            ([64, 8, 11, 11], [128, 8, 5, 5], 1, 1, 2),
            // ... and strides, dilations, odd sizes and a tile boundary (600 positions).
            ([2, 5, 13, 11], [6, 5, 3, 3], 2, 1, 1),
            ([1, 6, 20, 30], [7, 6, 5, 3], 1, 2, 1),
            ([2, 5, 9, 9], [3, 5, 3, 3], 1, 0, 2),
        ];
        for (xs, ws, s, p, d) in cases {
            let options = ConvOptions::new([s; 2], [p; 2], [d; 2], 1);
            assert!(takes_tiled_path(xs, ws, &options), "x{xs:?} w{ws:?}");
            let x = values(xs, 7, 1.0, &device);
            let w = values(ws, 8, 0.5, &device);
            let b = values([ws[0]], 9, 1.0, &device);
            let host = |t: &Tensor<4>| t.to_data().try_to_vec::<f32>().unwrap();
            let bias = b.to_data().try_to_vec::<f32>().unwrap();
            for with_bias in [false, true] {
                let ours =
                    conv2d(&host(&x), xs, &host(&w), ws, with_bias.then_some(&bias[..]), &options);
                let theirs = burns(&x, &w, with_bias.then_some(&b), &options);
                let differ = differing_bits(&ours, &theirs);
                assert_eq!(differ, 0, "x{xs:?} w{ws:?} s{s} p{p} d{d} bias {with_bias}");
            }
        }
    }

    #[test]
    fn burn_flex_special_cases_are_left_to_it() {
        let plain = ConvOptions::new([1; 2], [1; 2], [1; 2], 1);
        // The stem: 3 channels in, 16 out (burn-flex's few-channel path).
        assert!(!takes_tiled_path([8, 3, 40, 40], [16, 3, 5, 5], &plain));
        // A 1x1 shortcut.
        let unpadded = ConvOptions::new([1; 2], [0; 2], [1; 2], 1);
        assert!(!takes_tiled_path([8, 16, 20, 20], [32, 16, 1, 1], &unpadded));
        // Groups, asymmetric padding, an empty output.
        assert!(!takes_tiled_path(
            [8, 16, 20, 20],
            [16, 8, 3, 3],
            &ConvOptions::new([1; 2], [1; 2], [1; 2], 2)
        ));
        let asym =
            ConvOptions { stride: [1; 2], padding: [(1, 0), (1, 1)], dilation: [1; 2], groups: 1 };
        assert!(!takes_tiled_path([8, 16, 20, 20], [16, 16, 3, 3], &asym));
        assert!(!takes_tiled_path([8, 16, 2, 2], [16, 16, 5, 5], &unpadded));
        assert!(takes_tiled_path([8, 16, 20, 20], [16, 16, 3, 3], &plain));
    }
}
