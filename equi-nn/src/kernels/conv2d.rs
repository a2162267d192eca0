//! `conv2d` with a training backward built from matrix products and forward convolutions.
//!
//! burn 0.22 differentiates `conv2d` with a transposed convolution for the input gradient and a
//! convolution with batch and channels swapped for the weight gradient. Here, on flex and ndarray and for layers of at least [`PRODUCTS_FROM`]
//! multiply-adds, for `y = x * w` (`x: [B, C_in, H, W]`, `w: [C_out, C_in, k_h, k_w]`):
//! - input gradient (stride 1, dilation 1, one group): `dx = dy * flip(w)^T`, a forward
//!   convolution with padding `k - 1 - p`, the filter flipped in space and its channels swapped;
//! - weight gradient (one group): `dw = dy [C_out, n H'W'] x cols^T [n H'W', C_in k_h k_w]`, one
//!   matrix product per chunk of `n` images over their im2col patches (on flex f32 built on the
//!   host by [`weight_grad`](mod@weight_grad), without burn's permutes and copies), and on flex
//!   f32 for most layers whose forward is Winograd's, [`winograd::conv2d_weight_grad`].
//!
//! Smaller layers and other cases keep burn's backward, computed as burn does. On flex f32 the
//! forward convolutions (the layer's, the input gradient's, the swapped one of burn's weight
//! gradient) go through [`winograd`] where it applies (3x3, stride 1, at least 64 channels in
//! and out; within three times the rounding error of the direct sum) and otherwise through
//! [`tiled_conv`] where burn-flex would take its im2col path (the same bits, cheaper copies).
//! wgpu keeps burn's `conv2d` and its autodiff.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::autodiff::NodeId;
use burn::backend::tensor::FloatTensor;
use burn::backend::{
    backend_extension, Autodiff, Backend, Dispatch, Flex, NdArray, TensorMetadata,
};
use burn::nn::conv::Conv2d;
use burn::nn::PaddingConfig2d;
use burn::tensor::ops::ConvOptions;
use burn::tensor::{DType, Shape, Slice, Tensor, TensorData};
use std::any::TypeId;

use super::{is_cpu, tiled_conv, values_of, weight_grad, winograd};

/// Below about 2^30 multiply-adds (the CPU preset's layers at batch 16: 4e7 to 5e7) burn's
/// backward is as fast or faster: the products' copies cost more than they save there. The
/// paper's encoder at batch 64 (1.6e9 to 1.2e10 per layer) is 1.2-1.3x faster with them.
pub const PRODUCTS_FROM: usize = 1 << 30;

/// Floats one im2col chunk may hold (16 MiB): the weight gradient builds patches for as many
/// images at a time as fit, at least one.
const COLS_BUDGET: usize = 4 << 20;

/// The convolution as a backend operation whose autodiff backward is `input_grad` and
/// `weight_grad` from [`PRODUCTS_FROM`] multiply-adds on, burn's arithmetic below.
#[backend_extension(Flex, NdArray, Autodiff)]
pub trait Conv2dBackward: Backend {
    /// `[B, C_in, H, W] * [C_out, C_in, k_h, k_w] -> [B, C_out, H', W']`, differentiated
    /// with the products where `products`.
    fn conv2d_cpu(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        options: ConvOptions<2>,
        _products: bool,
    ) -> FloatTensor<Self> {
        forward::<Self>(x, weight, None, options)
    }

    /// The same plus `bias [C_out]`.
    fn conv2d_cpu_bias(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        options: ConvOptions<2>,
        _products: bool,
    ) -> FloatTensor<Self> {
        forward::<Self>(x, weight, Some(bias), options)
    }
}

impl Conv2dBackward for Flex {}
impl Conv2dBackward for NdArray {}

