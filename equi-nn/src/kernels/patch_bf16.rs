//! A convolution's products in bfloat16 over patches paired along the kernel's rows, for
//! inference.
//!
//! `y[b][o][p] = bias[o] + sum_{c, i, j} w[o][c][i][j] x_pad[b][c][s oy + i][s ox + j]`, with
//! both factors rounded to bfloat16 and the sums in f32 (the `bf16_pairs` kernel). The pairs run along
//! a kernel row, `(j, j + 1)` for even `j`; an odd kernel width pads a zero weight. For one
//! output position the pair's two input values are neighbours in the input row, and at stride
//! 2 the pairs of 16 neighbouring positions are 32 consecutive input values, converted by one
//! instruction. So the patches are packed straight from the zero-padded input, with no f32
//! im2col copy, and a kernel of width 3 or 7 (FA8's stride-2 layers, the stems) costs 4/3 or
//! 8/7 of its multiply-adds at twice the f32 rate. Stride 1 and 2, kernels at least 2 wide, one
//! group, no dilation; AVX512-BF16 only ([`PatchPairs::applies`]).

use burn::tensor::ops::ConvOptions;
use rayon::prelude::*;

use super::bf16_pairs::{has_bf16, pair};
use super::tiled_conv::out_hw;
use super::Shared;

/// Output positions per job's packed patches (four vectors of the product's blocks).
const POSITIONS: usize = 64;

/// A layer's filters rounded to bfloat16 and paired along their rows, with its bias and
/// options.
#[derive(Debug, Clone)]
pub struct PatchPairs {
    /// `[C_out, C_in, k_h, k_w / 2]` pairs (`k_w` rounded up).
    w: Vec<u32>,
    shape: [usize; 4],
    bias: Option<Vec<f32>>,
    options: ConvOptions<2>,
}

impl PatchPairs {
    /// Whether this CPU and layer take the paired path (see the module docs).
    pub fn applies(w_shape: [usize; 4], options: &ConvOptions<2>) -> bool {
        let [_, _, _, kw] = w_shape;
        let symmetric = options.padding.iter().all(|&(a, b)| a == b);
        let stride = options.stride == [1, 1] || options.stride == [2, 2];
        has_bf16()
            && kw >= 2
            && options.groups == 1
            && options.dilation == [1, 1]
            && symmetric
            && stride
    }

    /// Rounds and pairs `w [C_out, C_in, k_h, k_w]` (row-major); the caller checks
    /// [`applies`](Self::applies).
    pub fn new(
        w: &[f32],
        shape: [usize; 4],
        bias: Option<&[f32]>,
        options: &ConvOptions<2>,
    ) -> Self {
        let [c_out, c_in, kh, kw] = shape;
        assert_eq!(w.len(), c_out * c_in * kh * kw, "filter values against their shape");
        let jp = kw.div_ceil(2);
        let pairs = w
            .chunks_exact(kw)
            .flat_map(|row| {
                (0..jp).map(|q| pair(row[2 * q], row.get(2 * q + 1).copied().unwrap_or(0.0)))
            })
            .collect();
        Self { w: pairs, shape, bias: bias.map(<[f32]>::to_vec), options: options.clone() }
    }

    /// `[C_out, C_in, k_h, k_w]`: the filters' shape.
    pub fn shape(&self) -> [usize; 4] {
        self.shape
    }

    /// The layer's stride, padding, dilation and groups.
    pub fn options(&self) -> &ConvOptions<2> {
        &self.options
    }

