//! 3x3 stride-1 convolution by Winograd's minimal filtering F(2x2, 3x3) (Lavin and Gray, 2016).
//!
//! Each 2x2 block of outputs is `Y = A^T [(G g G^T) . (B^T d B)] A` for its 4x4 input tile `d`
//! and each 3x3 filter `g`: per tile and channel pair 16 multiplications instead of 36. Summed
//! over the input channels the middle product is, for each of the 16 tile positions `e`, one
//! matrix product `M_e [tiles, C_out] = V_e [tiles, C_in] x U_e [C_in, C_out]`, so the work is
//! 16 products of 4/9 of the im2col product's size plus the transforms of the input tiles,
//! the filters and the output tiles. In f32 its error against an f64 sum is within three times
//! that of burn's direct convolution (tested).
//!
//! [`applies`] picks the layers: 3x3, stride and dilation 1, one group, the same padding (at
//! most 2) on every side, and at least [`CHANNELS_FROM`] input and output channels. Below that,
//! and for the other layers, the im2col path is as fast or faster. [`conv2d_weight_grad`] is
//! the filter gradient of the same layers by the same transforms ([`grad_applies`] picks them).
//! [`Filters::to_bf16`] on a CPU with AVX512-BF16 takes a path of its own (module `paired`):
//! transforms written for 16-lane vectors that hand the paired bfloat16 products their operands
//! and read their results without an f32 copy in between.

use burn::tensor::ops::ConvOptions;
use rayon::prelude::*;
use std::ops::Range;

use super::bf16_pairs::{has_bf16, round_all, rounded};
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

/// Output tile side.
const M: usize = 2;
/// Input tile side, `M + 2`.
const N: usize = 4;
/// Tile positions.
const E: usize = N * N;
/// Tiles transformed together, one per SIMD lane.
const L: usize = 8;

/// `B^T`: input tile transform.
const BT: [[f32; N]; N] =
    [[1.0, 0.0, -1.0, 0.0], [0.0, 1.0, 1.0, 0.0], [0.0, -1.0, 1.0, 0.0], [0.0, 1.0, 0.0, -1.0]];
/// `G`: filter transform.
const G: [[f32; 3]; N] = [[1.0, 0.0, 0.0], [0.5, 0.5, 0.5], [0.5, -0.5, 0.5], [0.0, 0.0, 1.0]];
/// `A^T`: output tile transform.
const AT: [[f32; N]; M] = [[1.0, 1.0, 1.0, 0.0], [0.0, 1.0, -1.0, -1.0]];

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

/// `y = a x b` for `a: [R, K]` and `x: [K, K]` lanes, `b = a^T`: `[R, R]` lanes. The zero
/// entries of `a` are skipped (a constant matrix, so the tests fold away): half or more of
/// every transform's entries are zero, and a multiply by zero is not one the compiler may drop.
#[inline(always)]
fn sandwich<const R: usize, const K: usize>(
    a: &[[f32; K]; R],
    x: &[[[f32; L]; K]; K],
) -> [[[f32; L]; R]; R] {
    let mut t = [[[0f32; L]; K]; R];
    for (i, ai) in a.iter().enumerate() {
        for (k, &aik) in ai.iter().enumerate() {
            if aik != 0.0 {
                for j in 0..K {
                    for l in 0..L {
                        t[i][j][l] += aik * x[k][j][l];
                    }
                }
            }
        }
    }
    let mut y = [[[0f32; L]; R]; R];
    for i in 0..R {
        for (j, aj) in a.iter().enumerate() {
            for (k, &ajk) in aj.iter().enumerate() {
                if ajk != 0.0 {
                    for l in 0..L {
                        y[i][j][l] += t[i][k][l] * ajk;
                    }
                }
            }
        }
    }
    y
}

/// Whether the CPU has AVX2 (the transforms' 8 lanes as one vector).
#[cfg(target_arch = "x86_64")]
fn avx2() -> bool {
    std::arch::is_x86_feature_detected!("avx2")
}

