//! 3x3 stride-1 convolution by Winograd's minimal filtering F(m x m, 3x3) (Lavin and Gray,
//! 2016), with output tiles of side m = 2 or 4 ([`Tiling`]).
//!
//! Each m x m block of outputs is `Y = A^T [(G g G^T) . (B^T d B)] A` for its (m + 2)^2 input
//! tile `d` and each 3x3 filter `g`: per tile and channel pair 16 multiplications for 4 outputs
//! (F(2x2, 3x3)) or 36 for 16 (F(4x4, 3x3)), instead of 9 per output. Summed over the input
//! channels the middle product is, for each tile position `e`, one matrix product `M_e [tiles,
//! C_out] = V_e [tiles, C_in] x U_e [C_in, C_out]`: 4/9 (F(2x2, 3x3)) or 1/4 (F(4x4, 3x3)) of
//! the im2col product's multiplies, plus the transforms of the input tiles, the filters and
//! the output tiles. In f32 the error of F(2x2, 3x3) against an f64 sum is within three times
//! that of burn's direct convolution, that of F(4x4, 3x3) within 1e-5 of the largest output
//! up to 128 input channels (tested). [`Tiling::for_output`] picks F(4x4, 3x3) for outputs of
//! at least 16 px a side whose tiles waste little at the edges.
//!
//! [`applies`] picks the layers: 3x3, stride and dilation 1, one group, the same padding (at
//! most 2) on every side, and at least [`CHANNELS_FROM`] input and output channels. Below that,
//! and for the other layers, the im2col path is as fast or faster. [`conv2d_weight_grad`] is
//! the filter gradient of the same layers by the F(2x2, 3x3) transforms ([`grad_applies`] picks
//! them). [`Filters::bf16`] (bfloat16 products in F(2x2, 3x3) tiles, on a CPU with
//! AVX512-BF16) takes a path of its own (module `paired`): transforms written for 16-lane
//! vectors that hand the paired bfloat16 products their operands and read their results
//! without an f32 copy in between.

use burn::tensor::ops::ConvOptions;
use rayon::prelude::*;
use std::ops::Range;

use super::bf16_pairs::{has_bf16, rounded};
use super::scratch::Scratch;
use super::Shared;

#[cfg(target_arch = "x86_64")]
mod paired;
mod weight_grad;
pub use weight_grad::{conv2d_weight_grad, grad_applies};

/// Input and output channels from which the products outweigh the transforms (below it, the
/// CPU preset's 32-channel layer at batch 16 took 1.7x im2col's time in the `conv_kernels`
/// bench).
pub const CHANNELS_FROM: usize = 64;

/// Output tile side of F(2x2, 3x3), the filtering of the bfloat16 paths and of the filter
/// gradient.
const M: usize = 2;
/// Its input tile side, `M + 2`.
const N: usize = 4;
/// Its tile positions.
const E: usize = N * N;
/// Tiles transformed together, one per SIMD lane.
const L: usize = 8;

/// The transforms of Winograd's F(M x M, 3x3) on `N x N` input tiles (`N = M + 2`), on one
/// column of values: `B^T d` (input tiles), `G g` (filters) and `A^T m` (output tiles). Written
/// out, so that no multiply by a constant zero or one is left, and the sums that several rows
/// share are taken once.
trait Minimal<const M: usize, const N: usize> {
    fn input(d: [f32; N]) -> [f32; N];
    fn filter(g: [f32; 3]) -> [f32; N];
    fn output(m: [f32; N]) -> [f32; M];
}

/// F(2x2, 3x3), interpolation points 0, 1, -1 and infinity.
struct F2;

impl Minimal<2, 4> for F2 {
    #[inline(always)]
    fn input([d0, d1, d2, d3]: [f32; 4]) -> [f32; 4] {
        [d0 - d2, d1 + d2, d2 - d1, d1 - d3]
    }

    #[inline(always)]
    fn filter([g0, g1, g2]: [f32; 3]) -> [f32; 4] {
        [g0, 0.5 * (g0 + g1 + g2), 0.5 * (g0 - g1 + g2), g2]
    }

    #[inline(always)]
    fn output([m0, m1, m2, m3]: [f32; 4]) -> [f32; 2] {
        [m0 + m1 + m2, m1 - m2 - m3]
    }
}