/// burn's `conv2d`, through [`tiled_conv`] where burn-flex takes its im2col path for f32 (the
/// same bits, cheaper copies).
fn forward<B: Backend>(
    x: FloatTensor<B>,
    weight: FloatTensor<B>,
    bias: Option<FloatTensor<B>>,
    options: ConvOptions<2>,
) -> FloatTensor<B> {
    let (xs, ws) = (x.shape().dims::<4>(), weight.shape().dims::<4>());
    let flex = TypeId::of::<B>() == TypeId::of::<Flex>() && x.dtype() == DType::F32;
    let kernel = if flex && winograd::applies(xs, ws, &options) {
        winograd::conv2d
    } else if flex && tiled_conv::takes_tiled_path(xs, ws, &options) {
        tiled_conv::conv2d
    } else {
        return B::conv2d(x, weight, bias, options);
    };
    let device = x.device();
    let (xv, wv, bv) =
        (values_of::<B>(&x), values_of::<B>(&weight), bias.as_ref().map(values_of::<B>));
    let y = kernel(&xv, xs, &wv, ws, bv.as_deref(), &options);
    let [ho, wo] = tiled_conv::out_hw(xs, ws, &options);
    B::float_from_data(TensorData::new(y, Shape::new([xs[0], ws[0], ho, wo])), &device)
}

#[derive(Debug)]
struct Conv2dCpu;

#[derive(Debug)]
struct Conv2dCpuBias;

/// The state of both: the input, the filter, the options and whether to use the products.
type State = (NodeId, NodeId, ConvOptions<2>, bool);

/// `dx` and `dw` of one convolution into `grads`.
fn backward_x_w<B: Backend>(
    [node_x, node_weight]: [Option<NodeId>; 2],
    (x, weight, options, products): (FloatTensor<B>, FloatTensor<B>, ConvOptions<2>, bool),
    grad: FloatTensor<B>,
    grads: &mut Gradients,
) {
    if let Some(id) = node_x {
        let dx = if products {
            input_grad::<B>(x.clone(), weight.clone(), grad.clone(), options.clone())
        } else {
            B::conv2d_x_backward(x.clone(), weight.clone(), grad.clone(), options.clone())
        };
        grads.register::<B>(id, dx);
    }
    if let Some(id) = node_weight {
        let dw = if products {
            weight_grad::<B>(x, weight, grad, options)
        } else {
            burns_weight_grad::<B>(x, weight, grad, options)
        };
        grads.register::<B>(id, dw);
    }
}

impl<B: Backend> Backward<B, 2> for Conv2dCpu {
    type State = State;

    fn backward(self, ops: Ops<State, 2>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let grad = grads.consume::<B>(&ops.node);
        let (x_state, weight_state, options, products) = ops.state;
        let x = checkpointer.retrieve_node_output(x_state);
        let weight = checkpointer.retrieve_node_output(weight_state);
        let ids = ops.parents.map(|n| n.map(|n| n.id));
        backward_x_w::<B>(ids, (x, weight, options, products), grad, grads);
    }
}

impl<B: Backend> Backward<B, 3> for Conv2dCpuBias {
    type State = (State, NodeId);

    fn backward(
        self,
        ops: Ops<Self::State, 3>,
        grads: &mut Gradients,
        checkpointer: &mut Checkpointer,
    ) {
        let [node_x, node_weight, node_bias] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let ((x_state, weight_state, options, products), bias_state) = ops.state;
        let x: FloatTensor<B> = checkpointer.retrieve_node_output(x_state);
        let weight = checkpointer.retrieve_node_output(weight_state);
        let bias = checkpointer.retrieve_node_output(bias_state);
        let ids = [node_x.map(|n| n.id), node_weight.map(|n| n.id)];
        backward_x_w::<B>(ids, (x.clone(), weight, options, products), grad.clone(), grads);
        if let Some(node) = node_bias {
            grads.register::<B>(node.id, B::conv2d_bias_backward(x, bias, grad));
        }
    }
}

impl<B: Backend, C: CheckpointStrategy> Conv2dBackward for Autodiff<B, C> {
    fn conv2d_cpu(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        options: ConvOptions<2>,
        products: bool,
    ) -> FloatTensor<Self> {
        let y =
            forward::<B>(x.primitive().clone(), weight.primitive().clone(), None, options.clone());
        match Conv2dCpu.prepare::<C>([x.node(), weight.node()]).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let state = (prep.checkpoint(&x), prep.checkpoint(&weight), options, products);
                prep.finish(state, y)
            }
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }

    fn conv2d_cpu_bias(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        options: ConvOptions<2>,
        products: bool,
    ) -> FloatTensor<Self> {
        let (xp, wp, bp) =
            (x.primitive().clone(), weight.primitive().clone(), bias.primitive().clone());
        let y = forward::<B>(xp, wp, Some(bp), options.clone());
        let nodes = [x.node(), weight.node(), bias.node()];
        match Conv2dCpuBias.prepare::<C>(nodes).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let state = (
                    (prep.checkpoint(&x), prep.checkpoint(&weight), options, products),
                    prep.checkpoint(&bias),
                );
                prep.finish(state, y)
            }
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }
}

