//! `W [M, K] @ X [K, N]` on the host for a small `N`, with `W` packed once into row panels.
//!
//! A U-Net step at batch 1 multiplies every weight matrix by a few columns (`N` = the horizon
//! at that level, 16, 8 or 4), and an encoder's head whose kernel covers its input by the
//! batch: each weight is used `N` times per call and the product should be bound by reading
//! `W`. Read row-major, a block of rows is as many memory streams, `K` floats
//! apart; at the U-Net's widths (`K` = 2048 x 5 floats = 40 KiB) those rows fall in one L1
//! set and evict each other. [`SkinnyWeights`] stores `W` as panels of [`PANEL`] rows, each
//! panel `K` groups of [`PANEL`] values (`packed[(p K + j) P + l] = W[p P + l, j]`, rows past
//! `M` zero): the product reads one sequential stream, a vector of a panel's weights at a time,
//! multiplied by `N` broadcast values of `X` into `P x N` sums held in registers. Panels are
//! split across threads.
//!
//! In bfloat16 ([`HostWeights::Bf16`]) the stream is half the bytes: each group of weights is
//! widened to f32 (exact: a bfloat16 is the top half of an f32) before its products, which
//! stay f32.

use burn::tensor::bf16;
use rayon::prelude::*;

use super::HostWeights;

/// Widest `N` the packed product takes; wider products go to the general GEMM.
pub const MAX_SKINNY_N: usize = 32;

/// Rows per panel: one 8-lane vector of f32.
pub const PANEL: usize = 8;

/// Columns of `X` per pass over a panel (as many sums as the registers hold).
const COLUMNS: usize = 8;

/// `W [M, K]` packed into row panels (see the module docs).
#[derive(Debug)]
pub struct SkinnyWeights {
    m: usize,
    k: usize,
    data: Packed,
}

#[derive(Debug)]
enum Packed {
    F32(Vec<f32>),
    Bf16(Vec<u16>),
}

impl SkinnyWeights {
    /// Packs the row-major `w [m, k]`, rounded to the nearest bfloat16 (ties to even) for
    /// [`HostWeights::Bf16`].
    ///
    /// # Panics
    /// If `w.len() != m * k`.
    pub fn pack(w: &[f32], m: usize, k: usize, precision: HostWeights) -> Self {
        assert_eq!(w.len(), m * k, "SkinnyWeights: w has {} values, not {m} x {k}", w.len());
        let panels = m.div_ceil(PANEL);
        let mut packed = vec![0f32; panels * k * PANEL];
        // Blocks of 64 columns, so the part of the panel being written stays in L1.
        const BLOCK: usize = 64;
        packed.par_chunks_mut(k * PANEL).enumerate().for_each(|(p, panel)| {
            let rows = PANEL.min(m - p * PANEL);
            for j0 in (0..k).step_by(BLOCK) {
                let j1 = (j0 + BLOCK).min(k);
                let dst = &mut panel[j0 * PANEL..j1 * PANEL];
                for l in 0..rows {
                    let row = &w[(p * PANEL + l) * k + j0..(p * PANEL + l) * k + j1];
                    for (d, &v) in dst.chunks_exact_mut(PANEL).zip(row) {
                        d[l] = v;
                    }
                }
            }
        });
        let data = match precision {
            HostWeights::F32 => Packed::F32(packed),
            HostWeights::Bf16 => Packed::Bf16(to_bf16_bits(&packed)),
        };
        Self { m, k, data }
    }

    /// Rows `M`.
    pub fn rows(&self) -> usize {
        self.m
    }

    /// `W @ x`: `x [K, n]` row-major to `[M, n]` row-major, `n <= MAX_SKINNY_N`.
    ///
    /// # Panics
    /// If `x.len() != K n` or `n` is outside `1..=MAX_SKINNY_N`.
    pub fn matmul(&self, x: &[f32], n: usize) -> Vec<f32> {
        assert!(
            (1..=MAX_SKINNY_N).contains(&n),
            "skinny product: n = {n} outside 1..={MAX_SKINNY_N}"
        );
        assert_eq!(
            x.len(),
            self.k * n,
            "skinny product: x has {} values, not {} x {n}",
            x.len(),
            self.k
        );
        match &self.data {
            Packed::F32(w) => self.panels(w, x, n),
            Packed::Bf16(w) => self.panels(w, x, n),
        }
    }