/// F(4x4, 3x3), interpolation points 0, 1, -1, 2, -2 and infinity:
/// `B^T = [[4, 0, -5, 0, 1, 0], [0, -4, -4, 1, 1, 0], [0, 4, -4, -1, 1, 0], [0, -2, -1, 2, 1,
/// 0], [0, 2, -1, -2, 1, 0], [0, 4, 0, -5, 0, 1]]`, `G = [[1/4, 0, 0], [-1/6, -1/6, -1/6],
/// [-1/6, 1/6, -1/6], [1/24, 1/12, 1/6], [1/24, -1/12, 1/6], [0, 0, 1]]`, `A^T = [[1, 1, 1, 1,
/// 1, 0], [0, 1, -1, 2, -2, 0], [0, 1, 1, 4, 4, 0], [0, 1, -1, 8, -8, 1]]`.
struct F4;

impl Minimal<4, 6> for F4 {
    #[inline(always)]
    fn input([d0, d1, d2, d3, d4, d5]: [f32; 6]) -> [f32; 6] {
        let (a, b) = (d4 - 4.0 * d2, d3 - 4.0 * d1);
        let (c, e) = (d4 - d2, d3 - d1);
        [4.0 * (d0 - d2) + c, a + b, a - b, c + 2.0 * e, c - 2.0 * e, (d5 - d3) - 4.0 * e]
    }

    #[inline(always)]
    fn filter([g0, g1, g2]: [f32; 3]) -> [f32; 6] {
        const SIXTH: f32 = 1.0 / 6.0;
        let (s, q) = (g0 + g2, 0.25 * g0 + g2);
        [
            0.25 * g0,
            -SIXTH * (s + g1),
            -SIXTH * (s - g1),
            SIXTH * (q + 0.5 * g1),
            SIXTH * (q - 0.5 * g1),
            g2,
        ]
    }

    #[inline(always)]
    fn output([m0, m1, m2, m3, m4, m5]: [f32; 6]) -> [f32; 4] {
        let (s12, d12, s34, d34) = (m1 + m2, m1 - m2, m3 + m4, m3 - m4);
        [m0 + s12 + s34, d12 + 2.0 * d34, s12 + 4.0 * s34, d12 + 8.0 * d34 + m5]
    }
}

/// `y = a x a^T` on `L` lanes, for `x [K, K]` and the transform `a [R, K]` of one column, `f`:
/// `f` down each column of `x`, then along each row of the result.
#[inline(always)]
fn both_sides<const R: usize, const K: usize>(
    f: impl Fn([f32; K]) -> [f32; R],
    x: &[[[f32; L]; K]; K],
) -> [[[f32; L]; R]; R] {
    let mut t = [[[0f32; L]; K]; R];
    for j in 0..K {
        for l in 0..L {
            let column = f(std::array::from_fn(|k| x[k][j][l]));
            for (ti, v) in t.iter_mut().zip(column) {
                ti[j][l] = v;
            }
        }
    }
    let mut y = [[[0f32; L]; R]; R];
    for (yi, ti) in y.iter_mut().zip(&t) {
        for l in 0..L {
            let row = f(std::array::from_fn(|k| ti[k][l]));
            for (yij, v) in yi.iter_mut().zip(row) {
                yij[l] = v;
            }
        }
    }
    y
}

/// Floats the transformed inputs and outputs of one chunk of tile rows may hold (4 MiB).
const BUDGET: usize = 1 << 20;

/// Whether [`conv2d`] computes this convolution (see the module docs).
pub fn applies(x: [usize; 4], w: [usize; 4], options: &ConvOptions<2>) -> bool {
    let [_, c_in, h, wd] = x;
    let [c_out, per_group, kh, kw] = w;
    let p = options.padding[0].0;
    let same_padding = options.padding.iter().all(|&(a, b)| a == p && b == p);
    (kh, kw) == (3, 3)
        && options.stride == [1, 1]
        && options.dilation == [1, 1]
        && options.groups == 1
        && per_group == c_in
        && same_padding
        && p <= 2
        && c_in >= CHANNELS_FROM
        && c_out >= CHANNELS_FROM
        && h + 2 * p >= 3
        && wd + 2 * p >= 3
        && x[0] > 0
}

/// Whether the CPU has AVX2 (the transforms' 8 lanes as one vector).
#[cfg(target_arch = "x86_64")]
fn avx2() -> bool {
    std::arch::is_x86_feature_detected!("avx2")
}

/// The minimal filtering whose transforms a layer's f32 products take.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tiling {
    /// F(2x2, 3x3): 16 products per 2x2 outputs (4 per output).
    F2x2,
    /// F(4x4, 3x3): 36 products per 4x4 outputs (2.25 per output), with larger transforms
    /// and a rounding error several times that of F(2x2, 3x3).
    F4x4,
}

