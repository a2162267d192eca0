//! `W [M, K] @ X [K, N]` on the host for a small `N`, reading `W` once, row-major, in place.
//!
//! A U-Net step at batch 1 multiplies every weight matrix by a few columns (`N` = the horizon,
//! 4 to 16): the product is bound by reading `W`. A general GEMM first copies a row-major `W`
//! into its packed layout, which doubles that traffic. Here a block of `R` rows of `W` is
//! streamed once, each `W[r, k]` broadcast against the row `X[k, 0..N]`, into `R x N`
//! accumulators (`R N` = 64 lanes), the row blocks split across threads.
//!
//! [`skinny_matmul_bf16`] reads `W` in bfloat16 (half the bytes): a tile of each row is widened
//! to f32 (exact: a bfloat16 is the top half of an f32) before its products, which stay f32.

use burn::tensor::bf16;
use rayon::prelude::*;

/// Widest `N` [`skinny_matmul`] takes; wider products go to the general GEMM.
pub const MAX_SKINNY_N: usize = 32;

/// `out [M, N] = w [M, K] @ x [K, N]`, all row-major; `n <= MAX_SKINNY_N`.
///
/// # Panics
/// If a slice length disagrees with `m`, `k`, `n` or `n > MAX_SKINNY_N`.
pub fn skinny_matmul(w: &[f32], x: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
    skinny(w, x, m, k, n)
}

/// [`skinny_matmul`] with `W` in bfloat16: `w[i]` holds the bits of the i-th weight (see
/// [`to_bf16_bits`]); `X` and the sums are f32.
///
/// # Panics
/// As [`skinny_matmul`].
pub fn skinny_matmul_bf16(w: &[u16], x: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
    skinny(w, x, m, k, n)
}

/// Each value rounded to the nearest bfloat16 (ties to even), as its bits.
pub fn to_bf16_bits(values: &[f32]) -> Vec<u16> {
    values.iter().map(|&v| bf16::from_f32(v).to_bits()).collect()
}

fn skinny<T: HostWeight>(w: &[T], x: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
    assert!((1..=MAX_SKINNY_N).contains(&n), "skinny_matmul: n = {n} outside 1..={MAX_SKINNY_N}");
    assert_eq!(w.len(), m * k, "skinny_matmul: w has {} values, not {m} x {k}", w.len());
    assert_eq!(x.len(), k * n, "skinny_matmul: x has {} values, not {k} x {n}", x.len());
    // Pad the columns to the kernel's width (4, 8, 16 or 32).
    let width = n.next_power_of_two().max(4);
    let padded;
    let xs = if width == n {
        x
    } else {
        let mut p = vec![0f32; k * width];
        for (dst, src) in p.chunks_exact_mut(width).zip(x.chunks_exact(n)) {
            dst[..n].copy_from_slice(src);
        }
        padded = p;
        &padded
    };
    let mut out = vec![0f32; m * width];
    match width {
        4 => dispatch::<T, 4, 16>(w, xs, k, &mut out),
        8 => dispatch::<T, 8, 8>(w, xs, k, &mut out),
        16 => dispatch::<T, 16, 4>(w, xs, k, &mut out),
        _ => dispatch::<T, 32, 2>(w, xs, k, &mut out),
    }
    if width == n {
        out
    } else {
        out.chunks_exact(width).flat_map(|row| row[..n].iter().copied()).collect()
    }
}

/// A row block's product: `out [R, N] = w [R, K] @ x [K, N]`.
type Block<T> = unsafe fn(&[T], &[f32], usize, &mut [f32]);

/// Runs the widest vector instructions the CPU has.
fn dispatch<T: HostWeight, const N: usize, const R: usize>(
    w: &[T],
    x: &[f32],
    k: usize,
    out: &mut [f32],
) {
    #[cfg(target_arch = "x86_64")]
    {
        if is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("fma") {
            // SAFETY: the features these functions are compiled for were detected above.
            return unsafe {
                rows::<T, N, R>(w, x, k, out, block_avx512::<T, N, R>, block_avx512::<T, N, 1>)
            };
        }
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            // SAFETY: as above.
            return unsafe {
                rows::<T, N, R>(w, x, k, out, block_avx2::<T, N, R>, block_avx2::<T, N, 1>)
            };
        }
    }
    // SAFETY: the portable block needs no CPU feature.
    unsafe { rows::<T, N, R>(w, x, k, out, block_portable::<T, N, R>, block_portable::<T, N, 1>) }
}