/// burn's weight gradient (`conv2d_weight_backward`): for one group the convolution of the
/// input with the output gradient, batch and channels swapped, through [`forward`].
fn burns_weight_grad<B: Backend>(
    x: FloatTensor<B>,
    weight: FloatTensor<B>,
    grad: FloatTensor<B>,
    options: ConvOptions<2>,
) -> FloatTensor<B> {
    let symmetric = options.padding.iter().all(|&(a, b)| a == b);
    if options.groups != 1 || !symmetric {
        return B::conv2d_weight_backward(x, weight, grad, options);
    }
    let shape = weight.shape();
    let swapped = ConvOptions::new(
        options.dilation,
        [options.padding[0].0, options.padding[1].0],
        options.stride,
        1,
    );
    let dw =
        forward::<B>(B::float_swap_dims(x, 0, 1), B::float_swap_dims(grad, 0, 1), None, swapped);
    let dw = B::float_swap_dims(dw, 0, 1);
    if dw.shape() == shape {
        return dw;
    }
    let slices: Vec<Slice> = (0..4).map(|i| Slice::from(0..shape[i])).collect();
    B::float_slice(dw, &slices)
}

/// `dx = dy * flip(w)^T` with padding `k - 1 - p` where that is burn's stride-1 convolution;
/// burn's transposed convolution otherwise.
fn input_grad<B: Backend>(
    x: FloatTensor<B>,
    weight: FloatTensor<B>,
    grad: FloatTensor<B>,
    options: ConvOptions<2>,
) -> FloatTensor<B> {
    let [_, _, kh, kw] = weight.shape().dims();
    let k = [kh, kw];
    let plain = options.stride == [1, 1] && options.dilation == [1, 1] && options.groups == 1;
    let fits = (0..2).all(|i| {
        let (begin, end) = options.padding[i];
        begin < k[i] && end < k[i]
    });
    if !(plain && fits) {
        return B::conv2d_x_backward(x, weight, grad, options);
    }
    let flipped = B::float_flip(B::float_swap_dims(weight, 0, 1), &[2, 3]);
    // A padding of (p_begin, p_end) in the forward is (k-1-p_begin, k-1-p_end) here.
    let back = ConvOptions {
        stride: [1, 1],
        padding: [0, 1].map(|i| (k[i] - 1 - options.padding[i].0, k[i] - 1 - options.padding[i].1)),
        dilation: [1, 1],
        groups: 1,
    };
    forward::<B>(grad, flipped, None, back)
}

