//! Matrix products with bfloat16 operands and f32 sums, on AVX512-BF16.
//!
//! `out [R, n] = B [R, K] x A [K, n]` with both operands rounded to bfloat16 (8 significant
//! bits, to nearest even) and paired along `K`: one `u32` holds two consecutive `K` entries,
//! the even one in the low half. One `vdpbf16ps` then does 32 multiply-adds (16 columns of
//! `A`, a pair each), twice a 512-bit f32 FMA's, and the operands take half the bytes. The
//! Winograd products and the bf16 patch convolution share this kernel; each packs its own `A`.

use burn::tensor::bf16;

/// A pair of bfloat16 values in one `u32`: `lo` (the even entry) in the low half.
pub(crate) fn pair(lo: f32, hi: f32) -> u32 {
    (bf16::from_f32(lo).to_bits() as u32) | ((bf16::from_f32(hi).to_bits() as u32) << 16)
}

/// The value in bfloat16 and back (round to nearest even).
pub(crate) fn rounded(v: f32) -> f32 {
    bf16::from_f32(v).to_f32()
}

/// Whether the CPU has the AVX-512 subsets the paired products use.
pub(crate) fn has_bf16() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::is_x86_feature_detected as has;
        has!("avx512f") && has!("avx512bw") && has!("avx512bf16")
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

#[cfg(target_arch = "x86_64")]
pub(crate) mod avx512 {
    use std::arch::x86_64::*;

    /// Lanes of one vector: columns of `A` per `vdpbf16ps`.
    pub(crate) const LANES: usize = 16;
    /// Rows of `B` per block (one broadcast pair each).
    const NR: usize = 6;
    /// Vectors of columns per block: `MR_MAX * NR` accumulators, `MR_MAX` loads and a
    /// broadcast fit the 32 registers.
    const MR_MAX: usize = 4;

    /// `out[r][t] = sum_k a[k][t] . b[r][k]` for `t < n` and `r < rows`: `a` is `[k2, a_stride]`
    /// pairs (`a_stride >= n` rounded up to 16; the columns past `n` are read, never stored),
    /// `b` is `[rows, k2]` pairs, and columns `16 v..16 v + 16` of row `r` of `out` start
    /// `r * out_stride + v * out_vec` after `out` (`out_vec = 16`: rows in a row).
    /// Blocks of up to 64 columns by 6 rows.
    ///
    /// # Safety
    /// The CPU has AVX-512 F, BW and BF16; `a` holds `k2 * a_stride` pairs, and `out` may be
    /// written at `r * out_stride + (t / 16) * out_vec + t % 16` for every `r < rows`, `t < n`.
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    #[allow(clippy::too_many_arguments)]
    pub(crate) unsafe fn product(
        a: *const u32,
        a_stride: usize,
        n: usize,
        b: &[u32],
        k2: usize,
        rows: usize,
        out: *mut f32,
        out_stride: usize,
        out_vec: usize,
    ) {
        let t16 = n.next_multiple_of(LANES);
        let tail = n - (t16 - LANES);
        let last_mask: u16 = if tail == LANES { u16::MAX } else { (1u16 << tail) - 1 };
        for r0 in (0..rows).step_by(NR) {
            let nr = NR.min(rows - r0);
            for t0 in (0..t16).step_by(MR_MAX * LANES) {
                let mr = MR_MAX.min((t16 - t0) / LANES);
                let mask = if t0 + mr * LANES == t16 { last_mask } else { u16::MAX };
                let job = Block {
                    a: a.add(t0),
                    a_stride,
                    b: b.as_ptr().add(r0 * k2),
                    k2,
                    out: out.add(r0 * out_stride + t0 / LANES * out_vec),
                    out_stride,
                    out_vec,
                    mask,
                };
                dispatch(&job, mr, nr);
            }
        }
    }

    /// One block of the product: `mr` vectors of columns by `nr` rows.
    struct Block {
        a: *const u32,
        a_stride: usize,
        b: *const u32,
        k2: usize,
        out: *mut f32,
        out_stride: usize,
        out_vec: usize,
        /// The lanes of the last vector that are columns.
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

    /// `out[j][i] = sum_k a[k][i] . b[j][k]` for `MR` vectors of columns `i` and `NR` rows
    /// `j`, each term a pair's two products.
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
                let p = job.out.add(j * job.out_stride + i * job.out_vec);
                match i + 1 == MR {
                    true => _mm512_mask_storeu_ps(p, job.mask, *s),
                    false => _mm512_storeu_ps(p, *s),
                }
            }
        }
    }

    /// 16 pairs from two vectors of 16 values: pair `i` is `(lo[i], hi[i])` in bfloat16.
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    #[inline]
    pub(crate) unsafe fn interleaved(lo: __m512, hi: __m512) -> __m512i {
        // Word 2i of the result from word i of `lo`, word 2i + 1 from word i of `hi` (words
        // 16.. of `cvtne2ps_pbh`'s output).
        const IDX: [i16; 32] = {
            let mut idx = [0i16; 32];
            let mut i = 0;
            while i < 16 {
                idx[2 * i] = i as i16;
                idx[2 * i + 1] = 16 + i as i16;
                i += 1;
            }
            idx
        };
        let words: __m512i = std::mem::transmute(_mm512_cvtne2ps_pbh(hi, lo));
        _mm512_permutexvar_epi16(_mm512_loadu_si512(IDX.as_ptr().cast()), words)
    }

    /// 16 pairs from 32 consecutive values `v[0..16]`, `v[16..32]`: pair `i` is `(v[2i], v[2i +
    /// 1])`, the order the values already have.
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    #[inline]
    pub(crate) unsafe fn consecutive(first: __m512, second: __m512) -> __m512i {
        std::mem::transmute(_mm512_cvtne2ps_pbh(second, first))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pairs_hold_the_even_entry_low() {
        assert_eq!(pair(1.0, -2.0), 0x3f80 | (0xc000 << 16));
        // 1 + 2^-8 is a tie between 1 and 1 + 2^-7: to the even significand, 1.
        assert_eq!(pair(1.0 + 2f32.powi(-8), 0.0), 0x3f80);
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn both_packings_give_the_scalar_pairs() {
        if !has_bf16() {
            return;
        }
        let v: Vec<f32> = (0..48).map(|i| (i as f32 * 0.37).sin() * 3.0).collect();
        let mut got = [0u32; 16];
        // SAFETY: the CPU has AVX512-BF16; the loads read v[0..33] and the store 16 u32.
        unsafe {
            use std::arch::x86_64::*;
            let (a, b) = (_mm512_loadu_ps(v.as_ptr()), _mm512_loadu_ps(v.as_ptr().add(16)));
            _mm512_storeu_si512(got.as_mut_ptr().cast(), avx512::consecutive(a, b));
            let want: Vec<u32> = (0..16).map(|i| pair(v[2 * i], v[2 * i + 1])).collect();
            assert_eq!(&got[..], &want[..], "consecutive");
            let hi = _mm512_loadu_ps(v.as_ptr().add(1));
            _mm512_storeu_si512(got.as_mut_ptr().cast(), avx512::interleaved(a, hi));
            let want: Vec<u32> = (0..16).map(|i| pair(v[i], v[i + 1])).collect();
            assert_eq!(&got[..], &want[..], "interleaved");
        }
    }
}