impl Tiling {
    /// The faster tiling for an `ho x wo` output: F(4x4, 3x3) where both sides are at least
    /// 16 px and its tiles, cropped edges included, do at most 2/3 of the multiplies of
    /// F(2x2, 3x3)'s. In the `conv_kernels` bench it took 19 px outputs at batch 8 from 2.5
    /// to 1.3 ms and 36 px ones at batch 1 from 2.5 to 1.6 ms, tied at 18 px (1.44 times fewer
    /// multiplies) and lost at 10 px and below (1.23 times fewer or less), where its larger
    /// transforms and filters outweigh the products it saves.
    pub fn for_output(ho: usize, wo: usize) -> Self {
        let multiplies = |m: usize| (m + 2) * (m + 2) * ho.div_ceil(m) * wo.div_ceil(m);
        match ho.min(wo) >= 16 && 3 * multiplies(4) <= 2 * multiplies(2) {
            true => Tiling::F4x4,
            false => Tiling::F2x2,
        }
    }

    /// The output tile side.
    pub fn side(self) -> usize {
        match self {
            Tiling::F2x2 => 2,
            Tiling::F4x4 => 4,
        }
    }
}

/// A layer's filters transformed once: `U [E, C_out, C_in]`, `U[e][o][c] = (G w[o][c] G^T)_e`
/// for the `E` tile positions of its [`Tiling`]. [`conv2d`] transforms them per call; a caller
/// whose filters stay fixed over many calls (an exported encoder at inference) keeps one and
/// calls [`conv2d_with`].
#[derive(Debug, Clone)]
pub struct Filters {
    u: Operands,
    tiling: Tiling,
    c_out: usize,
    c_in: usize,
}

/// The transformed filters as the products read them.
#[derive(Debug, Clone)]
enum Operands {
    F32(Vec<f32>),
    /// `[E, C_out, C_in / 2]` bfloat16 channel pairs, for the paired products on AVX512-BF16.
    Pairs(Vec<u32>),
    /// `[E, C_out, C_in]` values rounded to bfloat16, multiplied in f32 with the input tiles
    /// rounded alike: the paired products' reference.
    #[cfg(test)]
    Rounded(Vec<f32>),
}

impl Filters {
    /// Transforms `w [C_out, C_in, 3, 3]` (row-major) for f32 products by `tiling`.
    pub fn tiled(w: &[f32], w_shape: [usize; 4], tiling: Tiling) -> Self {
        let [c_out, c_in, kh, kw] = w_shape;
        assert_eq!((kh, kw), (3, 3), "Winograd filters are 3x3");
        assert_eq!(w.len(), c_out * c_in * 9, "filter values against their shape");
        let u = match tiling {
            Tiling::F2x2 => transform_filters::<2, 4, F2>(w, c_out, c_in),
            Tiling::F4x4 => transform_filters::<4, 6, F4>(w, c_out, c_in),
        };
        Self { u: Operands::F32(u), tiling, c_out, c_in }
    }

    /// `w [C_out, C_in, 3, 3]` transformed by F(2x2, 3x3) for bfloat16 products, on a CPU with
    /// AVX512-BF16 (`None` elsewhere): each transformed input and filter value rounded to 8
    /// significant bits, the sums in f32 (an error of a few 1e-3 of the largest output, against
    /// 1e-6 in f32), twice the multiply-adds per instruction and half the bytes of filters.
    /// Without those instructions the same rounding would multiply in f32, no faster than
    /// F(2x2, 3x3) and slower than the F(4x4, 3x3) tiles of wide layers.
    pub fn bf16(w: &[f32], w_shape: [usize; 4]) -> Option<Self> {
        #[cfg(target_arch = "x86_64")]
        if has_bf16() {
            let Self { u, c_out, c_in, tiling } = Self::tiled(w, w_shape, Tiling::F2x2);
            let Operands::F32(u) = u else { unreachable!("`tiled` gives f32 filters") };
            let u = Operands::Pairs(paired::filter_pairs(&u, c_out, c_in));
            return Some(Self { u, tiling, c_out, c_in });
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = (w, w_shape);
        None
    }

    /// `[C_out, C_in, 3, 3]`: the shape of the filters these were transformed from.
    pub fn shape(&self) -> [usize; 4] {
        [self.c_out, self.c_in, 3, 3]
    }
}

/// `U [N N, C_out, C_in]` for `w [C_out, C_in, 3, 3]`, one job per output channel.
fn transform_filters<const M: usize, const N: usize, T: Minimal<M, N>>(
    w: &[f32],
    c_out: usize,
    c_in: usize,
) -> Vec<f32> {
    let mut u = vec![0f32; N * N * c_in * c_out];
    let dst = Shared(u.as_mut_ptr());
    (0..c_out).into_par_iter().for_each(|o| {
        #[cfg(target_arch = "x86_64")]
        if avx2() {
            // SAFETY: the CPU has AVX2.
            return unsafe { filter_row_avx2::<M, N, T>(w, c_out, c_in, o, dst) };
        }
        filter_row::<M, N, T>(w, c_out, c_in, o, dst)
    });
    u
}

/// [`filter_row`] compiled for AVX2 (8-lane vectors).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn filter_row_avx2<const M: usize, const N: usize, T: Minimal<M, N>>(
    w: &[f32],
    c_out: usize,
    c_in: usize,
    o: usize,
    dst: Shared,
) {
    filter_row::<M, N, T>(w, c_out, c_in, o, dst)
}

