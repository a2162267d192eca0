//! The 16 Winograd products with bfloat16 operands and f32 sums, for inference.
//!
//! `Mt_e [tiles, C_out] = bf16(V_e) x bf16(U_e)`: both operands rounded to bfloat16 (8
//! significant bits, to nearest even), each product and every sum in f32. On a CPU with
//! AVX512-BF16 one `vdpbf16ps` does 32 multiply-adds (16 lanes, a channel pair each), twice a
//! 512-bit f32 FMA's, and the filters take half the bytes. The operands pair consecutive input
//! channels: `V` is packed per tile position as `[C_in / 2, tiles]` pairs, `U` at preparation as
//! `[E, C_out, C_in / 2]` pairs (an odd channel count pads a zero channel). Elsewhere the same
//! rounded operands go through the f32 products.

use burn::tensor::bf16;
use rayon::prelude::*;

use super::{Shared, Strip, E};

/// A pair of bfloat16 values in one `u32`: `lo` (the even channel) in the low half.
fn pair(lo: f32, hi: f32) -> u32 {
    (bf16::from_f32(lo).to_bits() as u32) | ((bf16::from_f32(hi).to_bits() as u32) << 16)
}

/// The value in bfloat16 and back (round to nearest even).
fn rounded(v: f32) -> f32 {
    bf16::from_f32(v).to_f32()
}

/// A layer's transformed filters rounded to bfloat16, in the layout its products read.
#[derive(Debug, Clone)]
pub(super) enum Bf16Filters {
    /// `[E, C_out, C_in / 2]` channel pairs, for `vdpbf16ps`.
    Pairs(Vec<u32>),
    /// `[E, C_out, C_in]` rounded values as f32, for CPUs without AVX512-BF16.
    Rounded(Vec<f32>),
}

impl Bf16Filters {
    /// `u [E, C_out, C_in]` (a [`super::Filters`]'s values) rounded and laid out.
    pub(super) fn new(u: &[f32], c_out: usize, c_in: usize) -> Self {
        if !has_bf16() {
            return Self::Rounded(u.iter().map(|&v| rounded(v)).collect());
        }
        let k2 = c_in.div_ceil(2);
        let mut pairs = vec![0u32; E * c_out * k2];
        pairs.par_chunks_mut(k2).zip(u.par_chunks(c_in)).for_each(|(dst, row)| {
            for (k, d) in dst.iter_mut().enumerate() {
                *d = pair(row[2 * k], row.get(2 * k + 1).copied().unwrap_or(0.0));
            }
        });
        Self::Pairs(pairs)
    }

    /// `m = Mt [C_out, E, stride]` from `v = V [C_in, E, stride]`, as
    /// [`products`](super::products) but with the operands in bfloat16.
    pub(super) fn products(
        &self,
        v: &[f32],
        strip: Strip,
        c_in: usize,
        c_out: usize,
        m: &mut [f32],
    ) {
        match self {
            Self::Rounded(u) => {
                let v: Vec<f32> = v.par_iter().map(|&x| rounded(x)).collect();
                super::products(&v, u, strip, c_in, c_out, m)
            }
            #[cfg(target_arch = "x86_64")]
            Self::Pairs(u) => {
                let dst = Shared(m.as_mut_ptr());
                (0..E).into_par_iter().for_each_init(Vec::new, |a, e| {
                    // SAFETY: `Pairs` is only built where the CPU has AVX512-BF16 (`has_bf16`);
                    // position e writes Mt's elements [., e, ..tiles] only.
                    unsafe { avx512::position(v, u, strip, c_in, c_out, e, a, dst) }
                });
            }
            #[cfg(not(target_arch = "x86_64"))]
            Self::Pairs(_) => unreachable!("pairs are only built on x86-64"),
        }
    }
}

