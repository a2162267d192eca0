//! 2-D max pooling on flex as two passes over contiguous runs, with a backward that finds each
//! window's maximum again instead of storing its index.
//!
//! burn-flex's `max_pool2d` computes every window's argmax (one scalar pass with a branch per
//! value, and an `i64` per output when a gradient is wanted); in the ResNet-18 trunk of Frame
//! Averaging that was a seventh of an observation's inference. Here each plane is pooled along
//! its rows first (`r[i][ow] = max_kw x[i][ow s + kw - p]`) and then along its columns
//! (`y[oh][ow] = max_kh r[oh s + kh - p][ow]`), both passes over runs of `ow` (at stride 2 the
//! row pass reads every other value and stays scalar). The window's
//! first maximum in burn's row-major order wins at both passes, so the output is burn's bit for
//! bit (a NaN anywhere in a window gives NaN, a window of padding only gives `-inf`; tested).
//!
//! The backward, `dx[argmax w] += dy[w]` over the windows `w` in order, takes as argmax the first
//! value of the window equal to `y[w]` (the last NaN where `y[w]` is NaN): burn's index, so the
//! input gradient is burn's bit for bit too (tested).
//!
//! [`max_pool2d`] takes this path for f32 tensors on flex, with or without autodiff, dilation 1,
//! floor mode and symmetric padding; everything else is burn's `max_pool2d`.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::autodiff::NodeId;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Flex, TensorMetadata};
use burn::tensor::ops::MaxPoolOptions;
use burn::tensor::{DType, Device, Shape, Tensor, TensorData};
use rayon::prelude::*;

use super::values_of;

/// One pooling's sizes per axis (rows, then columns).
#[derive(Debug, Clone, Copy)]
pub struct Pool {
    kernel: [usize; 2],
    stride: [usize; 2],
    padding: [usize; 2],
}

/// The two-pass pooling as a flex operation.
#[backend_extension(Flex, Autodiff)]
pub trait MaxPoolBackend: Backend {
    /// `[B, C, H, W] -> [B, C, H', W']`.
    fn max_pool2d_rows_then_columns(x: FloatTensor<Self>, pool: Pool) -> FloatTensor<Self> {
        pooled::<Self>(&x, pool)
    }
}

impl MaxPoolBackend for Flex {}

/// The pooled tensor of `x` (see the module docs).
fn pooled<B: Backend>(x: &FloatTensor<B>, pool: Pool) -> FloatTensor<B> {
    let [b, c, h, w] = x.shape().dims::<4>();
    let (y, [ho, wo]) = pool_planes(&values_of::<B>(x), [h, w], pool);
    B::float_from_data(TensorData::new(y, Shape::new([b, c, ho, wo])), &x.device())
}

#[derive(Debug)]
struct MaxPoolGrad;

impl<B: Backend> Backward<B, 1> for MaxPoolGrad {
    /// The input's checkpoint, the pooled output and the pooling.
    type State = (NodeId, FloatTensor<B>, Pool);

    fn backward(
        self,
        ops: Ops<Self::State, 1>,
        grads: &mut Gradients,
        checkpointer: &mut Checkpointer,
    ) {
        let [node_x] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let (x_state, y, pool) = ops.state;
        let Some(node) = node_x else { return };
        let x: FloatTensor<B> = checkpointer.retrieve_node_output(x_state);
        let shape = x.shape();
        let [_, _, h, w] = shape.dims::<4>();
        let (xv, yv, dy) = (values_of::<B>(&x), values_of::<B>(&y), values_of::<B>(&grad));
        let dx = unpool_planes(&xv, &yv, &dy, [h, w], pool);
        grads.register::<B>(node.id, B::float_from_data(TensorData::new(dx, shape), &x.device()));
    }
}

impl<B: Backend, C: CheckpointStrategy> MaxPoolBackend for Autodiff<B, C> {
    fn max_pool2d_rows_then_columns(x: FloatTensor<Self>, pool: Pool) -> FloatTensor<Self> {
        let y = pooled::<B>(x.primitive(), pool);
        match MaxPoolGrad.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let state = (prep.checkpoint(&x), y.clone(), pool);
                prep.finish(state, y)
            }
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }
}