/// Output channel `o` of [`transform_filters`]: row `o` of every `U_e`.
#[inline(always)]
fn filter_row<const M: usize, const N: usize, T: Minimal<M, N>>(
    w: &[f32],
    c_out: usize,
    c_in: usize,
    o: usize,
    dst: Shared,
) {
    for c0 in (0..c_in).step_by(L) {
        let lanes = L.min(c_in - c0);
        let mut g = [[[0f32; L]; 3]; 3];
        for l in 0..lanes {
            let f: &[f32; 9] = w[(o * c_in + c0 + l) * 9..][..9].try_into().unwrap();
            for (k, v) in f.iter().enumerate() {
                g[k / 3][k % 3][l] = *v;
            }
        }
        let t = both_sides(T::filter, &g);
        for e in 0..N * N {
            // SAFETY: job `o` writes row `o` of every U_e only.
            let row = unsafe {
                std::slice::from_raw_parts_mut(dst.at((e * c_out + o) * c_in + c0), lanes)
            };
            copy_lanes(row, &t[e / N][e % N], lanes);
        }
    }
}

/// `conv2d(x, w) + bias` for a layer that [`applies`]: `x [B, C_in, H, W]`, `w [C_out, C_in,
/// 3, 3]` row-major; returns `[B, C_out, H + 2p - 2, W + 2p - 2]` row-major.
pub fn conv2d(
    x: &[f32],
    x_shape: [usize; 4],
    w: &[f32],
    w_shape: [usize; 4],
    bias: Option<&[f32]>,
    options: &ConvOptions<2>,
) -> Vec<f32> {
    let p = options.padding[0].0;
    let tiling = Tiling::for_output(x_shape[2] + 2 * p - 2, x_shape[3] + 2 * p - 2);
    conv2d_with(x, x_shape, &Filters::tiled(w, w_shape, tiling), bias, options)
}

/// [`conv2d`] with the filters transformed beforehand ([`Filters::tiled`], [`Filters::bf16`]).
pub fn conv2d_with(
    x: &[f32],
    x_shape: [usize; 4],
    filters: &Filters,
    bias: Option<&[f32]>,
    options: &ConvOptions<2>,
) -> Vec<f32> {
    let [batch, c_in, _, _] = x_shape;
    assert_eq!(c_in, filters.c_in, "input channels against the filters'");
    assert_eq!(x.len(), x_shape.iter().product::<usize>(), "input values against their shape");
    let layer = Layer::tiled(x_shape, filters.c_out, options.padding[0].0, filters.tiling.side());
    match (&filters.u, filters.tiling) {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: pairs are only built where the CPU has AVX512-BF16 (`bf16`); `x` and `u`
        // hold the layer's input and pairs (checked against the shapes above and in `tiled`).
        (Operands::Pairs(u), _) => unsafe { paired::conv2d(x, batch, &layer, u, bias) },
        #[cfg(not(target_arch = "x86_64"))]
        (Operands::Pairs(_), _) => unreachable!("pairs are only built on x86-64"),
        (Operands::F32(u), Tiling::F2x2) => run::<2, 4, F2>(x, batch, &layer, u, false, bias),
        (Operands::F32(u), Tiling::F4x4) => run::<4, 6, F4>(x, batch, &layer, u, false, bias),
        #[cfg(test)]
        (Operands::Rounded(u), Tiling::F2x2) => run::<2, 4, F2>(x, batch, &layer, u, true, bias),
        #[cfg(test)]
        (Operands::Rounded(u), Tiling::F4x4) => run::<4, 6, F4>(x, batch, &layer, u, true, bias),
    }
}

