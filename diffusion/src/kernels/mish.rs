//! Mish, `y = x tanh(softplus(x))`, as one fused operation, forward and backward, on the CPU
//! backends, with one `exp` per element.
//!
//! burn composes Mish of nine tensor operations (softplus with its overflow mask, tanh, a
//! product), differentiates each one and recomputes `exp` and `tanh` in the backward; `exp`,
//! `log1p` and `tanh` cost about 30 ns per element. Here, with `e = exp(x)` and
//! `n = e (e + 2)`, `tanh(softplus(x)) = ((1 + e)² - 1) / ((1 + e)² + 1) = n / (n + 2)`, and
//! the derivative `t + x (1 - t²) σ(x)` is `t + x 4 e (1 + e) / (n + 2)²`, free of the
//! cancellation in `1 - t²`. The forward is one pass that keeps that derivative; the backward
//! is one product per element. Above burn's softplus threshold (20) `t` is 1 and the derivative
//! 1, as in burn. Output and input gradient agree with burn's to a few units in the last place
//! (tested). wgpu and non-f32 tensors keep burn's `mish`.

use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::tensor::FloatTensor;
use burn::backend::Dispatch;
use burn::backend::{backend_extension, Autodiff, Backend, Flex, NdArray, TensorMetadata};
use burn::tensor::{DType, Tensor, TensorData};
use equi_nn::kernels::host;
use equi_nn::kernels::slope_op;

/// Above this input burn's softplus returns `x` itself (its default threshold).
const THRESHOLD: f32 = 20.0;

/// Mish as a backend operation (see the module docs).
#[backend_extension(Flex, NdArray, Autodiff)]
pub trait MishFused: Backend {
    /// `x tanh(softplus(x))`, element-wise.
    fn mish_fused(x: FloatTensor<Self>) -> FloatTensor<Self> {
        let (shape, device) = (x.shape(), x.device());
        Self::float_from_data(TensorData::new(value(&host::<Self>(x)), shape), &device)
    }
}

impl MishFused for Flex {}
impl MishFused for NdArray {}

/// `(tanh(softplus(v)), e, n + 2)` with `e = exp(v)`, `n = e (e + 2)`, for `v` up to the
/// threshold (see the module docs).
fn parts(v: f32) -> (f32, f32, f32) {
    let e = v.exp();
    let n = e * (e + 2.0);
    (n / (n + 2.0), e, n + 2.0)
}

/// `y = x tanh(softplus(x))`, element-wise.
fn value(x: &[f32]) -> Vec<f32> {
    x.iter().map(|&v| if v > THRESHOLD { v } else { v * parts(v).0 }).collect()
}

/// `(y, dy/dx)`, element-wise, for the backward.
fn forward(x: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let (mut y, mut slope) = (Vec::with_capacity(x.len()), Vec::with_capacity(x.len()));
    for &v in x {
        let (t, d) = if v > THRESHOLD {
            (1.0, 1.0)
        } else {
            let (t, e, n2) = parts(v);
            (t, t + v * (4.0 * e * (1.0 + e) / (n2 * n2)))
        };
        y.push(v * t);
        slope.push(d);
    }
    (y, slope)
}

impl<B: Backend, C: CheckpointStrategy> MishFused for Autodiff<B, C> {
    fn mish_fused(x: FloatTensor<Self>) -> FloatTensor<Self> {
        slope_op::<B, C>(x, forward, value)
    }
}