/// Whether the CPU has the AVX-512 subsets the paired products use.
fn has_bf16() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::is_x86_feature_detected as has;
        has!("avx512f") && has!("avx512bw") && has!("avx512bf16")
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    use super::{Shared, Strip, E};

    /// Lanes of one vector: tiles per `vdpbf16ps`.
    const LANES: usize = 16;
    /// Output channels per block (one broadcast pair each).
    const NR: usize = 6;
    /// Vectors of tiles per block: `MR_MAX * NR` accumulators, `MR_MAX` loads and a broadcast
    /// fit the 32 registers.
    const MR_MAX: usize = 4;

    /// The product of tile position `e`: its operand `V_e` packed into `a` as `[C_in / 2,
    /// tiles rounded up to 16]` pairs, then blocks of up to 64 tiles by 6 output channels.
    ///
    /// # Safety
    /// The CPU has AVX-512 F, BW and BF16; `u` is `[E, C_out, C_in / 2]` pairs, `v` and the
    /// buffer behind `dst` are `[C_in, E, stride]` and `[C_out, E, stride]`.
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn position(
        v: &[f32],
        u: &[u32],
        strip: Strip,
        c_in: usize,
        c_out: usize,
        e: usize,
        a: &mut Vec<u32>,
        dst: Shared,
    ) {
        let Strip { tiles, stride } = strip;
        let (k2, t16) = (c_in.div_ceil(2), tiles.next_multiple_of(LANES));
        a.resize(k2 * t16, 0);
        pack(v, c_in, e * stride, E * stride, tiles, t16, a);
        let ue = &u[e * c_out * k2..][..c_out * k2];
        let tail = tiles - (t16 - LANES);
        let last_mask: u16 = if tail == LANES { u16::MAX } else { (1u16 << tail) - 1 };
        for o0 in (0..c_out).step_by(NR) {
            let nr = NR.min(c_out - o0);
            for t0 in (0..t16).step_by(MR_MAX * LANES) {
                let mr = MR_MAX.min((t16 - t0) / LANES);
                let mask = if t0 + mr * LANES == t16 { last_mask } else { u16::MAX };
                let job = Block {
                    a: a.as_ptr().add(t0),
                    a_stride: t16,
                    b: ue.as_ptr().add(o0 * k2),
                    k2,
                    out: dst.at(o0 * E * stride + e * stride + t0),
                    out_stride: E * stride,
                    mask,
                };
                dispatch(&job, mr, nr);
            }
        }
    }

    /// `a[k][t] = (bf16 V[2k][t], bf16 V[2k + 1][t])` for `t < tiles`, zero up to `t16`; row `c`
    /// of `V_e` starts at `v[offset + c * c_stride]`.
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    unsafe fn pack(
        v: &[f32],
        c_in: usize,
        offset: usize,
        c_stride: usize,
        tiles: usize,
        t16: usize,
        a: &mut [u32],
    ) {
        // Word 2i of the result from word i of `lo`, word 2i + 1 from word i of `hi` (words
        // 16.. of `cvtne2ps_pbh`'s output).
        let mut idx = [0i16; 32];
        for i in 0..16 {
            idx[2 * i] = i as i16;
            idx[2 * i + 1] = 16 + i as i16;
        }
        let interleave = _mm512_loadu_si512(idx.as_ptr().cast());
        let load = |c: usize, t: usize, mask: u16| -> __m512 {
            if c >= c_in {
                return _mm512_setzero_ps();
            }
            // SAFETY: the lanes loaded are tiles t.. of row c, inside `v`.
            unsafe { _mm512_maskz_loadu_ps(mask, v.as_ptr().add(offset + c * c_stride + t)) }
        };
        for (k, row) in a.chunks_exact_mut(t16).enumerate() {
            for t in (0..t16).step_by(LANES) {
                let n = LANES.min(tiles.saturating_sub(t));
                let mask = if n == LANES { u16::MAX } else { (1u16 << n) - 1 };
                let (lo, hi) = (load(2 * k, t, mask), load(2 * k + 1, t, mask));
                let words: __m512i = std::mem::transmute(_mm512_cvtne2ps_pbh(hi, lo));
                let pairs = _mm512_permutexvar_epi16(interleave, words);
                _mm512_storeu_si512(row.as_mut_ptr().add(t).cast(), pairs);
            }
        }
    }

    /// One block of the product: `mr` vectors of tiles by `nr` output channels.
    struct Block {
        a: *const u32,
        a_stride: usize,
        b: *const u32,
        k2: usize,
        out: *mut f32,
        out_stride: usize,
        /// The lanes of the last vector that are tiles.
        mask: u16,
    }

    /// [`block`] with its sizes as constants.
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    unsafe fn dispatch(job: &Block, mr: usize, nr: usize) {
        macro_rules! nrs {
            ($mr:literal) => {
                match nr {
                    1 => block::<$mr, 1>(job),
                    2 => block::<$mr, 2>(job),
                    3 => block::<$mr, 3>(job),
                    4 => block::<$mr, 4>(job),
                    5 => block::<$mr, 5>(job),
                    _ => block::<$mr, 6>(job),
                }
            };
        }
        match mr {
            1 => nrs!(1),
            2 => nrs!(2),
            3 => nrs!(3),
            _ => nrs!(4),
        }
    }

    /// `out[j][i] = sum_k a[k][i] . b[j][k]` for `MR` vectors of tiles `i` and `NR` output
    /// channels `j`, each term a channel pair's two products.
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    #[inline]
    unsafe fn block<const MR: usize, const NR: usize>(job: &Block) {
        let mut acc = [[_mm512_setzero_ps(); MR]; NR];
        for k in 0..job.k2 {
            let mut av = [_mm512_setzero_si512(); MR];
            for (i, a) in av.iter_mut().enumerate() {
                *a = _mm512_loadu_si512(job.a.add(k * job.a_stride + i * LANES).cast());
            }
            for (j, row) in acc.iter_mut().enumerate() {
                let b: __m512bh =
                    std::mem::transmute(_mm512_set1_epi32(*job.b.add(j * job.k2 + k) as i32));
                for (s, a) in row.iter_mut().zip(&av) {
                    *s = _mm512_dpbf16_ps(*s, std::mem::transmute::<__m512i, __m512bh>(*a), b);
                }
            }
        }
        for (j, row) in acc.iter().enumerate() {
            for (i, s) in row.iter().enumerate() {
                let p = job.out.add(j * job.out_stride + i * LANES);
                match i + 1 == MR {
                    true => _mm512_mask_storeu_ps(p, job.mask, *s),
                    false => _mm512_storeu_ps(p, *s),
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::testing::{host_values, max_rel};

    /// `Mt [C_out, E, stride]` from the rounded operands, summed in f64.
    fn reference(v: &[f32], u: &[f32], strip: Strip, c_in: usize, c_out: usize) -> Vec<f32> {
        let mut m = vec![0f32; c_out * E * strip.stride];
        for o in 0..c_out {
            for e in 0..E {
                for t in 0..strip.tiles {
                    let s: f64 = (0..c_in)
                        .map(|c| {
                            let x = rounded(v[(c * E + e) * strip.stride + t]) as f64;
                            x * rounded(u[(e * c_out + o) * c_in + c]) as f64
                        })
                        .sum();
                    m[(o * E + e) * strip.stride + t] = s as f32;
                }
            }
        }
        m
    }

    /// Only the tiles of each position, the values the output transform reads.
    fn tiles_of(m: &[f32], strip: Strip) -> Vec<f32> {
        m.chunks(strip.stride).flat_map(|p| p[..strip.tiles].to_vec()).collect()
    }

    #[test]
    fn products_are_the_rounded_operands_products() {
        // Tiles off and on the 16 lanes and the 64-tile blocks, odd channel counts, output
        // channels off the 6-channel blocks, the paper encoder's 9 px layer.
        let cases =
            [(7, 13, 5), (16, 8, 6), (25, 64, 11), (70, 33, 64), (130, 64, 13), (25, 512, 512)];
        for (tiles, c_in, c_out) in cases {
            let strip = Strip { tiles, stride: tiles + super::super::L };
            let v = host_values(c_in * E * strip.stride, 1, 1.0);
            let u = host_values(E * c_out * c_in, 2, 0.5);
            let want = tiles_of(&reference(&v, &u, strip, c_in, c_out), strip);
            let mut paths = vec![Bf16Filters::Rounded(u.iter().map(|&x| rounded(x)).collect())];
            if has_bf16() {
                paths.push(Bf16Filters::new(&u, c_out, c_in));
            }
            for filters in paths {
                let mut m = vec![f32::NAN; c_out * E * strip.stride];
                filters.products(&v, strip, c_in, c_out, &mut m);
                let got = tiles_of(&m, strip);
                let e = max_rel(&got, &want);
                let kind = matches!(filters, Bf16Filters::Pairs(_));
                assert!(e < 2e-6, "tiles {tiles} C_in {c_in} C_out {c_out} pairs {kind}: {e:.2e}");
            }
        }
    }

    #[test]
    fn pairs_hold_the_even_channel_low() {
        assert_eq!(pair(1.0, -2.0), 0x3f80 | (0xc000 << 16));
        // 1 + 2^-8 is a tie between 1 and 1 + 2^-7: to the even significand, 1.
        assert_eq!(pair(1.0 + 2f32.powi(-8), 0.0), 0x3f80);
    }
}