/// The f32 products' convolution: per chunk of tile rows, the input transform (its values
/// rounded to bfloat16 where `round`, for the paired products' reference), the `N N` products
/// with `u` and the output transform.
fn run<const M: usize, const N: usize, T: Minimal<M, N>>(
    x: &[f32],
    batch: usize,
    layer: &Layer,
    u: &[f32],
    round: bool,
    bias: Option<&[f32]>,
) -> Vec<f32> {
    let (c_in, c_out, e) = (layer.c_in, layer.c_out, N * N);
    let mut out = vec![0f32; batch * c_out * layer.ho * layer.wo];
    let rows = batch * layer.ty;
    let (chunks, _) = layer.chunks(rows, 1);
    let longest = rows.div_ceil(chunks) * layer.tx + L;
    let dst = Shared(out.as_mut_ptr());
    (0..chunks).into_par_iter().for_each_init(
        // Each chunk overwrites every element of both buffers it uses, but the tile lanes past
        // the last tile of a position (see `Strip`), which only the cropped outputs read.
        || (Scratch::new(c_in * e * longest), Scratch::new(c_out * e * longest)),
        |(v, m), k| {
            let (r0, r1) = (k * rows / chunks, (k + 1) * rows / chunks);
            let strip = Strip { tiles: (r1 - r0) * layer.tx, stride: (r1 - r0) * layer.tx + L };
            let (v, m) = (&mut v[..c_in * e * strip.stride], &mut m[..c_out * e * strip.stride]);
            input_tiles::<M, N, T>(x, layer, r0..r1, strip, v);
            if round {
                v.iter_mut().for_each(|v| *v = rounded(*v));
            }
            products(v, u, strip, e, c_in, c_out, m);
            // SAFETY: the chunks' tile rows are disjoint, and so are the output rows they write.
            output_tiles::<M, N, T>(m, dst, layer, r0..r1, strip, bias);
        },
    );
    out
}

/// The tiles of one chunk and the distance between two tile positions' runs of them in `V`
/// and `Mt`: `L` more than the tiles, so that every group of `L` tiles moves as one fixed-size
/// vector (the last group of a position spills into lanes that the next tile row overwrites
/// or that no product reads).
#[derive(Clone, Copy)]
struct Strip {
    tiles: usize,
    stride: usize,
}

/// A layer's sizes: channels, input, padding, output, output tile side, tile positions and
/// tiles per column and row.
struct Layer {
    c_in: usize,
    c_out: usize,
    h: usize,
    w: usize,
    p: usize,
    ho: usize,
    wo: usize,
    m: usize,
    e: usize,
    ty: usize,
    tx: usize,
}

impl Layer {
    /// The sizes of a layer with input `[B, C_in, H, W]`, `c_out` filters and padding `p`, in
    /// the 2x2 output tiles of F(2x2, 3x3).
    fn new(x_shape: [usize; 4], c_out: usize, p: usize) -> Self {
        Self::tiled(x_shape, c_out, p, M)
    }

    /// The same in output tiles of side `m`.
    fn tiled([_, c_in, h, w]: [usize; 4], c_out: usize, p: usize, m: usize) -> Self {
        let (ho, wo) = (h + 2 * p - 2, w + 2 * p - 2);
        let e = (m + 2) * (m + 2);
        Self { c_in, c_out, h, w, p, ho, wo, m, e, ty: ho.div_ceil(m), tx: wo.div_ceil(m) }
    }

    /// How many chunks `rows` tile rows (over all images) are cut into, each of at least
    /// `min_rows` (but one) and with its V and Mt within the budget, and whether they run one
    /// per core. Where V and Mt outweigh the filters, a multiple of the thread count: each then
    /// runs on one core, whose cache keeps what its transforms write and its products read (its
    /// steps' own parallel loops still take idle threads). Elsewhere each step is split over
    /// the threads.
    fn chunks(&self, rows: usize, min_rows: usize) -> (usize, bool) {
        let per_chunk = (BUDGET / (self.e * (self.c_in + self.c_out) * self.tx)).max(min_rows);
        let chunks = rows.div_ceil(per_chunk.clamp(1, rows));
        let per_core = rows * self.tx * (self.c_in + self.c_out) > self.c_in * self.c_out;
        match per_core {
            true => (chunks.next_multiple_of(rayon::current_num_threads()).min(rows), true),
            false => (chunks, false),
        }
    }
}

