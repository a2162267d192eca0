//! The filter gradient of the F(2x2, 3x3) convolution, by the same transforms.
//!
//! The forward is linear in the transformed filters `U_e = (G w G^T)_e`, so its adjoint in `w`
//! is `dw[o][c] = G^T dU[o][c] G` with `dU_e [C_out, C_in] = dM_e [C_out, tiles] x V_e^T [tiles,
//! C_in]`: `V` the input tiles' transform `B^T d B` of the forward and `dM = A dy A^T` the output
//! gradient's 2x2 blocks taken back through the output transform (zero where the forward cropped
//! its last tiles). The 16 products are 4/9 of the im2col gradient's (`dy x cols^T`) size. In
//! f32 its error against an f64 sum is within four times that of the im2col gradient (tested).

use burn::tensor::ops::ConvOptions;
use rayon::prelude::*;
use std::ops::Range;

use super::super::scratch::Scratch;
use super::{both_sides, copy_lanes, input_tiles, Layer, Shared, Strip, E, F2, L, M, N};

/// `A = (A^T)^T = [[1, 0], [1, 1], [1, -1], [0, -1]]` on one column: a 2x2 output block's
/// gradient back to the 4x4 tile positions.
#[inline(always)]
fn a([g0, g1]: [f32; M]) -> [f32; N] {
    [g0, g0 + g1, g0 - g1, -g1]
}

/// `G^T = [[1, 1/2, 1/2, 0], [0, 1/2, -1/2, 0], [0, 1/2, 1/2, 1]]` on one column: the 4x4
/// transformed filter's gradient back to the 3x3 filter.
#[inline(always)]
fn gt([x0, x1, x2, x3]: [f32; N]) -> [f32; 3] {
    [x0 + 0.5 * x1 + 0.5 * x2, 0.5 * x1 - 0.5 * x2, 0.5 * x1 + 0.5 * x2 + x3]
}

/// Tiles that each chunk's products sum over at least (unless the layer has fewer): every
/// chunk reads and writes all of `dU`, `16 C_out C_in` values.
const MIN_TILES: usize = 256;

/// Whether [`conv2d_weight_grad`] computes this layer's filter gradient: a layer that
/// [`applies`](super::applies) with at least one tile per 1024 filter values (`C_out C_in`).
/// With fewer, `dU`'s reads and writes outweigh the products saved, and the im2col gradient is
/// faster (the `conv_kernels` bench: 2.8 against 1.8 ms for 512 channels on one 9x9 map, 25
/// tiles; 1.1 against 1.4 ms for 256 channels on eight 5x5 maps, 72 tiles).
pub fn grad_applies(x: [usize; 4], w: [usize; 4], options: &ConvOptions<2>) -> bool {
    let p = options.padding[0].0;
    let tiles = || x[0] * (x[2] + 2 * p - 2).div_ceil(M) * (x[3] + 2 * p - 2).div_ceil(M);
    super::applies(x, w, options) && tiles() * 1024 >= w[0] * w[1]
}

/// `dw [C_out, C_in, 3, 3]` (row-major) of a layer that [`applies`](super::applies), for `x [B,
/// C_in, H, W]` and its output gradient `dy [B, C_out, H + 2p - 2, W + 2p - 2]`.
pub fn conv2d_weight_grad(
    x: &[f32],
    x_shape: [usize; 4],
    dy: &[f32],
    dy_shape: [usize; 4],
    options: &ConvOptions<2>,
) -> Vec<f32> {
    let [batch, c_in, h, wd] = x_shape;
    let [_, c_out, ho, wo] = dy_shape;
    let p = options.padding[0].0;
    assert_eq!([ho, wo], [h + 2 * p - 2, wd + 2 * p - 2], "gradient size against the output's");
    assert_eq!(x.len(), batch * c_in * h * wd, "input values against their shape");
    assert_eq!(dy.len(), batch * c_out * ho * wo, "gradient values against their shape");
    let layer = Layer::new(x_shape, c_out, p);
    // The forward's chunks, of at least MIN_TILES tiles. One chunk per core: one part per
    // thread, each summing its chunks into its own dU; else one dU, each step split.
    let rows = batch * layer.ty;
    let (chunks, per_core) = layer.chunks(rows, MIN_TILES.div_ceil(layer.tx));
    let parts = if per_core { rayon::current_num_threads().min(chunks) } else { 1 };
    let longest = strip(rows.div_ceil(chunks) * layer.tx).stride;
    let partials: Vec<Vec<f32>> = (0..parts)
        .into_par_iter()
        .map(|part| {
            let mut du = vec![0f32; E * c_out * c_in];
            let mut v = Scratch::new(c_in * E * longest);
            let mut m = Scratch::new(c_out * E * longest);
            for k in part * chunks / parts..(part + 1) * chunks / parts {
                let (r0, r1) = (k * rows / chunks, (k + 1) * rows / chunks);
                let strip = strip((r1 - r0) * layer.tx);
                let (v, m) =
                    (&mut v[..c_in * E * strip.stride], &mut m[..c_out * E * strip.stride]);
                input_tiles::<M, N, F2>(x, &layer, r0..r1, strip, v);
                gradient_tiles(dy, &layer, r0..r1, strip, m);
                accumulate(v, m, strip, c_in, c_out, &mut du);
            }
            du
        })
        .collect();
    let mut partials = partials.into_iter();
    let mut du = partials.next().expect("at least one part");
    for other in partials {
        du.iter_mut().zip(&other).for_each(|(a, b)| *a += b);
    }
    filter_grad(&du, c_out, c_in)
}