/// A layer's filters transformed once: `U [E, C_out, C_in]`, `U[e][o][c] = (G w[o][c] G^T)_e`.
/// [`conv2d`] transforms them per call; a caller whose filters stay fixed over many calls (an
/// exported encoder at inference) keeps one and calls [`conv2d_with`].
#[derive(Debug, Clone)]
pub struct Filters {
    u: Operands,
    c_out: usize,
    c_in: usize,
}

/// The transformed filters as the products read them.
#[derive(Debug, Clone)]
enum Operands {
    F32(Vec<f32>),
    /// `[E, C_out, C_in / 2]` bfloat16 channel pairs, for the paired products on AVX512-BF16.
    Pairs(Vec<u32>),
    /// `[E, C_out, C_in]` values rounded to bfloat16, for the f32 products elsewhere.
    Rounded(Vec<f32>),
}

impl Filters {
    /// Transforms `w [C_out, C_in, 3, 3]` (row-major).
    pub fn new(w: &[f32], w_shape: [usize; 4]) -> Self {
        let [c_out, c_in, kh, kw] = w_shape;
        assert_eq!((kh, kw), (3, 3), "Winograd F(2x2, 3x3) filters are 3x3");
        assert_eq!(w.len(), c_out * c_in * 9, "filter values against their shape");
        let mut u = vec![0f32; E * c_in * c_out];
        let dst = Shared(u.as_mut_ptr());
        (0..c_out).into_par_iter().for_each(|o| {
            #[cfg(target_arch = "x86_64")]
            if avx2() {
                // SAFETY: the CPU has AVX2.
                return unsafe { filter_row_avx2(w, c_out, c_in, o, dst) };
            }
            filter_row(w, c_out, c_in, o, dst)
        });
        Self { u: Operands::F32(u), c_out, c_in }
    }

    /// The same filters with the products in bfloat16: each transformed input and filter value
    /// rounded to 8 significant bits, the sums in f32 (an error of a few 1e-3 of the largest
    /// output, against 1e-6 in f32). On AVX512-BF16 the products do twice the multiply-adds per
    /// instruction and read half the bytes of filters.
    pub fn to_bf16(&self) -> Self {
        let u = match &self.u {
            #[cfg(target_arch = "x86_64")]
            Operands::F32(u) if has_bf16() => {
                Operands::Pairs(paired::filter_pairs(u, self.c_out, self.c_in))
            }
            Operands::F32(u) => Operands::Rounded(u.iter().map(|&v| rounded(v)).collect()),
            bf16 => bf16.clone(),
        };
        Self { u, ..*self }
    }

    /// `[C_out, C_in, 3, 3]`: the shape of the filters these were transformed from.
    pub fn shape(&self) -> [usize; 4] {
        [self.c_out, self.c_in, 3, 3]
    }
}

/// [`filter_row`] compiled for AVX2 (8-lane vectors).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn filter_row_avx2(w: &[f32], c_out: usize, c_in: usize, o: usize, dst: Shared) {
    filter_row(w, c_out, c_in, o, dst)
}