    /// `conv2d(x, w) + bias` for `x [B, C_in, H, W]` (row-major); returns `[B, C_out, H', W']`.
    pub fn conv2d(&self, x: &[f32], x_shape: [usize; 4]) -> Vec<f32> {
        let [batch, c_in, h, w] = x_shape;
        let [c_out, _, kh, kw] = self.shape;
        assert_eq!(c_in, self.shape[1], "input channels against the filters'");
        let [ho, wo] = out_hw(x_shape, self.shape, &self.options);
        if batch * ho * wo == 0 {
            return Vec::new();
        }
        let p = [self.options.padding[0].0, self.options.padding[1].0];
        // The zero-padded input, one spare zero column for the padded tap of an odd kernel.
        let (hp, wp) = (h + 2 * p[0], w + 2 * p[1] + 1);
        let mut xp = vec![0f32; batch * c_in * hp * wp];
        xp.par_chunks_mut(hp * wp).zip(x.par_chunks(h * w)).for_each(|(dst, src)| {
            for (row, line) in src.chunks_exact(w).enumerate() {
                dst[(row + p[0]) * wp + p[1]..][..w].copy_from_slice(line);
            }
        });
        let layer = Padded {
            x: &xp,
            c_in,
            hp,
            wp,
            ho,
            wo,
            kh,
            jp: kw.div_ceil(2),
            s: self.options.stride[0],
        };
        let spatial = ho * wo;
        let n = batch * spatial;
        // One image: its [C_out, H' W'] product is the output. More: [C_out, B H' W'], then
        // each image's block moved into place.
        let mut product = vec![0f32; c_out * n];
        let k2 = c_in * kh * layer.jp;
        let blocks = n.div_ceil(POSITIONS);
        // Output channels split too where there are few position blocks, so that each thread
        // has several jobs.
        let groups =
            (4 * rayon::current_num_threads()).div_ceil(blocks).clamp(1, c_out.div_ceil(6));
        let per_group = c_out.div_ceil(groups).next_multiple_of(6).min(c_out);
        let groups = c_out.div_ceil(per_group);
        let dst = Shared(product.as_mut_ptr());
        (0..blocks * groups).into_par_iter().for_each_init(Vec::new, |a, job| {
            let (block, group) = (job / groups, job % groups);
            let t0 = block * POSITIONS;
            let nt = POSITIONS.min(n - t0);
            let (o0, rows) = (group * per_group, per_group.min(c_out - group * per_group));
            a.resize(k2 * POSITIONS, 0);
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `applies` built these pairs only where the CPU has AVX512-BF16; job
            // (block, group) writes columns t0..t0 + nt of rows o0..o0 + rows only.
            unsafe {
                avx512::pack(&layer, t0, nt, a);
                super::bf16_pairs::avx512::product(
                    a.as_ptr(),
                    POSITIONS,
                    nt,
                    &self.w[o0 * k2..][..rows * k2],
                    k2,
                    rows,
                    dst.at(o0 * n + t0),
                    n,
                    super::bf16_pairs::avx512::LANES,
                );
            }
            #[cfg(not(target_arch = "x86_64"))]
            unreachable!("pairs are only built on x86-64 ({job} {a:?} {o0} {rows} {nt})");
        });
        if batch == 1 {
            product.par_chunks_mut(spatial).enumerate().for_each(|(o, plane)| {
                let add = self.bias.as_ref().map_or(0.0, |b| b[o]);
                plane.iter_mut().for_each(|v| *v += add);
            });
            return product;
        }
        super::tiled_conv::images_of(&product, batch, c_out, spatial, self.bias.as_deref())
    }
}