/// The strip of `tiles` tiles, its stride odd: at a power of two (504 tiles + L) the 16 tile
/// positions' rows fall on one cache set and gemm's packing of them took half of the time.
fn strip(tiles: usize) -> Strip {
    Strip { tiles, stride: (tiles + L) | 1 }
}

/// The output gradient's tiles of tile rows `rows` into `m`: `dM [C_out, E, stride]`,
/// `dM[o][e][t] = (A dy_{t,o} A^T)_e`.
fn gradient_tiles(dy: &[f32], l: &Layer, rows: Range<usize>, strip: Strip, m: &mut [f32]) {
    m.par_chunks_mut(E * strip.stride).enumerate().for_each(|(o, mo)| {
        #[cfg(target_arch = "x86_64")]
        if super::avx2() {
            // SAFETY: the CPU has AVX2.
            return unsafe { gradient_channel_avx2(dy, l, rows.clone(), strip.stride, o, mo) };
        }
        gradient_channel(dy, l, rows.clone(), strip.stride, o, mo)
    });
}

/// [`gradient_channel`] compiled for AVX2 (8-lane vectors).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn gradient_channel_avx2(
    dy: &[f32],
    l: &Layer,
    rows: Range<usize>,
    stride: usize,
    o: usize,
    mo: &mut [f32],
) {
    gradient_channel(dy, l, rows, stride, o, mo)
}

/// Output channel `o` of [`gradient_tiles`]: `mo = dM[o]`.
#[inline(always)]
fn gradient_channel(
    dy: &[f32],
    l: &Layer,
    rows: Range<usize>,
    stride: usize,
    o: usize,
    mo: &mut [f32],
) {
    for (k, r) in rows.enumerate() {
        let (b, y0) = (r / l.ty, (r % l.ty) * M);
        let plane = &dy[(b * l.c_out + o) * l.ho * l.wo..][..l.ho * l.wo];
        for t0 in (0..l.tx).step_by(L) {
            // The L blocks' 2x2 gradients, zero past the output's right and bottom edges.
            let mut g = [[[0f32; L]; M]; M];
            for (i, gi) in g.iter_mut().enumerate().take(l.ho - y0) {
                let line = &plane[(y0 + i) * l.wo..][..l.wo];
                let from = &line[(t0 * M).min(l.wo)..];
                let seg: [f32; L * M] = match from.get(..L * M) {
                    Some(whole) => whole.try_into().expect("L M values"),
                    None => {
                        let mut seg = [0f32; L * M];
                        seg[..from.len()].copy_from_slice(from);
                        seg
                    }
                };
                for (j, gij) in gi.iter_mut().enumerate() {
                    for (lane, v) in gij.iter_mut().enumerate() {
                        *v = seg[lane * M + j];
                    }
                }
            }
            let t = both_sides(a, &g);
            let at = k * l.tx + t0;
            for e in 0..E {
                copy_lanes(&mut mo[e * stride + at..], &t[e / N][e % N], L);
            }
        }
    }
}

/// `du[e] (+)= dM_e [C_out, tiles] x V_e^T [tiles, C_in]` for every tile position `e`, the
/// positions split over the threads.
fn accumulate(v: &[f32], m: &[f32], strip: Strip, c_in: usize, c_out: usize, du: &mut [f32]) {
    let dst = Shared(du.as_mut_ptr());
    let Strip { tiles, stride } = strip;
    (0..E).into_par_iter().for_each(|e| {
        // SAFETY: product e reads dM_e ([C_out, tiles], row stride E stride, column stride 1)
        // and V_e^T ([tiles, C_in], row stride 1, column stride E stride) inside their buffers,
        // and writes du's block e ([C_out, C_in] row-major) only.
        unsafe {
            gemm::gemm(
                c_out,
                c_in,
                tiles,
                dst.at(e * c_out * c_in),
                1,
                c_in as isize,
                true,
                m.as_ptr().add(e * stride),
                1,
                (E * stride) as isize,
                v.as_ptr().add(e * stride),
                (E * stride) as isize,
                1,
                1.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::None,
            );
        }
    });
}