    fn panels<T: Weight>(&self, w: &[T], x: &[f32], n: usize) -> Vec<f32> {
        let k = self.k;
        let mut out = vec![0f32; self.m.div_ceil(PANEL) * PANEL * n];
        out.par_chunks_mut(PANEL * n).zip(w.par_chunks(k * PANEL)).for_each(|(o, panel)| {
            let mut c0 = 0;
            while c0 < n {
                let width = COLUMNS.min(n - c0);
                let sums = run(panel, x, n, c0, width);
                for (l, row) in o.chunks_exact_mut(n).enumerate() {
                    for c in 0..width {
                        row[c0 + c] = sums[c][l];
                    }
                }
                c0 += width;
            }
        });
        out.truncate(self.m * n);
        out
    }
}

/// Each value rounded to the nearest bfloat16 (ties to even), as its bits.
pub fn to_bf16_bits(values: &[f32]) -> Vec<u16> {
    values.iter().map(|&v| bf16::from_f32(v).to_bits()).collect()
}

/// A packed weight: f32, or bfloat16 bits.
trait Weight: Copy + Sync + Send {
    fn widen(self) -> f32;
}

impl Weight for f32 {
    #[inline(always)]
    fn widen(self) -> f32 {
        self
    }
}

impl Weight for u16 {
    #[inline(always)]
    fn widen(self) -> f32 {
        f32::from_bits(u32::from(self) << 16)
    }
}

/// Sums of one panel for columns `c0 .. c0 + width` of `x [K, n]`, `sums[c][l]` for row `l`.
type Sums = [[f32; PANEL]; COLUMNS];

/// [`panel`] for `width` columns, on the widest vector instructions the CPU has.
fn run<T: Weight>(panel: &[T], x: &[f32], n: usize, c0: usize, width: usize) -> Sums {
    macro_rules! widths {
        ($f:ident) => {
            match width {
                1 => $f::<T, 1>(panel, x, n, c0),
                2 => $f::<T, 2>(panel, x, n, c0),
                3 => $f::<T, 3>(panel, x, n, c0),
                4 => $f::<T, 4>(panel, x, n, c0),
                5 => $f::<T, 5>(panel, x, n, c0),
                6 => $f::<T, 6>(panel, x, n, c0),
                7 => $f::<T, 7>(panel, x, n, c0),
                _ => $f::<T, 8>(panel, x, n, c0),
            }
        };
    }
    #[cfg(target_arch = "x86_64")]
    if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
        // SAFETY: the features `panel_avx2` is compiled for were detected above.
        return unsafe { widths!(panel_avx2) };
    }
    widths!(panel_portable)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn panel_avx2<T: Weight, const C: usize>(w: &[T], x: &[f32], n: usize, c0: usize) -> Sums {
    panel::<T, C, true>(w, x, n, c0)
}

fn panel_portable<T: Weight, const C: usize>(w: &[T], x: &[f32], n: usize, c0: usize) -> Sums {
    panel::<T, C, false>(w, x, n, c0)
}

/// `sums[c][l] = sum_j W[l, j] x[j, c0 + c]` over one panel: per `j` one vector of the panel's
/// weights times `C` broadcast values of `x`; fused multiply-adds only where the CPU has them
/// (elsewhere `mul_add` is a slow library call). Under four columns, `4 / C` neighbouring `j`
/// go to separate sums, added at the end, so that at least four multiply-adds are in flight
/// (one column alone would wait on each one's latency).
#[inline(always)]
fn panel<T: Weight, const C: usize, const FMA: bool>(
    w: &[T],
    x: &[f32],
    n: usize,
    c0: usize,
) -> Sums {
    let splits = (4 / C).max(1);
    let mut acc = [[[0f32; PANEL]; C]; 4];
    let (ws, xs) = (w.chunks_exact(PANEL * splits), x.chunks_exact(n * splits));
    let (w_rest, x_rest) = (ws.remainder(), xs.remainder());
    for (wj, xj) in ws.zip(xs) {
        for (u, a) in acc.iter_mut().enumerate().take(splits) {
            step::<T, C, FMA>(a, &wj[u * PANEL..], &xj[u * n + c0..]);
        }
    }
    for (wj, xj) in w_rest.chunks_exact(PANEL).zip(x_rest.chunks_exact(n)) {
        step::<T, C, FMA>(&mut acc[0], wj, &xj[c0..]);
    }
    let mut sums = [[0f32; PANEL]; COLUMNS];
    for a in &acc[..splits] {
        for (s, p) in sums.iter_mut().zip(a) {
            for (v, q) in s.iter_mut().zip(p) {
                *v += q;
            }
        }
    }
    sums
}

