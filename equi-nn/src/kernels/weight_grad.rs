//! A convolution's weight gradient on f32 host values: matrix products over im2col patches
//! built straight from the input.
//!
//! `dw [C_out, C_in k_h k_w] = sum over image groups of dy_g [C_out, g H'W'] x cols_g^T`, where
//! row `(c, i, j)` of `cols_g [C_in k_h k_w, g H'W']` holds `x_pad[n, c, s y + d i, s x + d j]`
//! for every image `n` of the group and output position `(y, x)`. The rows are in the filter's
//! own order, so the product is `dw` as it is stored. A group holds enough images for the
//! product's inner size to reach [`INNER`] (one image at 72 px, seven at 9 px), so that the
//! partial sum is not read and written once per small image. The groups are split over the
//! threads, each summing into its own `dw`; the partial sums are added at the end.
//!
//! burn's tensors reach the same products only through copies: the input and the gradient
//! permuted channels first, the patches sliced, concatenated and transposed; in the paper
//! encoder's training step those copies took about a seventh of the time.

use burn::tensor::ops::ConvOptions;
use rayon::prelude::*;

/// The inner size of each product that a group of images reaches at least.
pub const INNER: usize = 512;

/// `dw` for `x [B, C_in, H, W]` and `dy [B, C_out, H', W']` (row-major) of a one-group
/// convolution with filters of shape `w_shape`; returns `[C_out, C_in, k_h, k_w]` row-major.
/// The padding's bottom and right sides are implied by `dy`'s size.
pub fn conv2d_weight_grad(
    x: &[f32],
    x_shape: [usize; 4],
    dy: &[f32],
    dy_shape: [usize; 4],
    w_shape: [usize; 4],
    options: &ConvOptions<2>,
) -> Vec<f32> {
    let [batch, c_in, h, w] = x_shape;
    let [_, c_out, ho, wo] = dy_shape;
    let [_, _, kh, kw] = w_shape;
    assert_eq!(options.groups, 1, "one group");
    assert_eq!(x.len(), batch * c_in * h * w, "input values against their shape");
    assert_eq!(dy.len(), batch * c_out * ho * wo, "gradient values against their shape");
    let geometry = Geometry {
        c_in,
        h,
        w,
        kh,
        kw,
        ho,
        wo,
        stride: options.stride,
        dilation: options.dilation,
        pad: [options.padding[0].0, options.padding[1].0],
    };
    let (q, rows) = (ho * wo, c_in * kh * kw);
    let g = INNER.div_ceil(q.max(1)).clamp(1, batch.max(1));
    let groups: Vec<(usize, usize)> =
        (0..batch).step_by(g).map(|start| (start, g.min(batch - start))).collect();
    let parts = rayon::current_num_threads().clamp(1, groups.len().max(1));
    let partials: Vec<Vec<f32>> = (0..parts)
        .into_par_iter()
        .map(|part| {
            let mut acc = vec![0f32; c_out * rows];
            let mut cols = vec![0f32; rows * g * q];
            let mut dy_g = vec![0f32; c_out * g * q];
            let mine = &groups[part * groups.len() / parts..(part + 1) * groups.len() / parts];
            for (k, &(start, n)) in mine.iter().enumerate() {
                let inner = n * q;
                for m in 0..n {
                    let image = &x[(start + m) * c_in * h * w..][..c_in * h * w];
                    geometry.patches(image, &mut cols, g * q, m * q);
                    let grad = &dy[(start + m) * c_out * q..][..c_out * q];
                    for (o, row) in grad.chunks_exact(q).enumerate() {
                        dy_g[o * inner + m * q..][..q].copy_from_slice(row);
                    }
                }
                // acc [C_out, rows] (+)= dy_g [C_out, inner] x cols^T [inner, rows].
                // SAFETY: every matrix lies inside its buffer with the strides given: acc
                // C_out x rows row-major, dy_g C_out x inner row-major, cols rows x (g q)
                // row-major read as its first `inner` columns transposed.
                unsafe {
                    gemm::gemm(
                        c_out,
                        rows,
                        inner,
                        acc.as_mut_ptr(),
                        1,
                        rows as isize,
                        k > 0,
                        dy_g.as_ptr(),
                        1,
                        inner as isize,
                        cols.as_ptr(),
                        (g * q) as isize,
                        1,
                        1.0,
                        1.0,
                        false,
                        false,
                        false,
                        gemm::Parallelism::None,
                    );
                }
            }
            acc
        })
        .collect();
    let mut partials = partials.into_iter();
    let mut dw = partials.next().expect("at least one part");
    for p in partials {
        dw.iter_mut().zip(&p).for_each(|(a, b)| *a += b);
    }
    dw
}

/// The sizes the patches are built from.
struct Geometry {
    c_in: usize,
    h: usize,
    w: usize,
    kh: usize,
    kw: usize,
    ho: usize,
    wo: usize,
    stride: [usize; 2],
    dilation: [usize; 2],
    pad: [usize; 2],
}