/// `dw[o, c, i, j] = sum_{b, y, x} dy[b, o, y, x] x_pad[b, c, s y + d i, s x + d j]`: on flex
/// f32 by Winograd's transforms where [`winograd::grad_applies`] ([`winograd::conv2d_weight_grad`]),
/// otherwise one matrix product per chunk of images ([`weight_grad`](mod@weight_grad)); burn's
/// backward for grouped convolutions and empty batches.
fn weight_grad<B: Backend>(
    x: FloatTensor<B>,
    weight: FloatTensor<B>,
    grad: FloatTensor<B>,
    options: ConvOptions<2>,
) -> FloatTensor<B> {
    let batch = x.shape().dims::<4>()[0];
    if options.groups != 1 || batch == 0 {
        return B::conv2d_weight_backward(x, weight, grad, options);
    }
    if TypeId::of::<B>() == TypeId::of::<Flex>() && x.dtype() == DType::F32 {
        let (xs, ws, gs) = (x.shape().dims(), weight.shape().dims(), grad.shape().dims());
        let (xv, gv) = (values_of::<B>(&x), values_of::<B>(&grad));
        let dw = if winograd::grad_applies(xs, ws, &options) {
            winograd::conv2d_weight_grad(&xv, xs, &gv, gs, &options)
        } else {
            weight_grad::conv2d_weight_grad(&xv, xs, &gv, gs, ws, &options)
        };
        return B::float_from_data(TensorData::new(dw, Shape::new(ws)), &x.device());
    }
    let [c_out, c_in, kh, kw] = weight.shape().dims();
    let [_, _, ho, wo] = grad.shape().dims();
    let padding = options.padding;
    let x = if padding.iter().any(|&(a, b)| a + b > 0) {
        let pads = [(0, 0), (0, 0), padding[0], padding[1]];
        B::float_pad(x, &pads, burn::tensor::ops::PadMode::Constant(0.0))
    } else {
        x
    };
    let [s, d] = [options.stride, options.dilation];
    // Channels first, so that a chunk's patches and gradient are [C, n H'W'] matrices.
    let x = B::float_permute(x, &[1, 0, 2, 3]);
    let grad = B::float_permute(grad, &[1, 0, 2, 3]);
    let cols_per_image = c_in * kh * kw * ho * wo;
    let chunk = (COLS_BUDGET / cols_per_image.max(1)).clamp(1, batch);
    let mut total: Option<FloatTensor<B>> = None;
    for start in (0..batch).step_by(chunk) {
        let n = chunk.min(batch - start);
        let images = Slice::from(start..start + n);
        let mut patches = Vec::with_capacity(kh * kw);
        for i in 0..kh {
            for j in 0..kw {
                let row = Slice::new(
                    (d[0] * i) as isize,
                    Some((d[0] * i + s[0] * (ho - 1) + 1) as isize),
                    s[0] as isize,
                );
                let col = Slice::new(
                    (d[1] * j) as isize,
                    Some((d[1] * j + s[1] * (wo - 1) + 1) as isize),
                    s[1] as isize,
                );
                let patch = B::float_slice(x.clone(), &[Slice::from(..), images, row, col]);
                patches.push(B::float_reshape(patch, Shape::new([c_in, 1, n * ho * wo])));
            }
        }
        // [C_in, k_h k_w, n H'W'] -> [C_in k_h k_w, n H'W']: the row order of the filter.
        let cols =
            B::float_reshape(B::float_cat(patches, 1), Shape::new([c_in * kh * kw, n * ho * wo]));
        let dy = B::float_slice(
            grad.clone(),
            &[Slice::from(..), images, Slice::from(..), Slice::from(..)],
        );
        let dy = B::float_reshape(dy, Shape::new([c_out, n * ho * wo]));
        let part = B::float_matmul(dy, B::float_swap_dims(cols, 0, 1));
        total = Some(match total {
            Some(t) => B::float_add(t, part),
            None => part,
        });
    }
    let total = total.expect("a convolution's batch is not empty");
    B::float_reshape(total, Shape::new([c_out, c_in, kh, kw]))
}

/// burn's `conv2d` (`[B, C_in, H, W] -> [B, C_out, H', W']`, bias `[C_out]`). On flex and
/// ndarray it is differentiated with `input_grad` and `weight_grad` from [`PRODUCTS_FROM`]
/// multiply-adds on and with burn's arithmetic below; on flex f32 its im2col path is
/// [`tiled_conv`]'s, the same bits with cheaper copies, in the forward and the weight gradient.
pub fn conv2d(
    x: Tensor<4>,
    weight: Tensor<4>,
    bias: Option<Tensor<1>>,
    options: ConvOptions<2>,
) -> Tensor<4> {
    if !is_cpu(&x.device()) {
        return burn::tensor::module::conv2d(x, weight, bias, options);
    }
    let products = multiply_adds(&x.dims(), &weight.dims(), &options) >= PRODUCTS_FROM;
    cpu_conv2d(x, weight, bias, options, products)
}

/// [`conv2d`] on a CPU backend, differentiated with the products where `products`.
fn cpu_conv2d(
    x: Tensor<4>,
    weight: Tensor<4>,
    bias: Option<Tensor<1>>,
    options: ConvOptions<2>,
    products: bool,
) -> Tensor<4> {
    let (x, weight) = (x.into_dispatch(), weight.into_dispatch());
    Tensor::<4>::from_dispatch(match bias {
        Some(b) => <Dispatch as Conv2dBackward>::conv2d_cpu_bias(
            x,
            weight,
            b.into_dispatch(),
            options,
            products,
        ),
        None => <Dispatch as Conv2dBackward>::conv2d_cpu(x, weight, options, products),
    })
}