/// The input tiles of tile rows `rows` (row `r` is row `r % ty` of image `r / ty`) transformed
/// into `v`: `V [C_in, E, stride]`, `V[c][e][t] = (B^T d_{t,c} B)_e` for `t < tiles`.
fn input_tiles<const M: usize, const N: usize, T: Minimal<M, N>>(
    x: &[f32],
    l: &Layer,
    rows: Range<usize>,
    strip: Strip,
    v: &mut [f32],
) {
    debug_assert_eq!(l.m, M, "the layer's tiles against the transforms'");
    let job = Inputs { x, l, rows, stride: strip.stride };
    v.par_chunks_mut(N * N * strip.stride).enumerate().for_each(|(c, vc)| {
        #[cfg(target_arch = "x86_64")]
        if avx2() {
            // SAFETY: the CPU has AVX2.
            return unsafe { input_channel_avx2::<M, N, T>(&job, c, vc) };
        }
        input_channel::<M, N, T>(&job, c, vc)
    });
}

/// What the input transform reads: the images, the layer, its tile rows and the strip stride.
struct Inputs<'a> {
    x: &'a [f32],
    l: &'a Layer,
    rows: Range<usize>,
    stride: usize,
}

/// [`input_channel`] compiled for AVX2 (8-lane vectors).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn input_channel_avx2<const M: usize, const N: usize, T: Minimal<M, N>>(
    job: &Inputs,
    c: usize,
    vc: &mut [f32],
) {
    input_channel::<M, N, T>(job, c, vc)
}

/// Channel `c` of [`input_tiles`]: `vc = V[c]`.
#[inline(always)]
fn input_channel<const M: usize, const N: usize, T: Minimal<M, N>>(
    job: &Inputs,
    c: usize,
    vc: &mut [f32],
) {
    let Inputs { x, l, ref rows, stride } = *job;
    // One input row, zero-padded to whole groups of L tiles, and the N rows of one tile row
    // split by column phase: `band[i][ph][q]` is column `q M + ph` of row `i`, so that column
    // `j` of L neighbouring tiles is one contiguous run, `band[i][j % M][t0 + j / M..][..L]`.
    let qw = l.tx.next_multiple_of(L) + (N - 1) / M;
    let mut line = vec![0f32; qw * M];
    let mut band = vec![0f32; N * M * qw];
    for (k, r) in rows.clone().enumerate() {
        let (b, y0) = (r / l.ty, (r % l.ty) * M);
        let plane = &x[(b * l.c_in + c) * l.h * l.w..][..l.h * l.w];
        for (i, phases) in band.chunks_exact_mut(M * qw).enumerate() {
            let iy = (y0 + i) as isize - l.p as isize;
            if iy < 0 || iy as usize >= l.h {
                phases.fill(0.0);
                continue;
            }
            line[l.p..l.p + l.w].copy_from_slice(&plane[iy as usize * l.w..][..l.w]);
            for (q, cols) in line.chunks_exact(M).enumerate() {
                for (ph, &v) in cols.iter().enumerate() {
                    phases[ph * qw + q] = v;
                }
            }
        }
        for t0 in (0..l.tx).step_by(L) {
            let mut d = [[[0f32; L]; N]; N];
            for (di, phases) in d.iter_mut().zip(band.chunks_exact(M * qw)) {
                for (j, dij) in di.iter_mut().enumerate() {
                    copy_lanes(dij, &phases[(j % M) * qw + t0 + j / M..], L);
                }
            }
            let t = both_sides(T::input, &d);
            let at = k * l.tx + t0;
            for e in 0..N * N {
                copy_lanes(&mut vc[e * stride + at..], &t[e / N][e % N], L);
            }
        }
    }
}

/// `dst[..n] = src[..n]`, as fixed-size moves when `n` is the lane count.
#[inline(always)]
fn copy_lanes(dst: &mut [f32], src: &[f32], n: usize) {
    if n == L {
        let d: &mut [f32; L] = (&mut dst[..L]).try_into().expect("L values");
        *d = src[..L].try_into().expect("L values");
    } else {
        dst[..n].copy_from_slice(&src[..n]);
    }
}

/// `m = Mt [C_out, E, stride]` with `Mt[o][e][t] = sum_c V[c][e][t] U[e][o][c]`: one product
/// per tile position `e < positions`, the positions split over the threads.
fn products(
    v: &[f32],
    u: &[f32],
    strip: Strip,
    positions: usize,
    c_in: usize,
    c_out: usize,
    m: &mut [f32],
) {
    let dst = Shared(m.as_mut_ptr());
    let Strip { tiles, stride } = strip;
    let row = (positions * stride) as isize;
    (0..positions).into_par_iter().for_each(|e| {
        // SAFETY: product e reads V_e ([tiles, C_in], row stride 1, column stride E stride)
        // and U_e ([C_in, C_out], row stride 1, column stride C_in), and writes Mt's elements
        // [., e, ..tiles] only.
        unsafe {
            gemm::gemm(
                tiles,
                c_out,
                c_in,
                dst.at(e * stride),
                row,
                1,
                false,
                v.as_ptr().add(e * stride),
                row,
                1,
                u.as_ptr().add(e * c_in * c_out),
                c_in as isize,
                1,
                0.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::None,
            );
        }
    });
}