/// Output channel `o` of [`Filters::new`]: row `o` of every `U_e`.
#[inline(always)]
fn filter_row(w: &[f32], c_out: usize, c_in: usize, o: usize, dst: Shared) {
    for c0 in (0..c_in).step_by(L) {
        let lanes = L.min(c_in - c0);
        let mut g = [[[0f32; L]; 3]; 3];
        for l in 0..lanes {
            let f: &[f32; 9] = w[(o * c_in + c0 + l) * 9..][..9].try_into().unwrap();
            for (k, v) in f.iter().enumerate() {
                g[k / 3][k % 3][l] = *v;
            }
        }
        let t = sandwich(&G, &g);
        for e in 0..E {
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
    conv2d_with(x, x_shape, &Filters::new(w, w_shape), bias, options)
}

/// [`conv2d`] with the filters transformed beforehand ([`Filters::new`]).
pub fn conv2d_with(
    x: &[f32],
    x_shape: [usize; 4],
    filters: &Filters,
    bias: Option<&[f32]>,
    options: &ConvOptions<2>,
) -> Vec<f32> {
    let [batch, c_in, _, _] = x_shape;
    let c_out = filters.c_out;
    assert_eq!(c_in, filters.c_in, "input channels against the filters'");
    assert_eq!(x.len(), x_shape.iter().product::<usize>(), "input values against their shape");
    let layer = Layer::new(x_shape, c_out, options.padding[0].0);
    #[cfg(target_arch = "x86_64")]
    if let Operands::Pairs(u) = &filters.u {
        // SAFETY: pairs are only built where the CPU has AVX512-BF16 (`to_bf16`); `x` and `u`
        // hold the layer's input and pairs (checked against the shapes above and in `new`).
        return unsafe { paired::conv2d(x, batch, &layer, u, bias) };
    }
    let mut out = vec![0f32; batch * c_out * layer.ho * layer.wo];
    let rows = batch * layer.ty;
    let (chunks, _) = layer.chunks(rows, 1);
    let longest = rows.div_ceil(chunks) * layer.tx + L;
    let dst = Shared(out.as_mut_ptr());
    (0..chunks).into_par_iter().for_each_init(
        // Each chunk overwrites every element of both buffers it uses, but the tile lanes past
        // the last tile of a position (see `Strip`), which only the cropped outputs read.
        || (Scratch::new(c_in * E * longest), Scratch::new(c_out * E * longest)),
        |(v, m), k| {
            let (r0, r1) = (k * rows / chunks, (k + 1) * rows / chunks);
            let strip = Strip { tiles: (r1 - r0) * layer.tx, stride: (r1 - r0) * layer.tx + L };
            let (v, m) = (&mut v[..c_in * E * strip.stride], &mut m[..c_out * E * strip.stride]);
            input_tiles(x, &layer, r0..r1, strip, v);
            match &filters.u {
                Operands::F32(u) => products(v, u, strip, c_in, c_out, m),
                Operands::Rounded(u) => {
                    round_all(v);
                    products(v, u, strip, c_in, c_out, m)
                }
                Operands::Pairs(_) => unreachable!("paired filters take the paired path above"),
            }
            // SAFETY: the chunks' tile rows are disjoint, and so are the output rows they write.
            output_tiles(m, dst, &layer, r0..r1, strip, bias);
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

/// A layer's sizes: channels, input, padding, output and tiles per column and row.
struct Layer {
    c_in: usize,
    c_out: usize,
    h: usize,
    w: usize,
    p: usize,
    ho: usize,
    wo: usize,
    ty: usize,
    tx: usize,
}

impl Layer {
    /// The sizes of a layer with input `[B, C_in, H, W]`, `c_out` filters and padding `p`.
    fn new([_, c_in, h, w]: [usize; 4], c_out: usize, p: usize) -> Self {
        let (ho, wo) = (h + 2 * p - 2, w + 2 * p - 2);
        Self { c_in, c_out, h, w, p, ho, wo, ty: ho.div_ceil(M), tx: wo.div_ceil(M) }
    }

    /// How many chunks `rows` tile rows (over all images) are cut into, each of at least
    /// `min_rows` (but one) and with its V and Mt within the budget, and whether they run one
    /// per core. Where V and Mt outweigh the filters, a multiple of the thread count: each then
    /// runs on one core, whose cache keeps what its transforms write and its products read (its
    /// steps' own parallel loops still take idle threads). Elsewhere each step is split over
    /// the threads.
    fn chunks(&self, rows: usize, min_rows: usize) -> (usize, bool) {
        let per_chunk = (BUDGET / (E * (self.c_in + self.c_out) * self.tx)).max(min_rows);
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
fn input_tiles(x: &[f32], l: &Layer, rows: Range<usize>, strip: Strip, v: &mut [f32]) {
    let job = Inputs { x, l, rows, stride: strip.stride };
    v.par_chunks_mut(E * strip.stride).enumerate().for_each(|(c, vc)| {
        #[cfg(target_arch = "x86_64")]
        if avx2() {
            // SAFETY: the CPU has AVX2.
            return unsafe { input_channel_avx2(&job, c, vc) };
        }
        input_channel(&job, c, vc)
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
unsafe fn input_channel_avx2(job: &Inputs, c: usize, vc: &mut [f32]) {
    input_channel(job, c, vc)
}

/// Channel `c` of [`input_tiles`]: `vc = V[c]`.
#[inline(always)]
fn input_channel(job: &Inputs, c: usize, vc: &mut [f32]) {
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
            let t = sandwich(&BT, &d);
            let at = k * l.tx + t0;
            for e in 0..E {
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
/// per tile position `e`, the positions split over the threads.
fn products(v: &[f32], u: &[f32], strip: Strip, c_in: usize, c_out: usize, m: &mut [f32]) {
    let dst = Shared(m.as_mut_ptr());
    let Strip { tiles, stride } = strip;
    (0..E).into_par_iter().for_each(|e| {
        // SAFETY: product e reads V_e ([tiles, C_in], row stride 1, column stride E stride)
        // and U_e ([C_in, C_out], row stride 1, column stride C_in), and writes Mt's elements
        // [., e, ..tiles] only.
        unsafe {
            gemm::gemm(
                tiles,
                c_out,
                c_in,
                dst.at(e * stride),
                (E * stride) as isize,
                1,
                false,
                v.as_ptr().add(e * stride),
                (E * stride) as isize,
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

/// The output tiles of tile rows `rows` back in the image `out [B, C_out, ho, wo]`: each 2x2
/// block `A^T Mt[o][., t] A` plus the bias, cropped at the right and bottom edges.
fn output_tiles(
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
            return unsafe { output_channel_avx2(&job, o) };
        }
        output_channel(&job, o)
    });
}

/// [`output_channel`] compiled for AVX2 (8-lane vectors).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn output_channel_avx2(job: &Outputs, o: usize) {
    output_channel(job, o)
}

/// Output channel `o` of [`output_tiles`].
#[inline(always)]
fn output_channel(job: &Outputs, o: usize) {
    let Outputs { m, out, l, ref rows, stride, bias } = *job;
    let add = bias.map_or(0.0, |bias| bias[o]);
    let mo = &m[o * E * stride..][..E * stride];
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
            let y = sandwich(&AT, &x);
            for (yi, line) in y.iter().zip(block.chunks_exact_mut(l.wo)) {
                let line = &mut line[t0 * M..];
                // Fixed indices into a whole group, then its outputs inside the image.
                let mut seg = [0f32; L * M];
                for (j, yij) in yi.iter().enumerate() {
                    for (lane, v) in yij.iter().enumerate() {
                        seg[lane * M + j] = v + add;
                    }
                }
                match line.get_mut(..L * M) {
                    Some(whole) => whole.copy_from_slice(&seg),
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

    #[test]
    fn within_three_times_the_error_of_burns_direct_sum() {
        let device = Device::flex();
        // Odd and even sizes (cropped edge tiles), paddings 0-2, channels off the lane width,
        // the CPU preset's 3x3 blocks and the paper's widest.
        let cases = [
            ([2, 16, 9, 9], [16, 16], 1),
            ([1, 13, 7, 10], [9, 13], 0),
            ([3, 8, 5, 6], [11, 8], 2),
            ([8, 32, 20, 20], [32, 32], 1),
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
            let ours = conv2d(&xh, xs, &wh, ws, None, &options);
            let (e_ours, e_burn) = (max_rel(&ours, &reference), max_rel(&host(&burns), &reference));
            assert!(
                e_ours <= 3.0 * e_burn.max(1e-7),
                "x{xs:?} w{ws:?} p{p}: {e_ours:.2e} against burn's {e_burn:.2e}"
            );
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
