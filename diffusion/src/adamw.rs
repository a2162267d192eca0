//! AdamW in one pass per parameter on the CPU backends, with burn's arithmetic to the last bit.
//!
//! burn's [`AdamW`] updates a parameter with about a dozen tensor operations (each moment's
//! scaling and sum, the square, both bias corrections, the root, the quotient, the decay and
//! the step), each a full pass over the parameter that allocates its result. Here one pass per
//! element computes
//! `m = b1 m + (1 - b1) g`, `v = b2 v + (1 - b2) g²`,
//! `p = p (1 - lr wd) - lr (m / (1 - b1^t)) / (sqrt(v / (1 - b2^t)) + eps)`
//! with every product and sum burn's, in f32 and in the same order, so a model trains to the same
//! weights (tested). The state is burn's [`AdamWState`], so optimizer records are burn's and
//! load either way. Other devices and dtypes take burn's [`AdamW`].

use burn::optim::{AdamW, AdamWConfig, AdamWState, AdaptiveMomentumState, LearningRate, Optimizer};
use burn::tensor::{DType, Device, Tensor, TensorData};
use rayon::prelude::*;

/// Elements per parallel chunk.
const CHUNK: usize = 1 << 14;

/// AdamW (decoupled weight decay, no AMSGrad), fused on flex and ndarray for f32 parameters.
#[derive(Clone)]
pub struct FusedAdamW {
    beta_1: f32,
    beta_2: f32,
    epsilon: f32,
    weight_decay: f32,
    burn: AdamW,
}

impl FusedAdamW {
    /// The optimizer with these hyper-parameters (burn's `AdamWConfig` names).
    pub fn new(beta_1: f32, beta_2: f32, epsilon: f32, weight_decay: f32) -> Self {
        let burn = AdamWConfig::new()
            .with_beta_1(beta_1)
            .with_beta_2(beta_2)
            .with_epsilon(epsilon)
            .with_weight_decay(weight_decay)
            .build();
        Self { beta_1, beta_2, epsilon, weight_decay, burn }
    }

    /// Whether a parameter on `device` of `dtype` takes the fused pass.
    pub fn fuses(device: &Device, dtype: DType) -> bool {
        equi_nn::kernels::is_cpu(device) && dtype == DType::F32
    }

    /// One step on host values: updates `p`, and `m`, `v` (ignored at time 1, when they start
    /// from the gradient alone), in place, in parallel chunks.
    fn update(
        &self,
        lr: LearningRate,
        time: usize,
        p: &mut [f32],
        g: &[f32],
        m: &mut [f32],
        v: &mut [f32],
    ) {
        let c = Coefficients {
            b1: self.beta_1,
            b2: self.beta_2,
            f1: 1.0 - self.beta_1,
            f2: 1.0 - self.beta_2,
            c1: 1f32 - self.beta_1.powi(time as i32),
            c2: 1f32 - self.beta_2.powi(time as i32),
            eps: self.epsilon,
            // burn skips the decay at a rate of 0; `p * 1` is `p`, to the bit.
            keep: (1.0 - lr * self.weight_decay as f64) as f32,
            lr: lr as f32,
            first: time == 1,
        };
        p.par_chunks_mut(CHUNK)
            .zip(g.par_chunks(CHUNK))
            .zip(m.par_chunks_mut(CHUNK).zip(v.par_chunks_mut(CHUNK)))
            .for_each(|((p, g), (m, v))| chunk(&c, p, g, m, v));
    }
}

/// The scalars of one step, in f32 as burn's scalar operations cast them.
struct Coefficients {
    b1: f32,
    b2: f32,
    f1: f32,
    f2: f32,
    c1: f32,
    c2: f32,
    eps: f32,
    keep: f32,
    lr: f32,
    first: bool,
}

/// One chunk, with the widest vector instructions the CPU has (no fused multiply-adds: burn
/// rounds every product and sum).
fn chunk(c: &Coefficients, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if is_x86_feature_detected!("avx512f") {
            // SAFETY: the feature this function is compiled for was detected above.
            return unsafe { chunk_avx512(c, p, g, m, v) };
        }
        if is_x86_feature_detected!("avx2") {
            // SAFETY: as above.
            return unsafe { chunk_avx2(c, p, g, m, v) };
        }
    }
    chunk_portable(c, p, g, m, v)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn chunk_avx512(c: &Coefficients, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
    chunk_portable(c, p, g, m, v)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn chunk_avx2(c: &Coefficients, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
    chunk_portable(c, p, g, m, v)
}

/// `m`, `v`, then `p`, in burn's order of operations.
#[inline(always)]
fn chunk_portable(c: &Coefficients, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
    if c.first {
        for ((m, v), &g) in m.iter_mut().zip(v.iter_mut()).zip(g) {
            *m = g * c.f1;
            *v = (g * g) * c.f2;
        }
    } else {
        for ((m, v), &g) in m.iter_mut().zip(v.iter_mut()).zip(g) {
            *m = *m * c.b1 + g * c.f1;
            *v = *v * c.b2 + (g * g) * c.f2;
        }
    }
    for ((p, &m), &v) in p.iter_mut().zip(m.iter()).zip(v.iter()) {
        let delta = (m / c.c1) / ((v / c.c2).sqrt() + c.eps);
        *p = *p * c.keep - delta * c.lr;
    }
}

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().expect("an f32 tensor")
}