/// What the output transform reads (`m`, the layer, its tile rows and bias) and where it writes.
struct Outputs<'a> {
    m: &'a [f32],
    out: Shared,
    l: &'a Layer,
    rows: Range<usize>,
    stride: usize,
    bias: Option<&'a [f32]>,
}

/// The output tiles of tile rows `rows` back in the image `out [B, C_out, ho, wo]`: each MxM
/// block `A^T Mt[o][., t] A` plus the bias, cropped at the right and bottom edges.
fn output_tiles<const M: usize, const N: usize, T: Minimal<M, N>>(
    m: &[f32],
    out: Shared,
    l: &Layer,
    rows: Range<usize>,
    strip: Strip,
    bias: Option<&[f32]>,
) {
    let job = Outputs { m, out, l, rows, stride: strip.stride, bias };
    (0..l.c_out).into_par_iter().for_each(|o| {
        #[cfg(target_arch = "x86_64")]
        if avx2() {
            // SAFETY: the CPU has AVX2.
            return unsafe { output_channel_avx2::<M, N, T>(&job, o) };
        }
        output_channel::<M, N, T>(&job, o)
    });
}

/// [`output_channel`] compiled for AVX2 (8-lane vectors).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn output_channel_avx2<const M: usize, const N: usize, T: Minimal<M, N>>(
    job: &Outputs,
    o: usize,
) {
    output_channel::<M, N, T>(job, o)
}