/// `mish(x)`, fused on flex and ndarray for f32, burn's composition elsewhere (see the module
/// docs).
pub fn mish<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if equi_nn::kernels::is_cpu(&x.device()) && x.dtype() == DType::F32 {
        Tensor::from_dispatch(<Dispatch as MishFused>::mish_fused(x.into_dispatch()))
    } else {
        burn::tensor::activation::mish(x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    /// Fixed values (not the device's generator, which tests running at once share): `n`
    /// points of `[lo, hi)`.
    fn spread(n: usize, k: f64, lo: f32, hi: f32) -> Vec<f32> {
        (0..n).map(|i| lo + (hi - lo) * ((i as f64 * k).fract() as f32)).collect()
    }

    /// `x` over [-30, 30) with 20 itself last, and a probe over [-1, 1) for a loss whose
    /// gradient differs per element.
    fn inputs() -> (Vec<f32>, Vec<f32>) {
        let mut xs = spread(615, 0.618_034, -30.0, 30.0);
        xs[614] = THRESHOLD;
        (xs, spread(615, 0.414_214, -1.0, 1.0))
    }

    /// Output and input gradient of `f` on [`inputs`].
    fn run(f: fn(Tensor<3>) -> Tensor<3>, device: &Device) -> [Vec<f32>; 2] {
        let (xs, probe) = inputs();
        let tensor = |v: Vec<f32>| Tensor::<3>::from_data(TensorData::new(v, [3, 5, 41]), device);
        let x = tensor(xs).require_grad();
        let y = f(x.clone());
        let grads = (y.clone() * tensor(probe)).sum().backward();
        let values = |t: Tensor<3>| t.into_data().try_to_vec::<f32>().unwrap();
        [values(y), values(x.grad(&grads).unwrap())]
    }

    /// The largest of `|a - b| / max(|b|, floor)` over output and input gradient.
    fn worst(a: &[Vec<f32>; 2], b: &[Vec<f32>; 2], floor: f32) -> f32 {
        let pairs = a.iter().flatten().zip(b.iter().flatten());
        pairs.fold(0f32, |w, (&p, &q)| w.max((p - q).abs() / q.abs().max(floor)))
    }

    /// Mish and its input gradient in f64, rounded to f32, `x tanh(ln(1 + e^x))` and
    /// `dy (t + x (1 - t²) σ(x))`, each with the scale of its rounding error: its own size for
    /// `y`, the sum of its terms' sizes for `dx` (which cancel where the derivative crosses zero,
    /// near x = -1.19).
    fn reference() -> [Vec<(f32, f32)>; 2] {
        let (xs, probe) = inputs();
        let (mut y, mut dx) = (vec![], vec![]);
        for (&x, &dy) in xs.iter().zip(&probe) {
            let (x, dy) = (f64::from(x), f64::from(dy));
            let t = x.exp().ln_1p().tanh();
            let through_softplus = x * (1.0 - t * t) / (1.0 + (-x).exp());
            y.push(((x * t) as f32, (x * t).abs() as f32));
            let scale = dy.abs() * (t.abs() + through_softplus.abs());
            dx.push(((dy * (t + through_softplus)) as f32, scale as f32));
        }
        [y, dx]
    }

    #[test]
    fn fused_mish_is_mish_to_a_few_ulps() {
        let reference = reference();
        for device in [Device::flex().autodiff(), Device::ndarray().autodiff()] {
            let fused = run(mish::<3>, &device);
            let pairs = fused.iter().flatten().zip(reference.iter().flatten());
            let w = pairs.fold(0f32, |w, (&a, &(b, scale))| w.max((a - b).abs() / scale));
            assert!(w <= 4.0 * f32::EPSILON, "{device:?}: off by {w} of the error scale");
        }
        // Without autodiff (sampling) the output is the same, bit for bit.
        for device in [Device::flex(), Device::ndarray()] {
            let (xs, _) = inputs();
            let y = mish(Tensor::<3>::from_data(TensorData::new(xs, [3, 5, 41]), &device));
            let tracked = run(mish::<3>, &device.clone().autodiff());
            assert_eq!(y.into_data().try_to_vec::<f32>().unwrap(), tracked[0], "{device:?}");
        }
    }

    #[test]
    fn fused_mish_matches_burns_composition() {
        for device in [Device::flex().autodiff(), Device::ndarray().autodiff()] {
            let (fused, burn) =
                (run(mish::<3>, &device), run(burn::tensor::activation::mish::<3>, &device));
            let w = worst(&fused, &burn, 1.0);
            assert!(w <= 1e-6, "{device:?}: off by {w}");
        }
    }
}
