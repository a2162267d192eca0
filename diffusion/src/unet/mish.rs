//! Mish, `y = x tanh(softplus(x))`, as one fused operation, forward and backward, on the CPU
//! backends, with burn's arithmetic to the last bit.
//!
//! burn composes Mish of nine tensor operations (softplus with its overflow mask, tanh, a
//! product) and differentiates each one, recomputing `exp` and `tanh` in the backward. Here
//! the forward is one pass that keeps `e = exp(min(x, 20))` and `t = tanh(softplus(x))`, and the backward
//! one pass: `dx = dy t + dy x (1 - t²) e / (1 + e)` (for `x > 20`, where softplus is `x`,
//! `dx = dy t + dy x (1 - t²)`). Every product and sum is the one burn's autodiff evaluates, in
//! the same order, so on flex the output and the input gradient are bit for bit burn's (tested;
//! ndarray's own `exp`, `log1p` and `tanh` differ in the last bit): a model trains to the same
//! weights with either. The gradient is bit for bit burn's only where
//! Mish's input has no other consumer (burn adds the parts of its gradient one at a time);
//! [`mish`] is meant for such inputs, e.g. a normalisation's output. wgpu and non-f32 tensors
//! keep burn's `mish`.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::Dispatch;
use burn::backend::{backend_extension, Autodiff, Backend, Flex, NdArray, TensorMetadata};
use burn::tensor::{DType, Shape, Tensor, TensorData};
use equi_nn::group_norm::host;

/// Above this input burn's softplus returns `x` itself (its default threshold).
const THRESHOLD: f32 = 20.0;

/// Mish as a backend operation (see the module docs).
#[backend_extension(Flex, NdArray, Autodiff)]
pub trait MishFused: Backend {
    /// `x tanh(softplus(x))`, element-wise.
    fn mish_fused(x: FloatTensor<Self>) -> FloatTensor<Self> {
        let (shape, device) = (x.shape(), x.device());
        let (y, _, _) = forward(&host::<Self>(x));
        Self::float_from_data(TensorData::new(y, shape), &device)
    }
}

impl MishFused for Flex {}
impl MishFused for NdArray {}

/// `(y, e, t)`: the output, `exp(min(x, 20))` and `tanh(softplus(x))`, as burn computes them.
fn forward(x: &[f32]) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let (mut y, mut e, mut t) =
        (Vec::with_capacity(x.len()), Vec::with_capacity(x.len()), Vec::with_capacity(x.len()));
    for &v in x {
        let saturated = v > THRESHOLD;
        let ev = (if saturated { THRESHOLD } else { v }).exp();
        let tv = (if saturated { v } else { ev.ln_1p() }).tanh();
        y.push(v * tv);
        e.push(ev);
        t.push(tv);
    }
    (y, e, t)
}

/// `dx` from the output gradient, the input and the forward's `e` and `t`, in burn's order:
/// `dy t` plus, through softplus, `((dy x)(1 - t²)) (1 / (e + 1)) e`.
fn backward(dy: &[f32], x: &[f32], e: &[f32], t: &[f32]) -> Vec<f32> {
    dy.iter()
        .zip(x)
        .zip(e.iter().zip(t))
        .map(|((&d, &v), (&ev, &tv))| {
            let through_product = d * tv;
            let through_tanh = (d * v) * (-(tv * tv) + 1.0);
            // The `0.0 +` are the zeros burn's masks add (the softplus branch not taken); they
            // keep the sign of a zero gradient burn's.
            if v > THRESHOLD {
                0.0 + (through_tanh + through_product)
            } else {
                ((through_tanh * (1.0 / (ev + 1.0))) * ev) + (0.0 + through_product)
            }
        })
        .collect()
}

#[derive(Debug)]
struct MishBackward;

/// What the backward needs: the input, `e`, `t` and the shape.
type State = (Vec<f32>, Vec<f32>, Vec<f32>, Shape);

impl<B: Backend> Backward<B, 1> for MishBackward {
    type State = State;

    fn backward(self, ops: Ops<State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let device = grad.device();
        let (x, e, t, shape) = ops.state;
        if let Some(node) = node_x {
            let dx = backward(&host::<B>(grad), &x, &e, &t);
            grads.register::<B>(node.id, B::float_from_data(TensorData::new(dx, shape), &device));
        }
    }
}

