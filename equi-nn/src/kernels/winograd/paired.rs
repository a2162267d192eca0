//! The F(2x2, 3x3) convolution with bfloat16 products on AVX512-BF16, for inference.
//!
//! The same three steps as the f32 path, each written for the paired products:
//! - the input transform reads 16 neighbouring tiles of two input channels at once and writes
//!   `B^T d B` straight as channel pairs, `A [E, C_in / 2, T16]` (`T16`: the chunk's `T` tiles
//!   rounded up to 16), with no f32 copy of `V` in between;
//! - one product per tile position, `Mt_e = A_e x U_e` ([`product`]), whose output lies as
//!   `Mt [C_out, T16 / 16, E, 16]`: one group of 16 tiles holds its 16 positions in 1 KiB;
//! - the output transform reads a group as 16 vectors and writes its `A^T m A` blocks into the
//!   image with masked stores.
//!
//! Each transformed input and filter value is rounded to bfloat16 (to nearest even), every
//! product and sum is f32; the result equals that of the f32 products on the same rounded
//! operands but for the order of the sums (tested).

use rayon::prelude::*;
use std::arch::x86_64::*;
use std::ops::Range;

use super::{Layer, Shared, E};
use crate::kernels::bf16_pairs::avx512::{interleaved, product, LANES};
use crate::kernels::bf16_pairs::pair;
use crate::kernels::scratch::Scratch;

/// `u [E, C_out, C_in]` (transformed filters) as `[E, C_out, C_in / 2]` pairs of consecutive
/// input channels (an odd count pads a zero channel).
pub(super) fn filter_pairs(u: &[f32], c_out: usize, c_in: usize) -> Vec<u32> {
    let k2 = c_in.div_ceil(2);
    let mut pairs = vec![0u32; E * c_out * k2];
    pairs.par_chunks_mut(k2).zip(u.par_chunks(c_in)).for_each(|(dst, row)| {
        for (k, d) in dst.iter_mut().enumerate() {
            *d = pair(row[2 * k], row.get(2 * k + 1).copied().unwrap_or(0.0));
        }
    });
    pairs
}

/// `conv2d(x, w) + bias` for `x [B, C_in, H, W]` and filter pairs `u` ([`filter_pairs`]):
/// `[B, C_out, ho, wo]`.
///
/// # Safety
/// The CPU has AVX-512 F, BW and BF16; `x` holds `B` images of the layer's input and `u` its
/// `E * C_out * ceil(C_in / 2)` pairs.
pub(super) unsafe fn conv2d(
    x: &[f32],
    batch: usize,
    l: &Layer,
    u: &[u32],
    bias: Option<&[f32]>,
) -> Vec<f32> {
    let mut out = vec![0f32; batch * l.c_out * l.ho * l.wo];
    let rows = batch * l.ty;
    let (chunks, _) = l.chunks(rows, 1);
    let k2 = l.c_in.div_ceil(2);
    let longest = (rows.div_ceil(chunks) * l.tx).next_multiple_of(LANES);
    let dst = Shared(out.as_mut_ptr());
    (0..chunks).into_par_iter().for_each_init(
        || (Scratch::new(E * k2 * longest), Scratch::new(l.c_out * E * longest)),
        |(a, m), k| {
            let rows = k * rows / chunks..(k + 1) * rows / chunks;
            let tiles = rows.len() * l.tx;
            let t16 = tiles.next_multiple_of(LANES);
            // SAFETY: a u32 and an f32 have one size and alignment, and every bit pattern is
            // either; the chunk writes every pair it reads but the lanes past `tiles`, whose
            // products are never stored.
            let a = unsafe {
                std::slice::from_raw_parts_mut(a.as_mut_ptr().cast::<u32>(), E * k2 * t16)
            };
            let m = &mut m[..l.c_out * E * t16];
            let chunk = Chunk { l, rows, tiles, t16, k2 };
            // SAFETY: the caller's CPU has AVX512-BF16; the chunks' tile rows are disjoint,
            // and so are the output rows they write.
            unsafe {
                chunk.inputs(x, a);
                chunk.products(a, u, m);
                chunk.outputs(m, bias, dst);
            }
        },
    );
    out
}

/// One chunk of tile rows: row `r` is row `r % ty` of image `r / ty`; its tiles are numbered
/// row after row, `tiles` in all.
struct Chunk<'a> {
    l: &'a Layer,
    rows: Range<usize>,
    tiles: usize,
    t16: usize,
    k2: usize,
}

/// A u32 pointer the jobs of one step share, each writing its own elements.
#[derive(Clone, Copy)]
struct Pairs(*mut u32);
// SAFETY: the jobs that share one write disjoint elements (see each use).
unsafe impl Send for Pairs {}
unsafe impl Sync for Pairs {}