/// The zero-padded input `[B, C_in, hp, wp]` and the sizes the packing needs.
struct Padded<'a> {
    x: &'a [f32],
    c_in: usize,
    hp: usize,
    wp: usize,
    ho: usize,
    wo: usize,
    kh: usize,
    /// Pairs per kernel row.
    jp: usize,
    /// Stride (1 or 2, the same on both axes).
    s: usize,
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    use super::{Padded, POSITIONS};
    use crate::kernels::bf16_pairs::avx512::{consecutive, interleaved, LANES};

    /// `a[k][t]` for output positions `t0 + t`, `t < nt`: pair `k = (c k_h + i) jp + q` holds
    /// the two input values under taps `(i, 2q)` and `(i, 2q + 1)`. Positions run along
    /// output rows; each run within one row is packed 16 positions at a time.
    ///
    /// # Safety
    /// The CPU has AVX-512 F, BW and BF16; `a` holds `k2 * POSITIONS` pairs.
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    pub(super) unsafe fn pack(l: &Padded, t0: usize, nt: usize, a: &mut [u32]) {
        let spatial = l.ho * l.wo;
        let mut t = 0;
        while t < nt {
            let q = (t0 + t) % spatial;
            let (b, oy, ox) = ((t0 + t) / spatial, q / l.wo, q % l.wo);
            let run = (l.wo - ox).min(nt - t);
            for c in 0..l.c_in {
                let plane = &l.x[(b * l.c_in + c) * l.hp * l.wp..][..l.hp * l.wp];
                for i in 0..l.kh {
                    let line = &plane[(oy * l.s + i) * l.wp..][..l.wp];
                    for q in 0..l.jp {
                        let k = (c * l.kh + i) * l.jp + q;
                        let dst = a.as_mut_ptr().add(k * POSITIONS + t);
                        row(line, ox * l.s + 2 * q, run, l.s, dst);
                    }
                }
            }
            t += run;
        }
    }

    /// `run` pairs `(line[x0 + s r], line[x0 + s r + 1])` for `r < run` into `dst`.
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    #[inline]
    unsafe fn row(line: &[f32], x0: usize, run: usize, s: usize, dst: *mut u32) {
        let load = |at: usize, n: usize| -> __m512 {
            let n = n.min(line.len().saturating_sub(at)).min(LANES);
            let mask = if n == LANES { u16::MAX } else { (1u16 << n) - 1 };
            // SAFETY: the lanes loaded are inside `line`.
            unsafe { _mm512_maskz_loadu_ps(mask, line.as_ptr().add(at.min(line.len()))) }
        };
        for r in (0..run).step_by(LANES) {
            let n = LANES.min(run - r);
            let pairs = match s {
                2 => {
                    let at = x0 + 2 * r;
                    consecutive(load(at, 2 * n), load(at + LANES, (2 * n).saturating_sub(LANES)))
                }
                _ => interleaved(load(x0 + r, n), load(x0 + r + 1, n)),
            };
            let mask = if n == LANES { u16::MAX } else { (1u16 << n) - 1 };
            _mm512_mask_storeu_epi32(dst.add(r).cast(), mask, pairs);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::bf16_pairs::rounded;
    use crate::kernels::testing::{direct_f64, host_values, max_rel};

    #[test]
    fn computes_the_rounded_operands_convolution() {
        if !has_bf16() {
            return;
        }
        // (input, output channels, kernel, stride, padding): FA8's 7x7 stem and its stride-2
        // 3x3 layers, the C8 encoder's 5x5 stem at stride 1, an even kernel, rows that end
        // inside a 16-position vector and a 64-position block, output channels off the
        // 6-row blocks.
        let cases = [
            ([2, 3, 20, 20], 16, 7, 2, 3),
            ([3, 16, 10, 10], 32, 3, 2, 1),
            ([1, 8, 5, 5], 13, 3, 2, 1),
            ([1, 3, 24, 21], 10, 5, 1, 0),
            ([2, 5, 9, 11], 7, 4, 1, 2),
            ([1, 4, 40, 37], 5, 3, 1, 1),
        ];
        for (xs, c_out, k, s, p) in cases {
            let ws = [c_out, xs[1], k, k];
            let options = ConvOptions::new([s; 2], [p; 2], [1; 2], 1);
            assert!(PatchPairs::applies(ws, &options));
            let x = host_values(xs.iter().product(), 3, 1.0);
            let w = host_values(ws.iter().product(), 4, 0.5);
            let bias: Vec<f32> = (0..c_out).map(|o| o as f32 * 0.25).collect();
            let got = PatchPairs::new(&w, ws, Some(&bias), &options).conv2d(&x, xs);
            let mut want = direct_f64(&x, xs, &w, ws, [s, p], rounded);
            let plane = want.len() / (xs[0] * c_out);
            for (k, v) in want.iter_mut().enumerate() {
                *v += bias[k / plane % c_out];
            }
            assert_eq!(got.len(), want.len(), "{xs:?} k{k} s{s}");
            let e = max_rel(&got, &want);
            assert!(e < 2e-6, "{xs:?} -> {c_out} k{k} s{s} p{p}: {e:.2e}");
            let empty = [0, xs[1], xs[2], xs[3]];
            assert!(PatchPairs::new(&w, ws, None, &options).conv2d(&[], empty).is_empty());
        }
    }

    #[test]
    fn other_layers_are_left_to_the_f32_paths() {
        let opts = |s, d, g| ConvOptions::new([s; 2], [1; 2], [d; 2], g);
        // A 1x1 kernel, stride 3, a dilation, groups.
        assert!(!PatchPairs::applies([8, 8, 1, 1], &opts(1, 1, 1)));
        assert!(!PatchPairs::applies([8, 8, 3, 3], &opts(3, 1, 1)));
        assert!(!PatchPairs::applies([8, 8, 3, 3], &opts(1, 2, 1)));
        assert!(!PatchPairs::applies([8, 4, 3, 3], &opts(1, 1, 2)));
        let uneven =
            ConvOptions { stride: [1; 2], padding: [(1, 0), (1, 1)], dilation: [1; 2], groups: 1 };
        assert!(!PatchPairs::applies([8, 8, 3, 3], &uneven));
    }
}
