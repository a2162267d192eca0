//! The autodiff half of a fused element-wise operation on the CPU backends: the forward
//! computes each output and its slope `dy/dx` in one pass over a host copy of the input, and
//! the backward is `dx = dy * slope`, one product per element. [`elu`](mod@super::elu) and the
//! U-Net's Mish are built on it.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, TensorMetadata};
use burn::tensor::{Shape, TensorData};

use super::host;

#[derive(Debug)]
struct SlopeBackward;

impl<B: Backend> Backward<B, 1> for SlopeBackward {
    /// The slope of every element and the shape.
    type State = (Vec<f32>, Shape);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let device = grad.device();
        let (slope, shape) = ops.state;
        if let Some(node) = node_x {
            let dx: Vec<f32> = host::<B>(grad).iter().zip(&slope).map(|(d, s)| d * s).collect();
            grads.register::<B>(node.id, B::float_from_data(TensorData::new(dx, shape), &device));
        }
    }
}

/// `y = f(x)` element-wise on an autodiff tensor of f32: `with_slope` gives `(y, dy/dx)` of
/// every element when a gradient is tracked, `value` gives `y` alone when none is.
pub fn slope_op<B: Backend, C: CheckpointStrategy>(
    x: FloatTensor<Autodiff<B, C>>,
    with_slope: impl FnOnce(&[f32]) -> (Vec<f32>, Vec<f32>),
    value: impl FnOnce(&[f32]) -> Vec<f32>,
) -> FloatTensor<Autodiff<B, C>> {
    let prep = SlopeBackward.prepare::<C>([x.node()]).compute_bound().stateful();
    let shape = x.shape();
    let x = x.into_primitive();
    let device = x.device();
    let xs = host::<B>(x);
    let tensor = |y: Vec<f32>| B::float_from_data(TensorData::new(y, shape.clone()), &device);
    match prep {
        OpsKind::Tracked(prep) => {
            let (y, slope) = with_slope(&xs);
            let y = tensor(y);
            prep.finish((slope, shape), y)
        }
        OpsKind::UnTracked(prep) => prep.finish(tensor(value(&xs))),
    }
}