/// Lanes `0 <= c + j < len` of a 16-lane access at offset `c` of a row of `len` values.
fn inside(c: isize, len: usize) -> u16 {
    lanes(-c, len as isize - c)
}

/// The lanes `lo..hi` of 16 (clamped), as a mask.
fn lanes(lo: isize, hi: isize) -> u16 {
    let (lo, hi) = (lo.clamp(0, 16) as u32, hi.clamp(0, 16) as u32);
    match hi > lo {
        true => (((1u64 << hi) - 1) & !((1u64 << lo) - 1)) as u16,
        false => 0,
    }
}

/// Indices that take the even (`EVEN`) or odd (`ODD`) values of two 16-lane vectors.
const EVEN: [i32; 16] = {
    let mut idx = [0; 16];
    let mut i = 0;
    while i < 16 {
        idx[i] = 2 * i as i32;
        i += 1;
    }
    idx
};
const ODD: [i32; 16] = plus(EVEN, 1);
/// Indices that interleave two 16-lane vectors `a`, `b` as `a0 b0 a1 b1 ..`: lanes 0-7 of
/// each (`LOW`), then lanes 8-15 (`HIGH`).
const LOW: [i32; 16] = {
    let mut idx = [0; 16];
    let mut i = 0;
    while i < 8 {
        idx[2 * i] = i as i32;
        idx[2 * i + 1] = 16 + i as i32;
        i += 1;
    }
    idx
};
const HIGH: [i32; 16] = plus(LOW, 8);

/// `idx` with `k` added to every index.
const fn plus(mut idx: [i32; 16], k: i32) -> [i32; 16] {
    let mut i = 0;
    while i < 16 {
        idx[i] += k;
        i += 1;
    }
    idx
}