/// Multiply-adds of the forward: `B C_out H' W' (C_in / groups) k_h k_w`.
fn multiply_adds(x: &[usize; 4], weight: &[usize; 4], options: &ConvOptions<2>) -> usize {
    let out = |i: usize| {
        let (begin, end) = options.padding[i];
        let span = options.dilation[i] * (weight[2 + i] - 1) + 1;
        (x[2 + i] + begin + end).saturating_sub(span) / options.stride[i] + 1
    };
    x[0] * weight.iter().product::<usize>() * out(0) * out(1)
}

/// `conv.forward(x)` through [`conv2d`] for explicit or no padding (the same output, this
/// module's CPU backward); burn's `forward` for `Same` padding.
pub fn forward_conv2d(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    let Some(options) = options_of(conv) else {
        return conv.forward(x);
    };
    conv2d(x, conv.weight.val(), conv.bias.as_ref().map(|b| b.val()), options)
}

/// `conv`'s stride, padding, dilation and groups as options (`None` for `Same` padding, whose
/// sides depend on the input).
pub(crate) fn options_of(conv: &Conv2d) -> Option<ConvOptions<2>> {
    let padding = match conv.padding {
        PaddingConfig2d::Explicit(top, left, bottom, right) => [(top, bottom), (left, right)],
        PaddingConfig2d::Valid => [(0, 0); 2],
        PaddingConfig2d::Same => return None,
    };
    Some(ConvOptions::new_with_padding(conv.stride, padding, conv.dilation, conv.groups))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::testing::{differing_bits, max_rel, values};
    use burn::tensor::Device;

    /// Output, input gradient, weight gradient and bias gradient of `conv` for a fixed loss.
    fn run(
        conv: fn(Tensor<4>, Tensor<4>, Option<Tensor<1>>, ConvOptions<2>) -> Tensor<4>,
        shapes: ([usize; 4], [usize; 4]),
        options: ConvOptions<2>,
        device: &Device,
    ) -> [Vec<f32>; 4] {
        let (xs, ws) = shapes;
        let x = values(xs, 1, 1.0, device).require_grad();
        let w = values(ws, 2, 0.5, device).require_grad();
        let b = values([ws[0]], 3, 1.0, device).require_grad();
        let y = conv(x.clone(), w.clone(), Some(b.clone()), options);
        // A loss whose gradient differs per output element.
        let probe = values(y.dims(), 4, 1.0, device);
        let grads = (y.clone() * probe).sum().backward();
        let vec = |t: Tensor<4>| t.into_data().try_to_vec::<f32>().unwrap();
        [
            vec(y),
            vec(x.grad(&grads).unwrap()),
            vec(w.grad(&grads).unwrap()),
            b.grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap(),
        ]
    }

    #[test]
    fn products_backward_equals_burns_backward() {
        let cases = [
            // (input, weight, stride, padding, dilation, groups)
            ([2, 3, 9, 9], [4, 3, 3, 3], 1, 1, 1, 1),
            ([3, 2, 10, 8], [5, 2, 5, 5], 1, 2, 1, 1),
            ([2, 4, 7, 7], [3, 4, 1, 1], 1, 0, 1, 1),
            ([2, 3, 11, 11], [4, 3, 3, 3], 2, 1, 1, 1),
            ([1, 2, 12, 12], [2, 2, 3, 3], 1, 2, 2, 1),
            ([2, 4, 8, 8], [4, 2, 3, 3], 1, 1, 1, 2),
            ([2, 3, 9, 9], [4, 3, 3, 3], 1, 0, 1, 1),
            // 16 x 5 x 5 x 100 x 100 = 4M patch values per image: one image per chunk.
            ([3, 16, 100, 100], [4, 16, 5, 5], 1, 2, 1, 1),
            // Winograd's forward, input gradient and filter gradient on flex.
            ([2, 64, 11, 10], [72, 64, 3, 3], 1, 1, 1, 1),
        ];
        let devices = [Device::flex().autodiff(), Device::ndarray().autodiff()];
        for device in devices {
            for (xs, ws, s, p, d, g) in cases {
                let options = ConvOptions::new([s; 2], [p; 2], [d; 2], g);
                let products = |x, w, b, o| cpu_conv2d(x, w, b, o, true);
                let ours = run(products, (xs, ws), options.clone(), &device);
                let burns = run(burn::tensor::module::conv2d, (xs, ws), options, &device);
                for (name, (a, b)) in ["output", "input grad", "weight grad", "bias grad"]
                    .iter()
                    .zip(ours.iter().zip(&burns))
                {
                    let e = max_rel(a, b);
                    assert!(
                        e < 1e-5,
                        "{device:?} x{xs:?} w{ws:?} s{s} p{p} d{d} g{g}: {name} differs by {e:e}"
                    );
                }
            }
        }
    }

    #[test]
    fn small_layers_train_with_burns_bits_on_flex() {
        let device = Device::flex().autodiff();
        let cases = [
            // The CPU preset's encoder at batch 4: 3x3 blocks, the stem, a 1x1 shortcut, a
            // strided layer and a dilated one.
            ([4, 16, 40, 40], [16, 16, 3, 3], 1, 1, 1),
            ([4, 32, 10, 10], [64, 32, 3, 3], 1, 1, 1),
            ([4, 3, 40, 40], [16, 3, 5, 5], 1, 2, 1),
            ([4, 16, 20, 20], [32, 16, 1, 1], 1, 0, 1),
            ([2, 5, 13, 11], [6, 5, 3, 3], 2, 1, 1),
            ([2, 5, 12, 12], [6, 5, 3, 3], 1, 2, 2),
        ];
        for (xs, ws, s, p, d) in cases {
            let options = ConvOptions::new([s; 2], [p; 2], [d; 2], 1);
            assert!(multiply_adds(&xs, &ws, &options) < PRODUCTS_FROM);
            let ours = run(conv2d, (xs, ws), options.clone(), &device);
            let burns = run(burn::tensor::module::conv2d, (xs, ws), options, &device);
            for (name, (a, b)) in ["output", "input grad", "weight grad", "bias grad"]
                .iter()
                .zip(ours.iter().zip(&burns))
            {
                assert_eq!(differing_bits(a, b), 0, "x{xs:?} w{ws:?} s{s} p{p} d{d}: {name}");
            }
        }
    }

    #[test]
    fn a_burn_conv2d_module_gives_its_own_output() {
        use burn::nn::conv::Conv2dConfig;
        let device = Device::flex().autodiff();
        for (stride, padding) in [
            (1, PaddingConfig2d::Explicit(1, 1, 1, 1)),
            (2, PaddingConfig2d::Explicit(3, 3, 3, 3)),
            (1, PaddingConfig2d::Same),
        ] {
            let conv = Conv2dConfig::new([3, 5], [3, 3])
                .with_stride([stride; 2])
                .with_padding(padding)
                .init(&device);
            let x = values([2, 3, 10, 10], 5, 1.0, &device);
            let a = conv.forward(x.clone()).into_data().try_to_vec::<f32>().unwrap();
            let b = forward_conv2d(&conv, x).into_data().try_to_vec::<f32>().unwrap();
            assert_eq!(a.len(), b.len());
            assert!(max_rel(&b, &a) < 1e-6, "stride {stride}: {:e}", max_rel(&b, &a));
        }
    }

    #[test]
    fn small_convolutions_keep_burns_backward() {
        let options = ConvOptions::new([1; 2], [1; 2], [1; 2], 1);
        // The CPU preset's widest layer at batch 16 and the paper's 64 -> 64 layer at batch 64.
        assert_eq!(multiply_adds(&[16, 16, 36, 36], &[16, 16, 3, 3], &options), 47_775_744);
        assert!(multiply_adds(&[16, 16, 36, 36], &[16, 16, 3, 3], &options) < PRODUCTS_FROM);
        assert_eq!(multiply_adds(&[64, 64, 72, 72], &[64, 64, 3, 3], &options), 12_230_590_464);
        let strided = ConvOptions::new([2; 2], [3; 2], [1; 2], 1);
        // torchvision's stem: 76 px -> 38 px.
        assert_eq!(multiply_adds(&[1, 3, 76, 76], &[64, 3, 7, 7], &strided), 64 * 3 * 49 * 38 * 38);
    }
}
