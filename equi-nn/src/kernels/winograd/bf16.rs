//! The 16 Winograd products with bfloat16 operands and f32 sums, for inference.
//!
//! `Mt_e [tiles, C_out] = bf16(V_e) x bf16(U_e)`: both operands rounded to bfloat16 (8
//! significant bits, to nearest even), each product and every sum in f32. On a CPU with
//! AVX512-BF16 one `vdpbf16ps` does 32 multiply-adds (16 lanes, a channel pair each), twice a
//! 512-bit f32 FMA's, and the filters take half the bytes. The operands pair consecutive input
//! channels: `V` is packed per tile position as `[C_in / 2, tiles]` pairs, `U` at preparation as
//! `[E, C_out, C_in / 2]` pairs (an odd channel count pads a zero channel). Elsewhere the same
//! rounded operands go through the f32 products.

use rayon::prelude::*;

use super::{Shared, Strip, E};
use crate::kernels::bf16_pairs::{has_bf16, pair, rounded};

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

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    use super::{Shared, Strip, E};
    use crate::kernels::bf16_pairs::avx512::{interleaved, product, LANES};

    /// The product of tile position `e`: its operand `V_e` packed into `a` as `[C_in / 2,
    /// tiles rounded up to 16]` pairs, then [`product`] with `U_e`.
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
        product(a.as_ptr(), t16, tiles, ue, k2, c_out, dst.at(e * stride), E * stride);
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
                let pairs = interleaved(load(2 * k, t, mask), load(2 * k + 1, t, mask));
                _mm512_storeu_si512(row.as_mut_ptr().add(t).cast(), pairs);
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
}