impl<B: Backend, C: CheckpointStrategy> MishFused for Autodiff<B, C> {
    fn mish_fused(x: FloatTensor<Self>) -> FloatTensor<Self> {
        let prep = MishBackward.prepare::<C>([x.node()]).compute_bound().stateful();
        let shape = x.shape();
        let x = x.into_primitive();
        let device = x.device();
        let xs = host::<B>(x);
        let (y, e, t) = forward(&xs);
        let y = B::float_from_data(TensorData::new(y, shape.clone()), &device);
        match prep {
            OpsKind::Tracked(prep) => prep.finish((xs, e, t, shape), y),
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }
}

/// `mish(x)`, fused on flex and ndarray for f32, burn's composition elsewhere; meant for an
/// input that Mish alone consumes (see the module docs).
pub fn mish<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if equi_nn::conv2d::is_cpu(&x.device()) && x.dtype() == DType::F32 {
        Tensor::from_dispatch(<Dispatch as MishFused>::mish_fused(x.into_dispatch()))
    } else {
        burn::tensor::activation::mish(x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    /// Output and input gradient of `f` on values spanning both sides of the threshold, for a
    /// loss whose gradient differs per element.
    fn run(f: fn(Tensor<3>) -> Tensor<3>, device: &Device) -> [Vec<u32>; 2] {
        // Fixed values (not the device's generator, which tests running at once share): x over
        // [-30, 30) with 20 itself last, a probe over [-1, 1).
        let spread = |n: usize, k: f64, lo: f32, hi: f32| -> Vec<f32> {
            (0..n).map(|i| lo + (hi - lo) * ((i as f64 * k).fract() as f32)).collect()
        };
        let mut xs = spread(615, 0.618_034, -30.0, 30.0);
        xs[614] = THRESHOLD;
        let tensor = |v: Vec<f32>| Tensor::<3>::from_data(TensorData::new(v, [3, 5, 41]), device);
        let x = tensor(xs).require_grad();
        let probe = tensor(spread(615, 0.414_214, -1.0, 1.0));
        let y = f(x.clone());
        let grads = (y.clone() * probe).sum().backward();
        let bits = |t: Tensor<3>| {
            t.into_data().try_to_vec::<f32>().unwrap().iter().map(|v| v.to_bits()).collect()
        };
        [bits(y), bits(x.grad(&grads).unwrap())]
    }

    /// Over output and input gradient: values whose bits differ from burn's, and the largest
    /// difference relative to `max(|burn's|, 1)`.
    fn against_burn(device: &Device) -> (usize, f32) {
        let (fused, burn) =
            (run(mish::<3>, device), run(burn::tensor::activation::mish::<3>, device));
        let pairs = fused.iter().flatten().zip(burn.iter().flatten());
        pairs.fold((0, 0f32), |(n, worst), (&p, &q)| {
            let (a, b) = (f32::from_bits(p), f32::from_bits(q));
            (n + usize::from(p != q), worst.max((a - b).abs() / b.abs().max(1.0)))
        })
    }

    #[test]
    fn fused_mish_is_burns_bit_for_bit_on_flex() {
        let (differ, worst) = against_burn(&Device::flex().autodiff());
        assert_eq!(differ, 0, "{differ} of 1230 values differ (by up to {worst})");
    }

    #[test]
    fn fused_mish_matches_burn_on_ndarray() {
        // ndarray's exp, log1p and tanh round differently from Rust's, in the last bit.
        let (_, worst) = against_burn(&Device::ndarray().autodiff());
        assert!(worst <= 1e-5, "differs by {worst}");
    }

    #[test]
    fn dropping_the_softplus_path_is_caught() {
        // The gradient without the part through softplus is off by up to |dy| x sigmoid(x):
        // the comparison above would fail on it.
        let (x, dy) = (vec![0.5f32, -1.0, 2.0], vec![1.0f32; 3]);
        let (_, e, t) = forward(&x);
        let full = backward(&dy, &x, &e, &t);
        for ((&g, &tv), &v) in full.iter().zip(&t).zip(&x) {
            let sigmoid = 1.0 / (1.0 + (-v).exp());
            let expected = tv + v * (1.0 - tv * tv) * sigmoid;
            assert!((g - expected).abs() < 1e-6, "{g} against the closed form {expected}");
            assert!((g - tv).abs() > 1e-2, "the softplus path adds {}", g - tv);
        }
    }
}