/// `dw[o][c] = G^T dU[.][o][c] G` for `du [E, C_out, C_in]`: `[C_out, C_in, 3, 3]`.
fn filter_grad(du: &[f32], c_out: usize, c_in: usize) -> Vec<f32> {
    let mut dw = vec![0f32; c_out * c_in * 9];
    dw.par_chunks_mut(c_in * 9).enumerate().for_each(|(o, row)| {
        for c0 in (0..c_in).step_by(L) {
            let lanes = L.min(c_in - c0);
            let mut x = [[[0f32; L]; N]; N];
            for (e, xe) in x.iter_mut().flatten().enumerate() {
                xe[..lanes].copy_from_slice(&du[(e * c_out + o) * c_in + c0..][..lanes]);
            }
            let g = both_sides(gt, &x);
            for lane in 0..lanes {
                for (k, d) in row[(c0 + lane) * 9..][..9].iter_mut().enumerate() {
                    *d = g[k / 3][k % 3][lane];
                }
            }
        }
    });
    dw
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::testing::{host_values, max_rel};
    use crate::kernels::weight_grad as im2col;

    /// `dw` summed directly in f64.
    fn direct_f64(x: &[f32], xs: [usize; 4], dy: &[f32], c_out: usize, p: usize) -> Vec<f32> {
        let [batch, c_in, h, wd] = xs;
        let (ho, wo) = (h + 2 * p - 2, wd + 2 * p - 2);
        let mut dw = vec![0f32; c_out * c_in * 9];
        for o in 0..c_out {
            for c in 0..c_in {
                for i in 0..3 {
                    for j in 0..3 {
                        let mut s = 0f64;
                        for b in 0..batch {
                            for r in 0..ho {
                                for q in 0..wo {
                                    let (iy, ix) = (
                                        (r + i) as isize - p as isize,
                                        (q + j) as isize - p as isize,
                                    );
                                    if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < wd
                                    {
                                        let xv = x
                                            [((b * c_in + c) * h + iy as usize) * wd + ix as usize];
                                        let g = dy[((b * c_out + o) * ho + r) * wo + q];
                                        s += xv as f64 * g as f64;
                                    }
                                }
                            }
                        }
                        dw[((o * c_in + c) * 3 + i) * 3 + j] = s as f32;
                    }
                }
            }
        }
        dw
    }

    #[test]
    fn the_gradient_is_left_to_im2col_where_tiles_are_few_for_the_filters() {
        let o = ConvOptions::new([1; 2], [1; 2], [1; 2], 1);
        assert!(grad_applies([64, 64, 72, 72], [64, 64, 3, 3], &o));
        assert!(grad_applies([8, 256, 5, 5], [256, 256, 3, 3], &o), "72 tiles, 64 needed");
        assert!(!grad_applies([1, 512, 9, 9], [512, 512, 3, 3], &o), "25 tiles, 256 needed");
        assert!(grad_applies([64, 512, 9, 9], [512, 512, 3, 3], &o));
        assert!(!grad_applies([64, 32, 9, 9], [32, 32, 3, 3], &o), "the forward is im2col's");
    }

    #[test]
    fn within_four_times_the_error_of_the_im2col_gradient() {
        // Odd and even sizes (cropped edge tiles, both edges), paddings 0-2, channels off the
        // lane width, several chunks per part (the 40 px batch), one tile row per image.
        let cases = [
            ([2, 16, 9, 9], 16, 1),
            ([1, 13, 7, 10], 9, 0),
            ([3, 8, 5, 6], 11, 2),
            ([6, 64, 40, 40], 64, 1),
            ([4, 72, 2, 2], 80, 1),
        ];
        for (xs, c_out, p) in cases {
            let ws = [c_out, xs[1], 3, 3];
            let options = ConvOptions::new([1; 2], [p; 2], [1; 2], 1);
            let (ho, wo) = (xs[2] + 2 * p - 2, xs[3] + 2 * p - 2);
            let dys = [xs[0], c_out, ho, wo];
            let x = host_values(xs.iter().product(), 1, 0.5);
            let dy = host_values(dys.iter().product(), 2, 0.5);
            let reference = direct_f64(&x, xs, &dy, c_out, p);
            let ours = conv2d_weight_grad(&x, xs, &dy, dys, &options);
            let theirs = im2col::conv2d_weight_grad(&x, xs, &dy, dys, ws, &options);
            let (e_ours, e_im2col) = (max_rel(&ours, &reference), max_rel(&theirs, &reference));
            assert!(
                e_ours <= 4.0 * e_im2col.max(1e-7),
                "x{xs:?} C_out {c_out} p{p}: {e_ours:.2e} against im2col's {e_im2col:.2e}"
            );
        }
    }
}