/// Output channel `o` of [`output_tiles`].
#[inline(always)]
fn output_channel<const M: usize, const N: usize, T: Minimal<M, N>>(job: &Outputs, o: usize) {
    let Outputs { m, out, l, ref rows, stride, bias } = *job;
    let add = bias.map_or(0.0, |bias| bias[o]);
    let mo = &m[o * N * N * stride..][..N * N * stride];
    for (k, r) in rows.clone().enumerate() {
        let (b, y0) = (r / l.ty, (r % l.ty) * M);
        let height = M.min(l.ho - y0);
        // SAFETY: job `o` writes rows y0..y0 + height of its own output planes only.
        let block = unsafe {
            std::slice::from_raw_parts_mut(
                out.at(((b * l.c_out + o) * l.ho + y0) * l.wo),
                height * l.wo,
            )
        };
        for t0 in (0..l.tx).step_by(L) {
            let mut x = [[[0f32; L]; N]; N];
            for (e, row) in x.iter_mut().flatten().enumerate() {
                copy_lanes(row, &mo[e * stride + k * l.tx + t0..], L);
            }
            let y = both_sides(T::output, &x);
            for (yi, line) in y.iter().zip(block.chunks_exact_mut(l.wo)) {
                let line = &mut line[t0 * M..];
                // Fixed indices into a whole group, then its outputs inside the image.
                let mut seg = [[0f32; M]; L];
                for (j, yij) in yi.iter().enumerate() {
                    for (lane, v) in yij.iter().enumerate() {
                        seg[lane][j] = v + add;
                    }
                }
                let seg = seg.as_flattened();
                match line.get_mut(..L * M) {
                    Some(whole) => whole.copy_from_slice(seg),
                    None => {
                        let n = line.len();
                        line.copy_from_slice(&seg[..n])
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::testing::{direct_f64, max_rel, values};
    use burn::tensor::{Device, Tensor};

    fn host<const D: usize>(t: &Tensor<D>) -> Vec<f32> {
        t.to_data().try_to_vec::<f32>().unwrap()
    }

    /// F(2x2, 3x3) within three times the error of burn's direct sum against an f64 sum;
    /// F(4x4, 3x3), whose transforms scale values by up to 8 and 1/24, within 1e-5 of the
    /// largest output for up to 128 input channels and 4e-5 for 512 (1.5e-5 measured).
    #[test]
    fn within_the_error_bounds_of_each_tiling() {
        let device = Device::flex();
        // Odd and even sizes (cropped edge tiles), paddings 0-2, channels off the lane width,
        // the CPU preset's 3x3 blocks and the paper's widest.
        let cases = [
            ([2, 16, 9, 9], [16, 16], 1),
            ([1, 13, 7, 10], [9, 13], 0),
            ([3, 8, 5, 6], [11, 8], 2),
            ([8, 32, 20, 20], [32, 32], 1),
            ([1, 64, 23, 21], [72, 64], 0),
            ([1, 512, 9, 9], [512, 512], 1),
        ];
        for (xs, [c_out, c_in], p) in cases {
            let ws = [c_out, c_in, 3, 3];
            let options = ConvOptions::new([1; 2], [p; 2], [1; 2], 1);
            let x = values(xs, 3, 1.0, &device);
            let w = values(ws, 4, (1.0 / (9 * c_in) as f32).sqrt(), &device);
            let b = values([c_out], 5, 1.0, &device);
            let (xh, wh, bh) = (host(&x), host(&w), host(&b));
            let reference = direct_f64(&xh, xs, &wh, ws, [1, p], |v| v);
            let burns = burn::tensor::module::conv2d(x, w, None, options.clone());
            let e_burn = max_rel(&host(&burns), &reference);
            for tiling in [Tiling::F2x2, Tiling::F4x4] {
                let ours = conv2d_with(&xh, xs, &Filters::tiled(&wh, ws, tiling), None, &options);
                let e = max_rel(&ours, &reference);
                let bound = match tiling {
                    Tiling::F2x2 => 3.0 * e_burn.max(1e-7),
                    Tiling::F4x4 if c_in <= 128 => 1e-5,
                    Tiling::F4x4 => 4e-5,
                };
                assert!(
                    e <= bound,
                    "{tiling:?} x{xs:?} w{ws:?} p{p}: {e:.2e} (burn's {e_burn:.2e})"
                );
            }
            let ours = conv2d(&xh, xs, &wh, ws, None, &options);
            let with_bias = conv2d(&xh, xs, &wh, ws, Some(&bh), &options);
            let plane = reference.len() / (xs[0] * c_out);
            for (k, (a, o)) in with_bias.chunks(plane).zip(ours.chunks(plane)).enumerate() {
                let added = bh[k % c_out];
                assert!(a
                    .iter()
                    .zip(o)
                    .all(|(a, o)| (a - (o + added)).abs() <= 1e-6 * (1.0 + added.abs())));
            }
        }
    }

    #[test]
    fn wide_outputs_take_four_by_four_tiles() {
        use Tiling::{F2x2, F4x4};
        // Whole tiles of both at 16, 20, 36 and 72 px; 18 px wastes a third of its last F(4x4)
        // tiles (1.44 times fewer multiplies), 12 and 9 px are under 16 px, and one side
        // decides.
        for (side, tiling) in [(16, F4x4), (20, F4x4), (36, F4x4), (72, F4x4), (19, F4x4)] {
            assert_eq!(Tiling::for_output(side, side), tiling, "{side} px");
        }
        for (side, tiling) in [(18, F2x2), (17, F2x2), (12, F2x2), (9, F2x2), (3, F2x2)] {
            assert_eq!(Tiling::for_output(side, side), tiling, "{side} px");
        }
        assert_eq!(Tiling::for_output(72, 9), F2x2);
    }

    #[test]
    fn other_layers_are_left_to_the_direct_paths() {
        let plain = ConvOptions::new([1; 2], [1; 2], [1; 2], 1);
        let opts = |s, p, d, g| ConvOptions::new([s; 2], [p; 2], [d; 2], g);
        assert!(applies([1, 64, 72, 72], [64, 64, 3, 3], &plain));
        assert!(applies([16, 64, 9, 9], [128, 64, 3, 3], &opts(1, 0, 1, 1)));
        // Few channels (the stem, the CPU preset's first stages), another kernel size, a
        // stride, a dilation, groups, uneven or large padding.
        assert!(!applies([1, 3, 40, 40], [64, 3, 3, 3], &plain));
        assert!(!applies([16, 32, 36, 36], [32, 32, 3, 3], &plain));
        assert!(!applies([1, 64, 40, 40], [32, 64, 3, 3], &plain));
        assert!(!applies([1, 64, 40, 40], [64, 64, 5, 5], &plain));
        assert!(!applies([1, 64, 40, 40], [64, 64, 3, 3], &opts(2, 1, 1, 1)));
        assert!(!applies([1, 64, 40, 40], [64, 64, 3, 3], &opts(1, 1, 2, 1)));
        assert!(!applies([1, 64, 40, 40], [64, 32, 3, 3], &opts(1, 1, 1, 2)));
        let uneven =
            ConvOptions { stride: [1; 2], padding: [(1, 1), (0, 0)], dilation: [1; 2], groups: 1 };
        assert!(!applies([1, 64, 40, 40], [64, 64, 3, 3], &uneven));
        assert!(!applies([1, 64, 40, 40], [64, 64, 3, 3], &opts(1, 3, 1, 1)));
    }
}