/// `max_pool2d(x, options)`: the two-pass path where it applies (see the module docs), burn's
/// operation elsewhere.
pub fn max_pool2d(x: Tensor<4>, options: MaxPoolOptions<2>) -> Tensor<4> {
    let [_, _, h, w] = x.dims();
    let symmetric = options.padding.iter().all(|&(a, b)| a == b);
    let padding = options.padding.map(|(a, _)| a);
    let covered = (0..2).all(|i| [h, w][i] + 2 * padding[i] >= options.kernel_size[i]);
    if !(x.device() == Device::flex()
        && x.dtype() == DType::F32
        && options.dilation == [1, 1]
        && !options.ceil_mode
        && symmetric
        && covered
        && h * w > 0)
    {
        return burn::tensor::module::max_pool2d(x, options);
    }
    let pool = Pool { kernel: options.kernel_size, stride: options.stride, padding };
    Tensor::from_dispatch(
        <burn::backend::Dispatch as MaxPoolBackend>::max_pool2d_rows_then_columns(
            x.into_dispatch(),
            pool,
        ),
    )
}

/// Every `[h, w]` plane of `x` pooled, in parallel over the planes; returns the values and
/// `[H', W']`.
fn pool_planes(x: &[f32], [h, w]: [usize; 2], pool: Pool) -> (Vec<f32>, [usize; 2]) {
    let Pool { kernel: k, stride: s, padding: p } = pool;
    let (ho, wo) = ((h + 2 * p[0] - k[0]) / s[0] + 1, (w + 2 * p[1] - k[1]) / s[1] + 1);
    let mut y = vec![0f32; x.len() / (h * w) * ho * wo];
    y.par_chunks_mut(ho * wo).zip(x.par_chunks(h * w)).for_each_init(
        || vec![0f32; h * wo],
        |rows, (out, plane)| {
            for (line, r) in plane.chunks_exact(w).zip(rows.chunks_exact_mut(wo)) {
                // A constant stride in each arm, so the strided reads vectorise.
                match s[1] {
                    1 => pool_run(line, r, k[1], 1, p[1]),
                    2 => pool_run(line, r, k[1], 2, p[1]),
                    stride => pool_run(line, r, k[1], stride, p[1]),
                }
            }
            for (oh, o) in out.chunks_exact_mut(wo).enumerate() {
                o.fill(f32::NEG_INFINITY);
                for kh in 0..k[0] {
                    let Some(i) = (oh * s[0] + kh).checked_sub(p[0]).filter(|&i| i < h) else {
                        continue;
                    };
                    for (m, &v) in o.iter_mut().zip(&rows[i * wo..][..wo]) {
                        *m = pick(*m, v);
                    }
                }
            }
        },
    );
    (y, [ho, wo])
}

/// `out[o] = max_kw line[o stride + kw - pad]` over the in-bounds `kw` (`-inf` if none).
#[inline(always)]
fn pool_run(line: &[f32], out: &mut [f32], kernel: usize, stride: usize, pad: usize) {
    out.fill(f32::NEG_INFINITY);
    let n = line.len();
    for kw in 0..kernel {
        // Outputs whose column `o stride + kw - pad` lies in `[0, n)`.
        let lo = pad.saturating_sub(kw).div_ceil(stride);
        let hi = if n + pad > kw { ((n + pad - kw - 1) / stride + 1).min(out.len()) } else { 0 };
        for o in lo..hi {
            out[o] = pick(out[o], line[o * stride + kw - pad]);
        }
    }
}

/// burn's update of a running maximum: a larger value or a NaN replaces it.
#[inline(always)]
fn pick(m: f32, v: f32) -> f32 {
    if v > m || v.is_nan() {
        v
    } else {
        m
    }
}

/// The input gradient of [`pool_planes`]: `dx[argmax w] += dy[w]` over each plane's windows in
/// order, the argmax as in the module docs; in parallel over the planes.
fn unpool_planes(x: &[f32], y: &[f32], dy: &[f32], [h, w]: [usize; 2], pool: Pool) -> Vec<f32> {
    let Pool { kernel: k, stride: s, padding: p } = pool;
    let mut dx = vec![0f32; x.len()];
    let planes = x.len() / (h * w);
    if planes == 0 {
        return dx;
    }
    let out = y.len() / planes;
    let wo = (w + 2 * p[1] - k[1]) / s[1] + 1;
    let cols: Vec<_> = (0..wo).map(|ow| window(ow, k[1], s[1], p[1], w)).collect();
    let outputs = y.par_chunks(out).zip(dy.par_chunks(out));
    dx.par_chunks_mut(h * w).zip(x.par_chunks(h * w)).zip(outputs).for_each(
        |((d, plane), (ys, dys))| {
            for (oh, (ys, dys)) in ys.chunks_exact(wo).zip(dys.chunks_exact(wo)).enumerate() {
                let rows = window(oh, k[0], s[0], p[0], h);
                for ((&m, &g), c) in ys.iter().zip(dys).zip(&cols) {
                    if let Some(a) = argmax(plane, w, rows.clone(), c.clone(), m) {
                        d[a] += g;
                    }
                }
            }
        },
    );
    dx
}