impl Chunk<'_> {
    /// `a = A [E, C_in / 2, t16]`: the transformed tiles of channels `2k, 2k + 1` as pairs,
    /// one job per channel pair.
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    unsafe fn inputs(&self, x: &[f32], a: &mut [u32]) {
        let dst = Pairs(a.as_mut_ptr());
        (0..self.k2).into_par_iter().for_each(|k| {
            // SAFETY: as the caller's; job k writes A[., k, ..] only.
            unsafe { self.input_pair(x, k, dst) }
        });
    }

    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    unsafe fn input_pair(&self, x: &[f32], k: usize, dst: Pairs) {
        let l = self.l;
        let plane = |b: usize, c: usize| -> Option<&[f32]> {
            (c < l.c_in).then(|| &x[(b * l.c_in + c) * l.h * l.w..][..l.h * l.w])
        };
        for (kr, r) in self.rows.clone().enumerate() {
            let (b, y0) = (r / l.ty, (r % l.ty) * 2);
            let (lo, hi) = (plane(b, 2 * k), plane(b, 2 * k + 1));
            for i0 in (0..l.tx).step_by(LANES) {
                let mask = lanes(0, (l.tx - i0) as isize);
                // Column `j` of tile `i0 + t` is input column `c0 + 2t + j`: the four loads of
                // each row start at c0, c0 + 16, c0 + 2 and c0 + 18.
                let c0 = (2 * i0) as isize - l.p as isize;
                let cols = [c0, c0 + 16, c0 + 2, c0 + 18].map(|c| (c, inside(c, l.w)));
                let v0 = self.tile_transform(lo, y0, cols);
                let v1 = match hi {
                    Some(_) => self.tile_transform(hi, y0, cols),
                    None => [_mm512_setzero_ps(); E],
                };
                let t = kr * l.tx + i0;
                for e in 0..E {
                    let at = dst.0.add((e * self.k2 + k) * self.t16 + t);
                    _mm512_mask_storeu_epi32(at.cast(), mask, interleaved(v0[e], v1[e]));
                }
            }
        }
    }

    /// `B^T d B` of 16 neighbouring tiles of tile row `y0 / 2` in one channel's plane, whose
    /// columns start at `cols` (offset in the row, lanes inside it): position `e` of tile `t`
    /// in lane `t`. Lanes past the row read zeros or neighbours (never stored).
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    unsafe fn tile_transform(
        &self,
        plane: Option<&[f32]>,
        y0: usize,
        cols: [(isize, u16); 4],
    ) -> [__m512; E] {
        let l = self.l;
        let plane = plane.expect("a channel pair's first channel exists");
        let (even, odd) =
            (_mm512_loadu_si512(EVEN.as_ptr().cast()), _mm512_loadu_si512(ODD.as_ptr().cast()));
        let mut d = [[_mm512_setzero_ps(); 4]; 4];
        for (i, di) in d.iter_mut().enumerate() {
            let iy = (y0 + i) as isize - l.p as isize;
            if iy < 0 || iy as usize >= l.h {
                continue;
            }
            let row = plane.as_ptr().add(iy as usize * l.w);
            // Masked lanes are not read: the pointer may lie outside the row.
            let [a, b, c, e] = cols.map(|(c, mask)| match mask {
                u16::MAX => _mm512_loadu_ps(row.wrapping_offset(c)),
                mask => _mm512_maskz_loadu_ps(mask, row.wrapping_offset(c)),
            });
            di[0] = _mm512_permutex2var_ps(a, even, b);
            di[1] = _mm512_permutex2var_ps(a, odd, b);
            di[2] = _mm512_permutex2var_ps(c, even, e);
            di[3] = _mm512_permutex2var_ps(c, odd, e);
        }
        // Rows, then columns, of B^T = [[1, 0, -1, 0], [0, 1, 1, 0], [0, -1, 1, 0], [0, 1, 0, -1]].
        let bt = |x: [__m512; 4]| {
            [
                _mm512_sub_ps(x[0], x[2]),
                _mm512_add_ps(x[1], x[2]),
                _mm512_sub_ps(x[2], x[1]),
                _mm512_sub_ps(x[1], x[3]),
            ]
        };
        let mut t = [[_mm512_setzero_ps(); 4]; 4];
        for j in 0..4 {
            let col = bt([d[0][j], d[1][j], d[2][j], d[3][j]]);
            for (ti, c) in t.iter_mut().zip(col) {
                ti[j] = c;
            }
        }
        let mut v = [_mm512_setzero_ps(); E];
        for (i, ti) in t.iter().enumerate() {
            v[i * 4..][..4].copy_from_slice(&bt(*ti));
        }
        v
    }

    /// `m = Mt [C_out, t16 / 16, E, 16]`: one product per tile position, split over the threads.
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    unsafe fn products(&self, a: &[u32], u: &[u32], m: &mut [f32]) {
        let (k2, t16, c_out) = (self.k2, self.t16, self.l.c_out);
        let dst = Shared(m.as_mut_ptr());
        let groups = t16 / LANES;
        (0..E).into_par_iter().for_each(|e| {
            let (ae, ue) = (&a[e * k2 * t16..][..k2 * t16], &u[e * c_out * k2..][..c_out * k2]);
            // SAFETY: as the caller's; position e writes Mt[., ., e, ..] only.
            unsafe {
                let out = dst.at(e * LANES);
                product(
                    ae.as_ptr(),
                    t16,
                    self.tiles,
                    ue,
                    k2,
                    c_out,
                    out,
                    groups * E * LANES,
                    E * LANES,
                )
            }
        });
    }

    /// The output blocks `A^T m A + bias` of every tile in the image `out [B, C_out, ho, wo]`,
    /// cropped at the right and bottom edges; one job per output channel.
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    unsafe fn outputs(&self, m: &[f32], bias: Option<&[f32]>, out: Shared) {
        (0..self.l.c_out).into_par_iter().for_each(|o| {
            // SAFETY: as the caller's; job o writes its own output planes' rows of this chunk.
            unsafe { self.output_channel(m, bias.map_or(0.0, |b| b[o]), o, out) }
        });
    }

    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    unsafe fn output_channel(&self, m: &[f32], add: f32, o: usize, out: Shared) {
        let l = self.l;
        let groups = self.t16 / LANES;
        let (low, high) =
            (_mm512_loadu_si512(LOW.as_ptr().cast()), _mm512_loadu_si512(HIGH.as_ptr().cast()));
        let add = _mm512_set1_ps(add);
        for g in 0..groups {
            let mg = m.as_ptr().add((o * groups + g) * E * LANES);
            let x: [__m512; E] = std::array::from_fn(|e| _mm512_loadu_ps(mg.add(e * LANES)));
            // Rows, then columns, of A^T = [[1, 1, 1, 0], [0, 1, -1, -1]].
            let at = |v: [__m512; 4]| {
                [
                    _mm512_add_ps(_mm512_add_ps(v[0], v[1]), v[2]),
                    _mm512_sub_ps(_mm512_sub_ps(v[1], v[2]), v[3]),
                ]
            };
            let mut s = [[_mm512_setzero_ps(); 4]; 2];
            for j in 0..4 {
                let col = at([x[j], x[4 + j], x[8 + j], x[12 + j]]);
                s[0][j] = col[0];
                s[1][j] = col[1];
            }
            // Row i of the 2x2 blocks: lanes 2t, 2t + 1 of (lo, hi) are tile t's two outputs.
            let rows = s.map(|si| {
                let [y0, y1] = at(si).map(|v| _mm512_add_ps(v, add));
                [_mm512_permutex2var_ps(y0, low, y1), _mm512_permutex2var_ps(y0, high, y1)]
            });
            // The group's tiles by runs within one tile row.
            let mut lane = 0;
            while lane < LANES && g * LANES + lane < self.tiles {
                let t = g * LANES + lane;
                let (kr, col) = (t / l.tx, t % l.tx);
                let end = (lane + l.tx - col).min(LANES).min(self.tiles - g * LANES);
                let r = self.rows.start + kr;
                let (b, y0) = (r / l.ty, (r % l.ty) * 2);
                // Value q of a row's pair of vectors is output column 2 col + q - 2 lane.
                let shift = 2 * col as isize - 2 * lane as isize;
                let q_end = (2 * end as isize).min(l.wo as isize - shift);
                for (i, [lo, hi]) in rows.iter().enumerate() {
                    if y0 + i >= l.ho {
                        break;
                    }
                    let line = out.at(((b * l.c_out + o) * l.ho + y0 + i) * l.wo);
                    // Masked lanes are not written: the pointer may lie outside the row.
                    let at = line.wrapping_offset(shift);
                    let q0 = 2 * lane as isize;
                    _mm512_mask_storeu_ps(at, lanes(q0, q_end), *lo);
                    _mm512_mask_storeu_ps(at.wrapping_add(16), lanes(q0 - 16, q_end - 16), *hi);
                }
                lane = end;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::{conv2d_with, Filters, Operands, Tiling};
    use crate::kernels::bf16_pairs::{has_bf16, rounded};
    use crate::kernels::testing::{direct_f64, host_values, max_rel};
    use burn::tensor::ops::ConvOptions;

    #[test]
    fn lane_indices_split_and_interleave_as_documented() {
        use super::{EVEN, HIGH, LOW, ODD};
        assert!((0..16).all(|i| EVEN[i] == 2 * i as i32 && ODD[i] == 2 * i as i32 + 1));
        let (a, b) = (|i: usize| i as i32, |i: usize| 16 + i as i32);
        let interleaved: Vec<i32> = (0..16).flat_map(|i| [a(i), b(i)]).collect();
        assert_eq!([LOW, HIGH].concat(), interleaved);
    }

    #[test]
    fn equals_the_f32_products_of_the_same_rounded_operands() {
        if !has_bf16() {
            return;
        }
        // Rows of tiles shorter and longer than 16 (groups that span rows, several groups per
        // row), odd sizes (cropped edges), paddings 0-2, an odd channel count (a zero pair), a
        // batch whose chunks span images, and the paper encoder's layers at batch 1.
        let cases = [
            ([1, 5, 7, 9], 6, 1),
            ([2, 16, 9, 9], 16, 1),
            ([3, 8, 5, 6], 11, 2),
            ([2, 13, 40, 37], 9, 0),
            ([1, 64, 72, 72], 64, 1),
            ([4, 32, 20, 20], 40, 1),
            ([1, 512, 9, 9], 512, 1),
        ];
        for (xs, c_out, p) in cases {
            let c_in = xs[1];
            let ws = [c_out, c_in, 3, 3];
            let options = ConvOptions::new([1; 2], [p; 2], [1; 2], 1);
            let x = host_values(xs.iter().product(), 1, 1.0);
            let w = host_values(ws.iter().product(), 2, (1.0 / (9 * c_in) as f32).sqrt());
            let bias = host_values(c_out, 3, 1.0);
            let f32_filters = Filters::tiled(&w, ws, Tiling::F2x2);
            let paired = Filters::bf16(&w, ws).expect("the CPU has AVX512-BF16");
            assert!(matches!(paired.u, Operands::Pairs(_)));
            let Operands::F32(u) = &f32_filters.u else { unreachable!() };
            let rounded_filters = Filters {
                u: Operands::Rounded(u.iter().map(|&v| rounded(v)).collect()),
                ..f32_filters
            };
            let got = conv2d_with(&x, xs, &paired, Some(&bias), &options);
            let want = conv2d_with(&x, xs, &rounded_filters, Some(&bias), &options);
            let e = max_rel(&got, &want);
            assert!(e < 2e-6, "x{xs:?} C_out {c_out} p{p}: {e:.2e} from the rounded f32 products");
            // And both within bfloat16's rounding of the exact convolution.
            let mut exact = direct_f64(&x, xs, &w, ws, [1, p], |v| v);
            let plane = exact.len() / (xs[0] * c_out);
            for (k, chunk) in exact.chunks_mut(plane).enumerate() {
                chunk.iter_mut().for_each(|v| *v += bias[k % c_out]);
            }
            let e = max_rel(&got, &exact);
            assert!(e < 2e-2, "x{xs:?} C_out {c_out} p{p}: {e:.2e} from the exact convolution");
        }
    }
}