/// Every block of `R` rows in parallel with `full`, the last rows one at a time with `single`.
///
/// # Safety
/// The CPU must have the features `full` and `single` are compiled for.
unsafe fn rows<T: HostWeight, const N: usize, const R: usize>(
    w: &[T],
    x: &[f32],
    k: usize,
    out: &mut [f32],
    full: Block<T>,
    single: Block<T>,
) {
    let m = out.len() / N;
    let whole = m / R * R;
    let (head, tail) = out.split_at_mut(whole * N);
    head.par_chunks_mut(R * N).enumerate().for_each(|(b, o)| {
        // SAFETY: the caller's guarantee.
        unsafe { full(&w[b * R * k..(b + 1) * R * k], x, k, o) }
    });
    for (i, o) in tail.chunks_exact_mut(N).enumerate() {
        let r = whole + i;
        // SAFETY: the caller's guarantee.
        unsafe { single(&w[r * k..(r + 1) * k], x, k, o) }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
unsafe fn block_avx512<T: HostWeight, const N: usize, const R: usize>(
    w: &[T],
    x: &[f32],
    k: usize,
    out: &mut [f32],
) {
    T::block::<N, R, true>(w, x, k, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn block_avx2<T: HostWeight, const N: usize, const R: usize>(
    w: &[T],
    x: &[f32],
    k: usize,
    out: &mut [f32],
) {
    T::block::<N, R, true>(w, x, k, out)
}

unsafe fn block_portable<T: HostWeight, const N: usize, const R: usize>(
    w: &[T],
    x: &[f32],
    k: usize,
    out: &mut [f32],
) {
    T::block::<N, R, false>(w, x, k, out)
}

/// A weight type the row blocks read: f32, or bfloat16 bits.
trait HostWeight: Copy + Sync {
    /// `out [R, N] = w [R, K] @ x [K, N]` with the `R x N` sums in registers; fused
    /// multiply-adds only where the CPU has them (elsewhere `mul_add` is a slow library call).
    fn block<const N: usize, const R: usize, const FMA: bool>(
        w: &[Self],
        x: &[f32],
        k: usize,
        out: &mut [f32],
    );
}

impl HostWeight for f32 {
    #[inline(always)]
    fn block<const N: usize, const R: usize, const FMA: bool>(
        w: &[f32],
        x: &[f32],
        k: usize,
        out: &mut [f32],
    ) {
        block_f32::<N, R, FMA>(w, x, k, out)
    }
}

impl HostWeight for u16 {
    #[inline(always)]
    fn block<const N: usize, const R: usize, const FMA: bool>(
        w: &[u16],
        x: &[f32],
        k: usize,
        out: &mut [f32],
    ) {
        block_bf16::<N, R, FMA>(w, x, k, out)
    }
}

#[inline(always)]
fn fma<const N: usize, const FMA: bool>(acc: &mut [f32; N], w: f32, x: &[f32; N]) {
    for (a, &v) in acc.iter_mut().zip(x) {
        *a = if FMA { w.mul_add(v, *a) } else { *a + w * v };
    }
}

#[inline(always)]
fn block_f32<const N: usize, const R: usize, const FMA: bool>(
    w: &[f32],
    x: &[f32],
    k: usize,
    out: &mut [f32],
) {
    let mut acc = [[0f32; N]; R];
    let rows: [&[f32]; R] = std::array::from_fn(|r| &w[r * k..(r + 1) * k]);
    for (j, xj) in x.chunks_exact(N).enumerate().take(k) {
        let xj: &[f32; N] = xj.try_into().expect("chunks of N");
        for r in 0..R {
            fma::<N, FMA>(&mut acc[r], rows[r][j], xj);
        }
    }
    for (o, a) in out.chunks_exact_mut(N).zip(&acc) {
        o.copy_from_slice(a);
    }
}

/// [`block_f32`] on bfloat16 weights: `TILE` columns of each of the `R` rows are widened to f32
/// together (vector shifts), then multiplied as f32 weights are.
#[inline(always)]
fn block_bf16<const N: usize, const R: usize, const FMA: bool>(
    w: &[u16],
    x: &[f32],
    k: usize,
    out: &mut [f32],
) {
    const TILE: usize = 32;
    let mut acc = [[0f32; N]; R];
    let rows: [&[u16]; R] = std::array::from_fn(|r| &w[r * k..(r + 1) * k]);
    let mut tile = [[0f32; TILE]; R];
    for (j0, xs) in (0..k).step_by(TILE).zip(x.chunks(TILE * N)) {
        let len = TILE.min(k - j0);
        for r in 0..R {
            for (t, &b) in tile[r][..len].iter_mut().zip(&rows[r][j0..j0 + len]) {
                *t = f32::from_bits(u32::from(b) << 16);
            }
        }
        for (t, xj) in xs.chunks_exact(N).enumerate().take(len) {
            let xj: &[f32; N] = xj.try_into().expect("chunks of N");
            for r in 0..R {
                fma::<N, FMA>(&mut acc[r], tile[r][t], xj);
            }
        }
    }
    for (o, a) in out.chunks_exact_mut(N).zip(&acc) {
        o.copy_from_slice(a);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reference(w: &[f32], x: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
        let mut y = vec![0f64; m * n];
        for i in 0..m {
            for j in 0..k {
                for c in 0..n {
                    y[i * n + c] += f64::from(w[i * k + j]) * f64::from(x[j * n + c]);
                }
            }
        }
        y.into_iter().map(|v| v as f32).collect()
    }

    #[test]
    fn matches_the_definition_for_every_width_and_ragged_rows() {
        let value = |i: usize, s: usize| ((i * s) % 1013) as f32 / 1013.0 - 0.5;
        for &(m, k, n) in
            &[(1, 1, 1), (7, 5, 3), (37, 40, 4), (19, 33, 8), (70, 64, 13), (5, 9, 32)]
        {
            let w: Vec<f32> = (0..m * k).map(|i| value(i, 7919)).collect();
            let x: Vec<f32> = (0..k * n).map(|i| value(i, 104_729)).collect();
            let got = skinny_matmul(&w, &x, m, k, n);
            let want = reference(&w, &x, m, k, n);
            assert_eq!(got.len(), m * n);
            for (i, (g, e)) in got.iter().zip(&want).enumerate() {
                assert!((g - e).abs() <= 1e-5 * (1.0 + e.abs()), "{m}x{k}x{n} [{i}]: {g} vs {e}");
            }
        }
    }

    #[test]
    fn the_portable_block_matches_the_vectorised_one() {
        let (m, k) = (21, 17);
        let w: Vec<f32> = (0..m * k).map(|i| (i % 13) as f32 - 6.0).collect();
        let x: Vec<f32> = (0..k * 8).map(|i| (i % 7) as f32 * 0.5).collect();
        let mut portable = vec![0f32; m * 8];
        // SAFETY: the portable block needs no CPU feature.
        unsafe {
            rows::<f32, 8, 8>(
                &w,
                &x,
                k,
                &mut portable,
                block_portable::<f32, 8, 8>,
                block_portable::<f32, 8, 1>,
            )
        };
        assert_eq!(portable, skinny_matmul(&w, &x, m, k, 8));
    }

    #[test]
    fn bf16_weights_give_the_product_of_the_rounded_weights() {
        let value = |i: usize, s: usize| ((i * s) % 1013) as f32 / 1013.0 - 0.5;
        // k spans whole tiles, a ragged tile and fewer columns than a tile.
        for &(m, k, n) in
            &[(1, 1, 1), (7, 5, 3), (37, 70, 4), (19, 64, 8), (70, 33, 16), (5, 9, 32)]
        {
            let w: Vec<f32> = (0..m * k).map(|i| value(i, 7919)).collect();
            let x: Vec<f32> = (0..k * n).map(|i| value(i, 104_729)).collect();
            let bits = to_bf16_bits(&w);
            let rounded: Vec<f32> = bits.iter().map(|&b| bf16::from_bits(b).to_f32()).collect();
            for (r, v) in rounded.iter().zip(&w) {
                // bfloat16 keeps 8 significant bits: half a unit in the last place is at most
                // 2^-8 of the value.
                assert!((r - v).abs() <= v.abs() / 256.0, "{v} rounded to {r}");
            }
            let got = skinny_matmul_bf16(&bits, &x, m, k, n);
            let want = reference(&rounded, &x, m, k, n);
            for (i, (g, e)) in got.iter().zip(&want).enumerate() {
                assert!((g - e).abs() <= 1e-5 * (1.0 + e.abs()), "{m}x{k}x{n} [{i}]: {g} vs {e}");
            }
        }
    }

    #[test]
    fn bf16_rounding_is_to_nearest_even() {
        // 1 + 2^-8 lies halfway between 1 and 1 + 2^-7: ties go to the even significand (1).
        let bits = to_bf16_bits(&[1.0, 1.0 + 2f32.powi(-8), 1.0 + 3.0 * 2f32.powi(-8), -2.5]);
        let back: Vec<f32> = bits.iter().map(|&b| f32::from_bits(u32::from(b) << 16)).collect();
        assert_eq!(back, [1.0, 1.0, 1.0 + 2f32.powi(-6), -2.5]);
    }

    #[test]
    #[should_panic(expected = "outside 1..=32")]
    fn refuses_wide_products() {
        skinny_matmul(&[0.0; 33], &[0.0; 33], 1, 1, 33);
    }
}