/// burn's argmax of the window `rows x cols` of a `[_, w]` plane whose maximum is `m`: the first
/// value equal to `m` in row-major order, or the last NaN where `m` is NaN; `None` for an empty
/// window.
#[inline(always)]
fn argmax(
    plane: &[f32],
    w: usize,
    rows: std::ops::Range<usize>,
    cols: std::ops::Range<usize>,
    m: f32,
) -> Option<usize> {
    let mut at = None;
    if m.is_nan() {
        for i in rows {
            for j in cols.clone() {
                at = if plane[i * w + j].is_nan() { Some(i * w + j) } else { at };
            }
        }
        return at;
    }
    // Backwards over the window, so that the first equal value is the last one kept: no branch
    // on the data (a window's maximum sits anywhere in it).
    for i in rows.rev() {
        for j in cols.clone().rev() {
            at = if plane[i * w + j] == m { Some(i * w + j) } else { at };
        }
    }
    at
}

/// The in-bounds inputs `[o s - p, o s + k - p)` of output `o`'s window along an axis of `n`.
fn window(o: usize, k: usize, s: usize, p: usize, n: usize) -> std::ops::Range<usize> {
    let start = (o * s).saturating_sub(p);
    start..(o * s + k).saturating_sub(p).min(n).max(start)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::testing::{host_values, values};
    use burn::tensor::Device;

    fn bits(t: Tensor<4>) -> Vec<u32> {
        t.into_data().try_to_vec::<f32>().unwrap().iter().map(|v| v.to_bits()).collect()
    }

    #[test]
    fn equals_burns_max_pool_bit_for_bit() {
        let device = Device::flex();
        // ResNet's stem pool, the equivariant encoders' 2x2 and 3x3 pools, stride 1 with
        // padding, odd sizes with windows cut at the edges, a window larger than its stride.
        let cases = [
            ([2, 3, 38, 38], [3, 3], [2, 2], [1, 1]),
            ([1, 4, 20, 20], [2, 2], [2, 2], [0, 0]),
            ([1, 5, 11, 9], [3, 3], [3, 3], [0, 0]),
            ([2, 2, 7, 6], [3, 3], [1, 1], [1, 1]),
            ([1, 3, 9, 13], [4, 3], [3, 2], [2, 1]),
            ([1, 1, 5, 5], [5, 5], [1, 1], [0, 0]),
        ];
        for (xs, k, s, p) in cases {
            let x = values(xs, 7, 1.0, &device);
            let options = MaxPoolOptions::new(k).with_stride(s).with_padding(p);
            let ours = max_pool2d(x.clone(), options.clone());
            let burns = burn::tensor::module::max_pool2d(x, options);
            assert_eq!(ours.dims(), burns.dims(), "x{xs:?} k{k:?} s{s:?} p{p:?}");
            assert_eq!(bits(ours), bits(burns), "x{xs:?} k{k:?} s{s:?} p{p:?}");
        }
    }

    #[test]
    fn ties_nan_and_infinities_are_burns() {
        let device = Device::flex();
        // Signed zeros tie (the first in row-major order wins), a NaN wins its windows, -inf
        // inputs stay -inf.
        let mut v: Vec<f32> = (0..36).map(|i| ((i * 7) % 11) as f32 - 5.0).collect();
        v[..4].copy_from_slice(&[-0.0, 0.0, 0.0, -0.0]);
        v[8] = f32::NAN;
        v[20..23].fill(f32::NEG_INFINITY);
        v[30] = f32::INFINITY;
        let x = Tensor::<4>::from_data(TensorData::new(v, [1, 1, 6, 6]), &device);
        for options in [
            MaxPoolOptions::new([2, 2]),
            MaxPoolOptions::new([3, 3]).with_stride([2, 2]).with_padding([1, 1]),
            MaxPoolOptions::new([2, 2]).with_stride([1, 1]),
        ] {
            let ours = bits(max_pool2d(x.clone(), options.clone()));
            let burns = bits(burn::tensor::module::max_pool2d(x.clone(), options));
            let same = |a: u32, b: u32| {
                a == b || (f32::from_bits(a).is_nan() && f32::from_bits(b).is_nan())
            };
            assert!(ours.iter().zip(&burns).all(|(&a, &b)| same(a, b)), "{ours:?} {burns:?}");
        }
    }

    /// Output and input gradient of `pool` for the loss `sum(y * probe)` on autodiff flex.
    fn with_grad(
        pool: fn(Tensor<4>, MaxPoolOptions<2>) -> Tensor<4>,
        x: &Tensor<4>,
        options: &MaxPoolOptions<2>,
    ) -> (Vec<u32>, Vec<u32>) {
        let x = x.clone().require_grad();
        let y = pool(x.clone(), options.clone());
        let probe = values(y.dims(), 11, 1.0, &x.device());
        let grads = (y.clone() * probe).sum().backward();
        let dx = x.grad(&grads).expect("the input's gradient");
        (
            bits(y.inner()),
            dx.into_data().try_to_vec::<f32>().unwrap().iter().map(|v| v.to_bits()).collect(),
        )
    }

    #[test]
    fn gradient_is_burns_bit_for_bit() {
        let device = Device::flex().autodiff();
        // Values on a coarse grid tie often; stride 1 windows overlap, so an input collects the
        // gradient of several windows; a NaN, infinities and a signed zero; a plane smaller
        // than the window.
        let cases = [
            ([2, 3, 38, 38], [3, 3], [2, 2], [1, 1]),
            ([1, 2, 9, 9], [3, 3], [1, 1], [1, 1]),
            ([1, 3, 9, 13], [4, 3], [3, 2], [2, 1]),
            ([1, 2, 8, 8], [2, 2], [2, 2], [0, 0]),
            ([1, 1, 2, 3], [3, 3], [2, 2], [1, 1]),
        ];
        for (xs, k, s, p) in cases {
            let n = xs.iter().product();
            let mut v: Vec<f32> = host_values(n, 5, 3.0).iter().map(|x| x.round()).collect();
            v[0] = -0.0;
            v[n / 3] = f32::NAN;
            v[n / 2] = f32::NEG_INFINITY;
            v[n - 1] = f32::INFINITY;
            let x = Tensor::<4>::from_data(TensorData::new(v, xs), &device);
            let options = MaxPoolOptions::new(k).with_stride(s).with_padding(p);
            let (y, dx) = with_grad(max_pool2d, &x, &options);
            let (y_burn, dx_burn) = with_grad(burn::tensor::module::max_pool2d, &x, &options);
            let same = |a: &[u32], b: &[u32]| {
                a.iter().zip(b).all(|(&a, &b)| {
                    a == b || (f32::from_bits(a).is_nan() && f32::from_bits(b).is_nan())
                })
            };
            assert!(same(&y, &y_burn), "output x{xs:?} k{k:?} s{s:?} p{p:?}");
            assert_eq!(dx, dx_burn, "gradient x{xs:?} k{k:?} s{s:?} p{p:?}");
        }
        // Without a tracked gradient the autodiff path gives the same values.
        let x = values([1, 2, 9, 9], 3, 1.0, &device);
        let options = MaxPoolOptions::new([3, 3]).with_stride([2, 2]).with_padding([1, 1]);
        let ours = max_pool2d(x.clone(), options.clone());
        assert_eq!(bits(ours), bits(burn::tensor::module::max_pool2d(x, options)));
    }

    #[test]
    fn other_cases_are_left_to_burn() {
        // Dilation and ceil mode give burn's results through burn's operation.
        let flex = Device::flex();
        let x = values([1, 2, 9, 9], 3, 1.0, &flex);
        for options in [
            MaxPoolOptions::new([3, 3]).with_dilation([2, 2]),
            MaxPoolOptions::new([2, 2]).with_ceil_mode(true),
        ] {
            let ours = max_pool2d(x.clone(), options.clone());
            assert_eq!(bits(ours), bits(burn::tensor::module::max_pool2d(x.clone(), options)));
        }
    }
}
