//! ELU, `y = x` for `x > 0` and `alpha (e^x - 1)` otherwise, as one fused operation, forward and
//! backward, on the CPU backends.
//!
//! burn composes ELU of five tensor operations (a comparison, `exp`, two scalar operations and a
//! masked select) and differentiates each of them; here the forward is one pass that keeps the
//! slope, 1 where `x > 0` and `alpha e^x` otherwise, and the backward is one product per
//! element ([`slope_op`]). With `alpha = 1` both compute burn's composition bit for bit (the
//! same `f32::exp`; tested), except that burn's gradient is NaN above `x = 88.7`, where its
//! unused `e^x` overflows; with another `alpha` the gradient is `dy (alpha e^x)` where burn
//! rounds `(dy alpha) e^x`, within 2 f32 epsilons (relative). wgpu and non-f32 tensors keep
//! burn's `elu`.

use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::tensor::FloatTensor;
use burn::backend::Dispatch;
use burn::backend::{backend_extension, Autodiff, Backend, Flex, NdArray, TensorMetadata};
use burn::tensor::{DType, Tensor, TensorData};

use super::host;
use super::slope::slope_op;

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

impl<B: Backend, C: CheckpointStrategy> EluFused for Autodiff<B, C> {
    fn elu_fused(x: FloatTensor<Self>, alpha: f32) -> FloatTensor<Self> {
        let with_slope = |xs: &[f32]| {
            xs.iter()
                .map(|&v| {
                    if v <= 0.0 {
                        let e = v.exp();
                        ((e - 1.0) * alpha, alpha * e)
                    } else {
                        (v, 1.0)
                    }
                })
                .unzip()
        };
        slope_op::<B, C>(x, with_slope, |xs| xs.iter().map(|&v| value(v, alpha)).collect())
    }
}

/// `elu(x, alpha)`, fused on flex and ndarray for f32, burn's composition elsewhere (see the
/// module docs).
pub fn elu<const D: usize>(x: Tensor<D>, alpha: f64) -> Tensor<D> {
    if super::is_cpu(&x.device()) && x.dtype() == DType::F32 {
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
    fn fused_elu_is_burns_composition() {
        for device in [Device::flex().autodiff(), Device::ndarray().autodiff()] {
            // alpha = 1 (the CPU preset's): output and gradient bit for bit.
            let fused = run(|x| elu(x, 1.0), &device);
            assert_eq!(fused, run(|x| burn::tensor::activation::elu(x, 1.0), &device));
            // Another alpha: the same output; the gradient rounded once differently.
            let [y, dx] = run(|x| elu(x, 0.7), &device);
            let [by, bdx] = run(|x| burn::tensor::activation::elu(x, 0.7), &device);
            assert_eq!(y, by, "{device:?}");
            let close = |a: u32, b: u32| {
                let (a, b) = (f32::from_bits(a), f32::from_bits(b));
                (a - b).abs() <= 2.0 * f32::EPSILON * b.abs()
            };
            let far: Vec<_> = dx.iter().zip(&bdx).filter(|(&a, &b)| !close(a, b)).collect();
            assert!(far.is_empty(), "{device:?}: {:?}", &far[..far.len().min(3)]);
            assert_ne!(dx, y, "the gradient is not the output");
        }
        // Without autodiff (sampling) the output is burn's too.
        for device in [Device::flex(), Device::ndarray()] {
            let x = Tensor::<1>::from_data(
                TensorData::new(vec![-3.0f32, -0.5, 0.0, -0.0, 0.25, 7.0], [6]),
                &device,
            );
            let bits = |t: Tensor<1>| -> Vec<u32> {
                t.into_data().try_to_vec::<f32>().unwrap().iter().map(|v| v.to_bits()).collect()
            };
            let burn = burn::tensor::activation::elu(x.clone(), 1.0);
            assert_eq!(bits(elu(x, 1.0)), bits(burn), "{device:?}");
        }
    }
}
