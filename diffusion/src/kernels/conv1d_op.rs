//! [`MatmulConv1d`](super::MatmulConv1d)'s product as one differentiable CPU operation.
//!
//! `y[b, o, t] = bias[o] + (W' @ cols)[o, b T' + t]`, with `W': [O, C k]` and
//! `cols[i k + j, b T' + t] = x_pad[b, i, s t + j]` for `x: [B, C, T]` (`x_pad`: `x` with
//! `upsample` zeros between samples and `left`/`right` zeros at the ends).
//!
//! Built from burn ops, the columns take a concatenation with zeros, `k` slices, a stack and two
//! reshapes, and the output a strided bias add, each a copy in the forward and again in the
//! backward. Here the columns are one gather on the host and the output one pass; the product
//! is burn's matmul, and the backward is burn's two products, as its matmul backward computes
//! them (`dW' = dY' cols^T`, `dcols = W'^T dY'` with `dY'[o, b T' + t] = dY[b, o, t]`), one
//! scatter-add of `dcols` into `dx` and `dbias[o] = sum_{b, t} dY[b, o, t]`.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::autodiff::NodeId;
use burn::backend::tensor::FloatTensor;
use burn::backend::{
    backend_extension, Autodiff, Backend, Dispatch, Flex, NdArray, TensorMetadata,
};
use burn::tensor::{Shape, Tensor, TensorData};
use equi_nn::kernels::host;

/// Where the columns read the input: kernel `k`, stride `s`, zeros at the ends and between
/// samples.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Geometry {
    /// Kernel size `k`.
    pub kernel: usize,
    /// Stride `s`.
    pub stride: usize,
    /// Zeros before the first sample.
    pub left: usize,
    /// Zeros after the last sample.
    pub right: usize,
    /// Zeros between samples (`stride - 1` of a transposed convolution).
    pub upsample: usize,
}

impl Geometry {
    /// The upsampled length and the output length `T'` of an input of length `t`.
    pub(crate) fn lengths(&self, t: usize) -> (usize, usize) {
        let spread = t * (self.upsample + 1) - self.upsample;
        (spread, (spread + self.left + self.right - self.kernel) / self.stride + 1)
    }

    /// The output steps that column row `j` reads inside the spread input, `s t + j - left` in
    /// `0..spread`.
    fn steps(&self, j: usize, t_out: usize, spread: usize) -> std::ops::Range<usize> {
        let s = self.stride;
        let lo = self.left.saturating_sub(j).div_ceil(s);
        let hi = match (spread + self.left).checked_sub(j + 1) {
            Some(last) => (last / s + 1).min(t_out),
            None => 0,
        };
        lo..hi.max(lo)
    }

    /// Calls `f(t, u)` for every output step `t` that column row `j` reads from input sample
    /// `u` (a spread position between samples reads a zero and is skipped).
    fn for_each_read(
        &self,
        j: usize,
        t_out: usize,
        spread: usize,
        mut f: impl FnMut(usize, usize),
    ) {
        let step = self.upsample + 1;
        for t in self.steps(j, t_out, spread) {
            let p = self.stride * t + j - self.left;
            if p.is_multiple_of(step) {
                f(t, p / step);
            }
        }
    }

    /// Whether a column row is a plain shifted copy of the input (stride 1, no spreading).
    fn shifted_copy(&self) -> bool {
        self.stride == 1 && self.upsample == 0
    }
}

/// The operation on the CPU backends (flex, ndarray) and their autodiff.
#[backend_extension(Flex, NdArray, Autodiff)]
pub trait MatmulConv1dBackend: Backend {
    /// `x [B, C, T]`, `weight [O, C k]`, `bias [O]` -> `[B, O, T']`.
    fn matmul_conv1d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        geometry: Geometry,
    ) -> FloatTensor<Self> {
        forward::<Self>(x, weight, bias, geometry).0
    }
}

impl MatmulConv1dBackend for Flex {}
impl MatmulConv1dBackend for NdArray {}

/// The output and the columns (kept for the weight gradient).
fn forward<B: Backend>(
    x: FloatTensor<B>,
    weight: FloatTensor<B>,
    bias: FloatTensor<B>,
    g: Geometry,
) -> (FloatTensor<B>, FloatTensor<B>) {
    let device = x.device();
    let [b, c, t] = x.shape().dims::<3>();
    let (spread, t_out) = g.lengths(t);
    let xv = host::<B>(x);
    let k = g.kernel;
    let n = b * t_out;
    let mut cols = vec![0f32; c * k * n];
    for (row, out) in cols.chunks_exact_mut(n).enumerate() {
        let (i, j) = (row / k, row % k);
        let steps = g.steps(j, t_out, spread);
        for (bi, out) in out.chunks_exact_mut(t_out).enumerate() {
            let src = &xv[(bi * c + i) * t..][..t];
            if g.shifted_copy() {
                let shift = steps.start + j - g.left;
                out[steps.clone()].copy_from_slice(&src[shift..shift + steps.len()]);
            } else {
                g.for_each_read(j, t_out, spread, |ti, u| out[ti] = src[u]);
            }
        }
    }
    let cols = B::float_from_data(TensorData::new(cols, Shape::new([c * k, n])), &device);
    let product = host::<B>(B::float_matmul(weight, cols.clone()));
    let bias = host::<B>(bias);
    let o = bias.len();
    let mut y = vec![0f32; b * o * t_out];
    for (bo, out) in y.chunks_exact_mut(t_out).enumerate() {
        let (bi, oi) = (bo / o, bo % o);
        let src = &product[oi * n + bi * t_out..][..t_out];
        for (v, p) in out.iter_mut().zip(src) {
            *v = p + bias[oi];
        }
    }
    (B::float_from_data(TensorData::new(y, Shape::new([b, o, t_out])), &device), cols)
}