/// One `j` of [`panel`]: `acc[c] += W[., j] x[j, c]` for the `C` columns that `xj` starts at.
#[inline(always)]
fn step<T: Weight, const C: usize, const FMA: bool>(
    acc: &mut [[f32; PANEL]; C],
    wj: &[T],
    xj: &[f32],
) {
    let wv: [f32; PANEL] = std::array::from_fn(|l| wj[l].widen());
    let xs: &[f32; C] = xj[..C].try_into().expect("C columns");
    for (a, &xv) in acc.iter_mut().zip(xs) {
        for (s, &wl) in a.iter_mut().zip(&wv) {
            *s = if FMA { wl.mul_add(xv, *s) } else { *s + wl * xv };
        }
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

    fn value(i: usize, s: usize) -> f32 {
        ((i * s) % 1013) as f32 / 1013.0 - 0.5
    }

    // Ragged panels (m not a multiple of 8) and column passes (n up to 32, not a multiple of 8).
    const SHAPES: [(usize, usize, usize); 7] =
        [(1, 1, 1), (7, 5, 3), (37, 40, 4), (19, 33, 8), (70, 64, 13), (5, 9, 32), (16, 3, 16)];

    #[test]
    fn matches_the_definition_for_every_width_and_ragged_panels() {
        for &(m, k, n) in &SHAPES {
            let w: Vec<f32> = (0..m * k).map(|i| value(i, 7919)).collect();
            let x: Vec<f32> = (0..k * n).map(|i| value(i, 104_729)).collect();
            let packed = SkinnyWeights::pack(&w, m, k, HostWeights::F32);
            assert_eq!(packed.rows(), m);
            let got = packed.matmul(&x, n);
            let want = reference(&w, &x, m, k, n);
            assert_eq!(got.len(), m * n);
            for (i, (g, e)) in got.iter().zip(&want).enumerate() {
                assert!((g - e).abs() <= 1e-5 * (1.0 + e.abs()), "{m}x{k}x{n} [{i}]: {g} vs {e}");
            }
        }
    }

    #[test]
    fn the_portable_panel_matches_the_vectorised_one() {
        let (k, n) = (17, 8);
        let w: Vec<f32> = (0..PANEL * k).map(|i| (i % 13) as f32 - 6.0).collect();
        let x: Vec<f32> = (0..k * n).map(|i| (i % 7) as f32 * 0.5).collect();
        let portable = panel_portable::<f32, 8>(&w, &x, n, 0);
        assert_eq!(portable, run(&w, &x, n, 0, 8));
    }

    #[test]
    fn bf16_weights_give_the_product_of_the_rounded_weights() {
        for &(m, k, n) in &SHAPES {
            let w: Vec<f32> = (0..m * k).map(|i| value(i, 7919)).collect();
            let x: Vec<f32> = (0..k * n).map(|i| value(i, 104_729)).collect();
            let rounded: Vec<f32> =
                to_bf16_bits(&w).iter().map(|&b| bf16::from_bits(b).to_f32()).collect();
            for (r, v) in rounded.iter().zip(&w) {
                // bfloat16 keeps 8 significant bits: half a unit in the last place is at most
                // 2^-8 of the value.
                assert!((r - v).abs() <= v.abs() / 256.0, "{v} rounded to {r}");
            }
            let got = SkinnyWeights::pack(&w, m, k, HostWeights::Bf16).matmul(&x, n);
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
        SkinnyWeights::pack(&[0.0; 33], 1, 33, HostWeights::F32).matmul(&[0.0; 33 * 33], 33);
    }
}
