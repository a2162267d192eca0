//! ELU, `y = x` for `x > 0` and `alpha (e^x - 1)` otherwise, as one fused operation, forward and
//! backward, on the CPU backends.
//!
//! burn composes ELU of five tensor operations (a comparison, `exp`, two scalar operations and a
//! masked select) and differentiates each of them; here the forward is one pass that keeps
//! `e^x` where `x <= 0`, and the backward is one product per element: `dy` where `x > 0`,
//! `(dy alpha) e^x` otherwise. Both compute burn's composition bit for bit (the same `f32::exp`
//! and the same order of products; tested), except that burn's gradient is NaN above
//! `x = 88.7`, where its unused `e^x` overflows. wgpu and non-f32 tensors keep burn's `elu`.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::Dispatch;
use burn::backend::{backend_extension, Autodiff, Backend, Flex, NdArray, TensorMetadata};
use burn::tensor::{DType, Shape, Tensor, TensorData};

use crate::group_norm::host;

/// ELU as a backend operation (see the module docs).
#[backend_extension(Flex, NdArray, Autodiff)]
pub trait EluFused: Backend {
    /// `x` for `x > 0`, `alpha (e^x - 1)` otherwise, element-wise.
    fn elu_fused(x: FloatTensor<Self>, alpha: f32) -> FloatTensor<Self> {
        let (shape, device) = (x.shape(), x.device());
        let y = host::<Self>(x).iter().map(|&v| value(v, alpha)).collect();
        Self::float_from_data(TensorData::new(y, shape), &device)
    }
}

impl EluFused for Flex {}
impl EluFused for NdArray {}

/// One element, as burn computes it: `(e^v - 1) alpha` where `v <= 0`.
fn value(v: f32, alpha: f32) -> f32 {
    if v <= 0.0 {
        (v.exp() - 1.0) * alpha
    } else {
        v
    }
}

/// Marks an element with `x > 0` in the kept exponentials (`e^x` is never negative).
const POSITIVE: f32 = -1.0;

#[derive(Debug)]
struct EluBackward;

/// What the backward needs: `alpha`, `e^x` where `x <= 0` ([`POSITIVE`] elsewhere), the shape.
type State = (f32, Vec<f32>, Shape);

impl<B: Backend> Backward<B, 1> for EluBackward {
    type State = State;

    fn backward(self, ops: Ops<State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let device = grad.device();
        let (alpha, exps, shape) = ops.state;
        if let Some(node) = node_x {
            let dx: Vec<f32> = host::<B>(grad)
                .iter()
                .zip(&exps)
                .map(|(&d, &e)| if e == POSITIVE { d } else { d * alpha * e })
                .collect();
            grads.register::<B>(node.id, B::float_from_data(TensorData::new(dx, shape), &device));
        }
    }
}

impl<B: Backend, C: CheckpointStrategy> EluFused for Autodiff<B, C> {
    fn elu_fused(x: FloatTensor<Self>, alpha: f32) -> FloatTensor<Self> {
        let prep = EluBackward.prepare::<C>([x.node()]).compute_bound().stateful();
        let shape = x.shape();
        let x = x.into_primitive();
        let device = x.device();
        let xs = host::<B>(x);
        let tensor = |y: Vec<f32>| B::float_from_data(TensorData::new(y, shape.clone()), &device);
        match prep {
            OpsKind::Tracked(prep) => {
                let (mut y, mut exps) =
                    (Vec::with_capacity(xs.len()), Vec::with_capacity(xs.len()));
                for &v in &xs {
                    if v <= 0.0 {
                        let e = v.exp();
                        y.push((e - 1.0) * alpha);
                        exps.push(e);
                    } else {
                        y.push(v);
                        exps.push(POSITIVE);
                    }
                }
                let y = tensor(y);
                prep.finish((alpha, exps, shape), y)
            }
            OpsKind::UnTracked(prep) => {
                prep.finish(tensor(xs.iter().map(|&v| value(v, alpha)).collect()))
            }
        }
    }
}

/// `elu(x, alpha)`, fused on flex and ndarray for f32, burn's composition elsewhere (see the
/// module docs).
pub fn elu<const D: usize>(x: Tensor<D>, alpha: f64) -> Tensor<D> {
    if crate::conv2d::is_cpu(&x.device()) && x.dtype() == DType::F32 {
        Tensor::from_dispatch(<Dispatch as EluFused>::elu_fused(x.into_dispatch(), alpha as f32))
    } else {
        burn::tensor::activation::elu(x, alpha)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    /// Output and input gradient of `f` on fixed values over [-30, 30) with 0, -0 and a tiny
    /// negative among them, and a probe over [-1, 1) for a loss whose gradient differs per
    /// element.
    fn run(f: impl Fn(Tensor<3>) -> Tensor<3>, device: &Device) -> [Vec<u32>; 2] {
        let spread = |n: usize, k: f64, lo: f32, hi: f32| -> Vec<f32> {
            (0..n).map(|i| lo + (hi - lo) * ((i as f64 * k).fract() as f32)).collect()
        };
        let mut xs = spread(615, 0.618_034, -30.0, 30.0);
        xs[..3].copy_from_slice(&[0.0, -0.0, -1e-30]);
        let tensor = |v: Vec<f32>| Tensor::<3>::from_data(TensorData::new(v, [3, 5, 41]), device);
        let x = tensor(xs).require_grad();
        let y = f(x.clone());
        let grads = (y.clone() * tensor(spread(615, 0.414_214, -1.0, 1.0))).sum().backward();
        let bits = |t: Tensor<3>| {
            t.into_data().try_to_vec::<f32>().unwrap().iter().map(|v| v.to_bits()).collect()
        };
        [bits(y), bits(x.grad(&grads).unwrap())]
    }

    #[test]
    fn fused_elu_is_burns_composition_bit_for_bit() {
        for alpha in [1.0, 0.7] {
            for device in [Device::flex().autodiff(), Device::ndarray().autodiff()] {
                let fused = run(|x| elu(x, alpha), &device);
                let burn = run(|x| burn::tensor::activation::elu(x, alpha), &device);
                assert_eq!(fused, burn, "{device:?}, alpha {alpha}");
            }
            // Without autodiff (sampling) too.
            for device in [Device::flex(), Device::ndarray()] {
                let x = Tensor::<1>::from_data(
                    TensorData::new(vec![-3.0f32, -0.5, 0.0, 0.25, 7.0], [5]),
                    &device,
                );
                let y = elu(x.clone(), alpha).into_data().try_to_vec::<f32>().unwrap();
                let burn = burn::tensor::activation::elu(x, alpha);
                assert_eq!(y, burn.into_data().try_to_vec::<f32>().unwrap(), "{device:?}");
            }
        }
    }
}