impl Optimizer for FusedAdamW {
    type State<const D: usize> = AdamWState<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        let device = tensor.device();
        if !Self::fuses(&device, tensor.dtype()) || grad.dtype() != DType::F32 {
            return self.burn.step(lr, tensor, grad, state);
        }
        let shape = tensor.shape();
        let n = shape.num_elements();
        let (time, mut m, mut v) = match state {
            Some(s) => (s.momentum.time + 1, host(s.momentum.moment_1), host(s.momentum.moment_2)),
            None => (1, vec![0.0; n], vec![0.0; n]),
        };
        let mut p = host(tensor);
        self.update(lr, time, &mut p, &host(grad), &mut m, &mut v);
        let back = |x: Vec<f32>| Tensor::<D>::from_data(TensorData::new(x, shape.clone()), &device);
        let momentum = AdaptiveMomentumState::new(time, back(m), back(v));
        (back(p), Some(AdamWState::new(momentum)))
    }

    fn to_device<const D: usize>(state: Self::State<D>, device: &Device) -> Self::State<D> {
        AdamW::to_device(state, device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::{Linear, LinearConfig};
    use burn::optim::{GradientsParams, ModuleOptimizer};
    use burn::tensor::Distribution;

    fn bits(l: &Linear) -> Vec<u32> {
        let mut out: Vec<u32> = vec![];
        for t in [l.weight.val().into_data(), l.bias.as_ref().unwrap().val().into_data()] {
            out.extend(t.iter::<f32>().map(f32::to_bits));
        }
        out
    }

    /// Trains a linear layer with optimizer `optim`, one step per input batch.
    fn train(
        mut optim: ModuleOptimizer,
        mut model: Linear,
        inputs: &[Tensor<2>],
    ) -> (Linear, ModuleOptimizer) {
        for (k, x) in inputs.iter().enumerate() {
            let y = model.forward(x.clone()).powf_scalar(2.0).mean();
            let grads = GradientsParams::from_grads(y.backward(), &model);
            // Warm-up-like learning rates, and one step at 0.
            let lr = [1e-3, 5e-4, 0.0, 2e-3][k % 4];
            model = optim.step(lr, model, grads);
        }
        (model, optim)
    }

    #[test]
    fn trains_to_burns_adamw_weights_bit_for_bit() {
        let device = Device::flex().autodiff();
        device.seed(1);
        let model = LinearConfig::new(40, 300).init(&device);
        let (b1, b2, eps, wd) = (0.95, 0.999, 1e-8, 1e-6);
        let burn_optim = || {
            AdamWConfig::new()
                .with_beta_1(b1)
                .with_beta_2(b2)
                .with_epsilon(eps)
                .with_weight_decay(wd)
                .init()
        };
        let fused = || ModuleOptimizer::from(FusedAdamW::new(b1, b2, eps, wd));
        // Drawn once: the device's generator is shared by the tests running at once, so a draw
        // per run could differ between the runs.
        let inputs: Vec<Tensor<2>> = (0..6)
            .map(|_| Tensor::random([8, 40], Distribution::Normal(0.0, 1.0), &device))
            .collect();
        let (want, burn_state) = train(burn_optim(), model.clone(), &inputs);
        let (got, fused_state) = train(fused(), model.clone(), &inputs);
        assert_ne!(bits(&want), bits(&model));
        assert_eq!(bits(&got), bits(&want));
        // The records are burn's: each optimizer goes on from the other's state.
        let more = &inputs[..3];
        let (a, _) = train(fused().load_record(burn_state.to_record()), want.clone(), more);
        let (b, _) = train(burn_optim().load_record(fused_state.to_record()), got.clone(), more);
        assert_eq!(bits(&a), bits(&b));
        assert!(FusedAdamW::fuses(&model.weight.val().inner().device(), DType::F32));
    }
}