#[derive(Debug)]
struct MatmulConv1dOp;

/// The columns, the weight's node, the geometry and the input's shape.
type State<B> = (FloatTensor<B>, NodeId, Geometry, [usize; 3]);

impl<B: Backend> Backward<B, 3> for MatmulConv1dOp {
    type State = State<B>;

    fn backward(
        self,
        ops: Ops<Self::State, 3>,
        grads: &mut Gradients,
        checkpointer: &mut Checkpointer,
    ) {
        let [node_x, node_weight, node_bias] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let (cols, weight_state, g, [b, c, t]) = ops.state;
        let device = grad.device();
        let [_, o, t_out] = grad.shape().dims::<3>();
        let n = b * t_out;
        if let Some(node) = node_bias {
            // burn's broadcast add backward: one sum over the batch and time dimensions.
            let db = B::float_reshape(B::float_sum_dims(grad.clone(), &[0, 2]), Shape::new([o]));
            grads.register::<B>(node.id, db);
        }
        let dy = host::<B>(grad);
        if node_x.is_none() && node_weight.is_none() {
            return;
        }
        let mut dy2 = vec![0f32; o * n];
        for (bo, src) in dy.chunks_exact(t_out).enumerate() {
            let (bi, oi) = (bo / o, bo % o);
            dy2[oi * n + bi * t_out..][..t_out].copy_from_slice(src);
        }
        let dy2 = B::float_from_data(TensorData::new(dy2, Shape::new([o, n])), &device);
        if let Some(node) = node_weight {
            let dw = B::float_matmul(dy2.clone(), B::float_transpose(cols));
            grads.register::<B>(node.id, dw);
        }
        if let Some(node) = node_x {
            let weight = checkpointer.retrieve_node_output(weight_state);
            let dcols = host::<B>(B::float_matmul(B::float_transpose(weight), dy2));
            let k = g.kernel;
            let (spread, _) = g.lengths(t);
            let mut dx = vec![0f32; b * c * t];
            // Kernel taps last to first: the order in which burn's autodiff adds the gradients of
            // the slices that built the columns.
            for (row, src) in dcols.chunks_exact(n).enumerate().rev() {
                let (i, j) = (row / k, row % k);
                let steps = g.steps(j, t_out, spread);
                for (bi, src) in src.chunks_exact(t_out).enumerate() {
                    let out = &mut dx[(bi * c + i) * t..][..t];
                    if g.shifted_copy() {
                        let shift = steps.start + j - g.left;
                        let dst = &mut out[shift..shift + steps.len()];
                        dst.iter_mut().zip(&src[steps.clone()]).for_each(|(d, v)| *d += v);
                    } else {
                        g.for_each_read(j, t_out, spread, |ti, u| out[u] += src[ti]);
                    }
                }
            }
            let dx = B::float_from_data(TensorData::new(dx, Shape::new([b, c, t])), &device);
            grads.register::<B>(node.id, dx);
        }
    }
}

impl<B: Backend, C: CheckpointStrategy> MatmulConv1dBackend for Autodiff<B, C> {
    fn matmul_conv1d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        geometry: Geometry,
    ) -> FloatTensor<Self> {
        let shape = x.shape().dims::<3>();
        let (xp, wp, bp) =
            (x.primitive().clone(), weight.primitive().clone(), bias.primitive().clone());
        let (y, cols) = forward::<B>(xp, wp, bp, geometry);
        let nodes = [x.node(), weight.node(), bias.node()];
        match MatmulConv1dOp.prepare::<C>(nodes).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let state = (cols, prep.checkpoint(&weight), geometry, shape);
                prep.finish(state, y)
            }
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }
}

/// `x [B, C, T]`, `weight [O, C k]`, `bias [O]` -> `[B, O, T']` on a CPU device (see the
/// module docs).
pub fn matmul_conv1d(x: Tensor<3>, weight: Tensor<2>, bias: Tensor<1>, g: Geometry) -> Tensor<3> {
    Tensor::from_dispatch(<Dispatch as MatmulConv1dBackend>::matmul_conv1d(
        x.into_dispatch(),
        weight.into_dispatch(),
        bias.into_dispatch(),
        g,
    ))
}