impl Geometry {
    /// One image's patches into columns `at..at + H'W'` of `cols` (rows `(c, i, j)` of `width`
    /// values each), zeros where the window reads the padding.
    fn patches(&self, image: &[f32], cols: &mut [f32], width: usize, at: usize) {
        let [s, d, p] = [self.stride, self.dilation, self.pad];
        for c in 0..self.c_in {
            let plane = &image[c * self.h * self.w..][..self.h * self.w];
            for i in 0..self.kh {
                for j in 0..self.kw {
                    let r = (c * self.kh + i) * self.kw + j;
                    let row = &mut cols[r * width + at..][..self.ho * self.wo];
                    // Output columns x with 0 <= s x + d j - p < W.
                    let shift = (d[1] * j) as isize - p[1] as isize;
                    let first = ((-shift).max(0) as usize).div_ceil(s[1]).min(self.wo);
                    let last = if shift >= self.w as isize {
                        0
                    } else {
                        ((self.w as isize - shift) as usize).div_ceil(s[1]).min(self.wo)
                    }
                    .max(first);
                    for (y, out) in row.chunks_exact_mut(self.wo).enumerate() {
                        let iy = (s[0] * y + d[0] * i) as isize - p[0] as isize;
                        if iy < 0 || iy >= self.h as isize {
                            out.fill(0.0);
                            continue;
                        }
                        let line = &plane[iy as usize * self.w..][..self.w];
                        out[..first].fill(0.0);
                        out[last..].fill(0.0);
                        let x0 = (s[1] * first) as isize + shift;
                        if s[1] == 1 {
                            out[first..last]
                                .copy_from_slice(&line[x0 as usize..x0 as usize + last - first]);
                        } else {
                            for (k, v) in out[first..last].iter_mut().enumerate() {
                                *v = line[x0 as usize + k * s[1]];
                            }
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::testing::{max_rel, values};
    use burn::tensor::Device;

    fn host<const D: usize>(shape: [usize; D], seed: u64) -> Vec<f32> {
        values(shape, seed, 0.5, &Device::flex()).into_data().try_to_vec::<f32>().unwrap()
    }

    /// The sum of the module docs in f64.
    fn direct(
        x: &[f32],
        xs: [usize; 4],
        dy: &[f32],
        gs: [usize; 4],
        ws: [usize; 4],
        o: &ConvOptions<2>,
    ) -> Vec<f32> {
        let ([b, c_in, h, w], [_, c_out, ho, wo], [_, _, kh, kw]) = (xs, gs, ws);
        let mut dw = vec![0f32; c_out * c_in * kh * kw];
        for (idx, v) in dw.iter_mut().enumerate() {
            let (oc, c, i, j) =
                (idx / (c_in * kh * kw), idx / (kh * kw) % c_in, idx / kw % kh, idx % kw);
            let mut sum = 0f64;
            for n in 0..b {
                for y in 0..ho {
                    for xx in 0..wo {
                        let iy = (o.stride[0] * y + o.dilation[0] * i) as isize
                            - o.padding[0].0 as isize;
                        let ix = (o.stride[1] * xx + o.dilation[1] * j) as isize
                            - o.padding[1].0 as isize;
                        if iy < 0 || ix < 0 || iy >= h as isize || ix >= w as isize {
                            continue;
                        }
                        let xv = x[((n * c_in + c) * h + iy as usize) * w + ix as usize] as f64;
                        sum += xv * dy[((n * c_out + oc) * ho + y) * wo + xx] as f64;
                    }
                }
            }
            *v = sum as f32;
        }
        dw
    }

    #[test]
    fn equals_the_direct_sum() {
        // (input, C_out, kernel, stride, padding, dilation): 3x3 same, a strided one, a dilated
        // one, a 1x1, a 7x7 stem, small maps grouped several images to a product (9 px: 7
        // images, a batch that is not a multiple of it), and padding wider than the kernel reach.
        let cases = [
            ([2, 3, 9, 9], 4, 3, 1, 1, 1),
            ([3, 5, 11, 10], 6, 3, 2, 1, 1),
            ([2, 2, 12, 12], 3, 3, 1, 2, 2),
            ([2, 4, 7, 7], 3, 1, 1, 0, 1),
            ([2, 3, 20, 20], 8, 7, 2, 3, 1),
            ([10, 16, 9, 9], 8, 3, 1, 1, 1),
            ([3, 2, 5, 5], 2, 3, 1, 3, 1),
        ];
        for (xs, c_out, k, s, p, d) in cases {
            let options = ConvOptions::new([s; 2], [p; 2], [d; 2], 1);
            let out = |n: usize| (n + 2 * p - d * (k - 1) - 1) / s + 1;
            let gs = [xs[0], c_out, out(xs[2]), out(xs[3])];
            let ws = [c_out, xs[1], k, k];
            let (x, dy) = (host(xs, 1), host(gs, 2));
            let ours = conv2d_weight_grad(&x, xs, &dy, gs, ws, &options);
            let reference = direct(&x, xs, &dy, gs, ws, &options);
            let e = max_rel(&ours, &reference);
            assert!(e < 1e-5, "x{xs:?} k{k} s{s} p{p} d{d}: {e:.2e}");
        }
    }
}
