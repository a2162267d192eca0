//! `W [M, K] @ X [K, N]` on the host for a small `N`, reading `W` once, row-major, in place.
//!
//! A U-Net step at batch 1 multiplies every weight matrix by a few columns (`N` = the horizon,
//! 4 to 16): the product is bound by reading `W`. A general GEMM first copies a row-major `W`
//! into its packed layout, which doubles that traffic. Here a block of `R` rows of `W` is
//! streamed once, each `W[r, k]` broadcast against the row `X[k, 0..N]`, into `R x N`
//! accumulators (`R N` = 64 lanes), the row blocks split across threads.

use rayon::prelude::*;

/// Widest `N` [`skinny_matmul`] takes; wider products go to the general GEMM.
pub const MAX_SKINNY_N: usize = 32;

/// `out [M, N] = w [M, K] @ x [K, N]`, all row-major; `n <= MAX_SKINNY_N`.
///
/// # Panics
/// If a slice length disagrees with `m`, `k`, `n` or `n > MAX_SKINNY_N`.
pub fn skinny_matmul(w: &[f32], x: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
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
        4 => dispatch::<4, 16>(w, xs, k, &mut out),
        8 => dispatch::<8, 8>(w, xs, k, &mut out),
        16 => dispatch::<16, 4>(w, xs, k, &mut out),
        _ => dispatch::<32, 2>(w, xs, k, &mut out),
    }
    if width == n {
        out
    } else {
        out.chunks_exact(width).flat_map(|row| row[..n].iter().copied()).collect()
    }
}

/// A row block's product: `out [R, N] = w [R, K] @ x [K, N]`.
type Block = unsafe fn(&[f32], &[f32], usize, &mut [f32]);

/// Runs the widest vector instructions the CPU has.
fn dispatch<const N: usize, const R: usize>(w: &[f32], x: &[f32], k: usize, out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("fma") {
            // SAFETY: the features these functions are compiled for were detected above.
            return unsafe {
                rows::<N, R>(w, x, k, out, block_avx512::<N, R>, block_avx512::<N, 1>)
            };
        }
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            // SAFETY: as above.
            return unsafe { rows::<N, R>(w, x, k, out, block_avx2::<N, R>, block_avx2::<N, 1>) };
        }
    }
    // SAFETY: the portable block needs no CPU feature.
    unsafe { rows::<N, R>(w, x, k, out, block_portable::<N, R>, block_portable::<N, 1>) }
}

/// Every block of `R` rows in parallel with `full`, the last rows one at a time with `single`.
///
/// # Safety
/// The CPU must have the features `full` and `single` are compiled for.
unsafe fn rows<const N: usize, const R: usize>(
    w: &[f32],
    x: &[f32],
    k: usize,
    out: &mut [f32],
    full: Block,
    single: Block,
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
unsafe fn block_avx512<const N: usize, const R: usize>(
    w: &[f32],
    x: &[f32],
    k: usize,
    out: &mut [f32],
) {
    block::<N, R, true>(w, x, k, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn block_avx2<const N: usize, const R: usize>(
    w: &[f32],
    x: &[f32],
    k: usize,
    out: &mut [f32],
) {
    block::<N, R, true>(w, x, k, out)
}

unsafe fn block_portable<const N: usize, const R: usize>(
    w: &[f32],
    x: &[f32],
    k: usize,
    out: &mut [f32],
) {
    block::<N, R, false>(w, x, k, out)
}

/// `out [R, N] = w [R, K] @ x [K, N]` with the `R x N` sums in registers; fused multiply-adds
/// only where the CPU has them (elsewhere `mul_add` is a slow library call).
#[inline(always)]
fn block<const N: usize, const R: usize, const FMA: bool>(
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
            let wr = rows[r][j];
            for (a, &v) in acc[r].iter_mut().zip(xj) {
                *a = if FMA { wr.mul_add(v, *a) } else { *a + wr * v };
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
            rows::<8, 8>(&w, &x, k, &mut portable, block_portable::<8, 8>, block_portable::<8, 1>)
        };
        assert_eq!(portable, skinny_matmul(&w, &x, m, k, 8));
    }

    #[test]
    #[should_panic(expected = "outside 1..=32")]
    fn refuses_wide_products() {
        skinny_matmul(&[0.0; 33], &[0.0; 33], 1, 1, 33);
    }
}
