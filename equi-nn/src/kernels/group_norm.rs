//! burn's `GroupNorm` as one fused operation, forward and backward, on the CPU backends.
//!
//! For `x: [N, C, ...]` in `G` groups (each group one contiguous run of `C/G` channels of one
//! sample, `M` values): `x̂ = (x - μ) / sqrt(σ² + ε)` over the group, `y = γ_c x̂ + β_c`.
//! Backward, with `g = γ_c dy`: `dx = (g - mean(g) - x̂ mean(g x̂)) / sqrt(σ² + ε)` per group,
//! `dγ_c = Σ dy x̂`, `dβ_c = Σ dy` over samples and positions.
//!
//! burn composes the forward of about ten tensor operations and differentiates each one: on
//! flex, 1.17 s forward + backward at `[512, 64, 38, 38]` (ResNet-18's stem under Frame
//! Averaging), 0.44 s here, where each direction is two passes over host memory split over the
//! cores. wgpu and non-f32 tensors keep burn's `GroupNorm::forward`.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::Dispatch;
use burn::backend::{backend_extension, Autodiff, Backend, Flex, NdArray, TensorMetadata};
use burn::nn::GroupNorm;
use burn::tensor::{DType, Shape, Tensor, TensorData};

use super::host;

/// Values from which the work is split over threads (below, one thread is faster).
const PARALLEL_FROM: usize = 1 << 18;

/// Group normalisation as a backend operation (see the module docs).
#[backend_extension(Flex, NdArray, Autodiff)]
pub trait GroupNormFused: Backend {
    /// `y = γ x̂ + β` for `x: [N, C, ...]`, `gamma`, `beta: [C]`, `groups` dividing `C`.
    fn group_norm_fused(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        groups: usize,
        epsilon: f64,
    ) -> FloatTensor<Self> {
        let shape = x.shape();
        let device = x.device();
        let layout = Layout::new(&shape, groups);
        let (y, _, _) = forward(
            &host::<Self>(x),
            &host::<Self>(gamma),
            &host::<Self>(beta),
            layout,
            epsilon as f32,
        );
        Self::float_from_data(TensorData::new(y, shape), &device)
    }
}

impl GroupNormFused for Flex {}
impl GroupNormFused for NdArray {}

/// Sizes of one normalisation: `samples x groups` runs of `channels / groups * positions`.
#[derive(Clone, Copy, Debug)]
struct Layout {
    channels: usize,
    groups: usize,
    positions: usize,
}

impl Layout {
    fn new(shape: &Shape, groups: usize) -> Self {
        Self { channels: shape[1], groups, positions: shape[2..].iter().product() }
    }

    /// Values per group run.
    fn run(&self) -> usize {
        self.channels / self.groups * self.positions
    }
}

/// Group runs per thread: all of them below [`PARALLEL_FROM`] values, else one share per core.
fn runs_per_thread(total: usize, run: usize) -> usize {
    let runs = total / run.max(1);
    let threads = if total >= PARALLEL_FROM {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        1
    };
    runs.div_ceil(threads).max(1)
}

/// `f(first run, end run)` over chunks of whole runs, one thread per chunk when there are
/// several; the results in chunk order.
fn split<T: Send>(total: usize, run: usize, f: impl Fn(usize, usize) -> T + Sync) -> Vec<T> {
    let per = runs_per_thread(total, run);
    let runs = total / run.max(1);
    let starts: Vec<usize> = (0..runs).step_by(per).collect();
    if starts.len() <= 1 {
        return vec![f(0, runs)];
    }
    std::thread::scope(|s| {
        let f = &f;
        let handles: Vec<_> =
            starts.iter().map(|&a| s.spawn(move || f(a, (a + per).min(runs)))).collect();
        handles.into_iter().map(|h| h.join().expect("group norm thread")).collect()
    })
}

/// A mutable pointer that threads writing disjoint runs may share.
#[derive(Clone, Copy)]
struct Out(*mut f32);
unsafe impl Send for Out {}
unsafe impl Sync for Out {}

impl Out {
    /// Values `range` of the buffer.
    ///
    /// # Safety
    /// `range` lies in the buffer and no other live slice overlaps it.
    #[allow(clippy::mut_from_ref)]
    unsafe fn slice(&self, range: std::ops::Range<usize>) -> &mut [f32] {
        std::slice::from_raw_parts_mut(self.0.add(range.start), range.len())
    }
}

/// `(Σ v, Σ v²)` of `xs - shift`, in f32 lanes summed into f64 per block.
fn moments(xs: &[f32], shift: f32) -> (f64, f64) {
    let (mut s1, mut s2) = (0f64, 0f64);
    for block in xs.chunks(1024) {
        let (mut a, mut b) = ([0f32; 16], [0f32; 16]);
        let mut lanes = block.chunks_exact(16);
        for l in &mut lanes {
            for i in 0..16 {
                let v = l[i] - shift;
                a[i] += v;
                b[i] += v * v;
            }
        }
        for &v in lanes.remainder() {
            a[0] += v - shift;
            b[0] += (v - shift) * (v - shift);
        }
        s1 += a.iter().map(|&v| v as f64).sum::<f64>();
        s2 += b.iter().map(|&v| v as f64).sum::<f64>();
    }
    (s1, s2)
}

/// `(Σ dy, Σ dy (x - mean))` over one channel's values.
fn grad_sums(dy: &[f32], x: &[f32], mean: f32) -> (f64, f64) {
    let (mut s1, mut s2) = (0f64, 0f64);
    for (db, xb) in dy.chunks(1024).zip(x.chunks(1024)) {
        let (mut a, mut b) = ([0f32; 16], [0f32; 16]);
        let (mut dl, mut xl) = (db.chunks_exact(16), xb.chunks_exact(16));
        for (d, x) in (&mut dl).zip(&mut xl) {
            for i in 0..16 {
                a[i] += d[i];
                b[i] += d[i] * (x[i] - mean);
            }
        }
        for (&d, &x) in dl.remainder().iter().zip(xl.remainder()) {
            a[0] += d;
            b[0] += d * (x - mean);
        }
        s1 += a.iter().map(|&v| v as f64).sum::<f64>();
        s2 += b.iter().map(|&v| v as f64).sum::<f64>();
    }
    (s1, s2)
}

/// `(y, mean, rstd)`: the output and each group run's mean and `1 / sqrt(σ² + ε)`.
fn forward(
    x: &[f32],
    gamma: &[f32],
    beta: &[f32],
    l: Layout,
    epsilon: f32,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let run = l.run();
    let mut y = vec![0f32; x.len()];
    if x.is_empty() {
        return (y, vec![], vec![]);
    }
    let cg = l.channels / l.groups;
    let out = Out(y.as_mut_ptr());
    let stats = split(x.len(), run, |a, b| {
        let mut stats = Vec::with_capacity(b - a);
        for r in a..b {
            let xs = &x[r * run..(r + 1) * run];
            // Shifted by the first value, so that the variance keeps its digits.
            let (s1, s2) = moments(xs, xs[0]);
            let m = s1 / run as f64;
            let var = (s2 / run as f64 - m * m).max(0.0);
            let mean = (xs[0] as f64 + m) as f32;
            let rstd = (1.0 / (var + epsilon as f64).sqrt()) as f32;
            // SAFETY: runs `a..b` belong to this thread alone.
            let ys = unsafe { out.slice(r * run..(r + 1) * run) };
            let group = r % l.groups;
            for k in 0..cg {
                let c = group * cg + k;
                let (g, shift) = (gamma[c] * rstd, beta[c] - gamma[c] * rstd * mean);
                let span = k * l.positions..(k + 1) * l.positions;
                for (o, &v) in ys[span.clone()].iter_mut().zip(&xs[span]) {
                    *o = g * v + shift;
                }
            }
            stats.push((mean, rstd));
        }
        stats
    });
    let (mean, rstd) = stats.into_iter().flatten().unzip();
    (y, mean, rstd)
}

/// `(dx, dγ, dβ)` from the output gradient, the input, each run's mean and rstd, and `γ`.
fn backward(
    dy: &[f32],
    x: &[f32],
    mean: &[f32],
    rstd: &[f32],
    gamma: &[f32],
    l: Layout,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let run = l.run();
    let c_all = l.channels;
    let mut dx = vec![0f32; dy.len()];
    if dy.is_empty() {
        return (dx, vec![0.0; c_all], vec![0.0; c_all]);
    }
    let cg = c_all / l.groups;
    let p = l.positions;
    let out = Out(dx.as_mut_ptr());
    let partials = split(dy.len(), run, |a, b| {
        let (mut dg, mut db) = (vec![0f64; c_all], vec![0f64; c_all]);
        let mut sums = vec![(0f64, 0f64); cg];
        for r in a..b {
            let (d, xs) = (&dy[r * run..(r + 1) * run], &x[r * run..(r + 1) * run]);
            let (m, rs) = (mean[r], rstd[r]);
            let group = r % l.groups;
            let (mut sum_g, mut sum_gh) = (0f64, 0f64);
            for (k, s) in sums.iter_mut().enumerate() {
                let c = group * cg + k;
                let (sd, sdx) = grad_sums(&d[k * p..(k + 1) * p], &xs[k * p..(k + 1) * p], m);
                let sdh = sdx * rs as f64;
                *s = (sd, sdh);
                db[c] += sd;
                dg[c] += sdh;
                sum_g += gamma[c] as f64 * sd;
                sum_gh += gamma[c] as f64 * sdh;
            }
            let (mg, mgh) = ((sum_g / run as f64) as f32, (sum_gh / run as f64) as f32);
            // SAFETY: runs `a..b` belong to this thread alone.
            let o = unsafe { out.slice(r * run..(r + 1) * run) };
            for k in 0..cg {
                let gc = gamma[group * cg + k];
                let span = k * p..(k + 1) * p;
                // dx = rstd (γ dy - mean(γ dy) - x̂ mean(γ dy x̂)), x̂ = (x - mean) rstd.
                let (a0, a1) = (rs * gc, rs * mgh * rs);
                let c0 = -rs * mg + a1 * m;
                for ((ov, &dv), &xv) in
                    o[span.clone()].iter_mut().zip(&d[span.clone()]).zip(&xs[span])
                {
                    *ov = a0 * dv - a1 * xv + c0;
                }
            }
        }
        (dg, db)
    });
    let (mut dgamma, mut dbeta) = (vec![0f64; c_all], vec![0f64; c_all]);
    for (dg, db) in partials {
        for c in 0..c_all {
            dgamma[c] += dg[c];
            dbeta[c] += db[c];
        }
    }
    let narrow = |v: Vec<f64>| v.into_iter().map(|x| x as f32).collect();
    (dx, narrow(dgamma), narrow(dbeta))
}

#[derive(Debug)]
struct GroupNormBackward;

/// What the backward needs: the input, each run's mean and rstd, `γ`, the layout and shape.
type State = (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>, Layout, Shape);

impl<B: Backend> Backward<B, 3> for GroupNormBackward {
    type State = State;

    fn backward(self, ops: Ops<State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x, node_gamma, node_beta] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let device = grad.device();
        let (x, mean, rstd, gamma, layout, shape) = ops.state;
        let (dx, dgamma, dbeta) = backward(&host::<B>(grad), &x, &mean, &rstd, &gamma, layout);
        let c = layout.channels;
        let tensor = |v: Vec<f32>, s: Shape| B::float_from_data(TensorData::new(v, s), &device);
        if let Some(node) = node_x {
            grads.register::<B>(node.id, tensor(dx, shape));
        }
        if let Some(node) = node_gamma {
            grads.register::<B>(node.id, tensor(dgamma, Shape::new([c])));
        }
        if let Some(node) = node_beta {
            grads.register::<B>(node.id, tensor(dbeta, Shape::new([c])));
        }
    }
}

impl<B: Backend, C: CheckpointStrategy> GroupNormFused for Autodiff<B, C> {
    fn group_norm_fused(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        groups: usize,
        epsilon: f64,
    ) -> FloatTensor<Self> {
        let prep = GroupNormBackward
            .prepare::<C>([x.node(), gamma.node(), beta.node()])
            .compute_bound()
            .stateful();
        let shape = x.shape();
        let layout = Layout::new(&shape, groups);
        let x = x.into_primitive();
        let device = x.device();
        let (xs, gs) = (host::<B>(x), host::<B>(gamma.into_primitive()));
        let bs = host::<B>(beta.into_primitive());
        let (y, mean, rstd) = forward(&xs, &gs, &bs, layout, epsilon as f32);
        let y = B::float_from_data(TensorData::new(y, shape.clone()), &device);
        match prep {
            OpsKind::Tracked(prep) => prep.finish((xs, mean, rstd, gs, layout, shape), y),
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }
}

/// `norm.forward(x)` (`[N, C, ...] -> [N, C, ...]`), fused on flex and ndarray for affine f32
/// inputs; burn's composition elsewhere.
pub fn group_norm<const D: usize>(norm: &GroupNorm, x: Tensor<D>) -> Tensor<D> {
    let fused = super::is_cpu(&x.device())
        && x.dtype() == DType::F32
        && D >= 2
        && x.dims()[1] == norm.num_channels
        && norm.num_channels.is_multiple_of(norm.num_groups);
    match (&norm.gamma, &norm.beta) {
        (Some(gamma), Some(beta)) if fused => {
            Tensor::from_dispatch(<Dispatch as GroupNormFused>::group_norm_fused(
                x.into_dispatch(),
                gamma.val().into_dispatch(),
                beta.val().into_dispatch(),
                norm.num_groups,
                norm.epsilon,
            ))
        }
        _ => norm.forward(x),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::testing::{max_rel, values};
    use burn::nn::GroupNormConfig;
    use burn::tensor::Device;

    /// Output and the gradients of x, γ and β for a loss whose gradient differs per element.
    fn run<const D: usize>(
        forward: fn(&GroupNorm, Tensor<D>) -> Tensor<D>,
        shape: [usize; D],
        groups: usize,
        device: &Device,
    ) -> [Vec<f32>; 4] {
        let c = shape[1];
        let mut norm = GroupNormConfig::new(groups, c).init(device);
        // Non-trivial affine parameters, so that γ enters the input gradient.
        norm.gamma = Some(burn::module::Param::from_tensor(values([c], 7, 1.5, device)));
        norm.beta = Some(burn::module::Param::from_tensor(values([c], 8, 1.0, device)));
        // An offset and scale per value, so that the statistics are not those of [-1, 1).
        let x = (values(shape, 5, 3.0, device) + 0.7).require_grad();
        let y = forward(&norm, x.clone());
        let probe = values(shape, 6, 1.0, device);
        let grads = (y.clone() * probe).sum().backward();
        let vec = |t: Tensor<1>| t.into_data().try_to_vec::<f32>().unwrap();
        let grad1 = |p: &Option<burn::module::Param<Tensor<1>>>| {
            vec(p.as_ref().unwrap().val().grad(&grads).unwrap())
        };
        [
            y.into_data().try_to_vec::<f32>().unwrap(),
            x.grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap(),
            grad1(&norm.gamma),
            grad1(&norm.beta),
        ]
    }

    fn check<const D: usize>(shape: [usize; D], groups: usize) {
        for device in [Device::flex().autodiff(), Device::ndarray().autodiff()] {
            let fused = run(group_norm::<D>, shape, groups, &device);
            let burn = run(|n: &GroupNorm, x: Tensor<D>| n.forward(x), shape, groups, &device);
            for (i, what) in ["output", "input grad", "gamma grad", "beta grad"].iter().enumerate()
            {
                let err = max_rel(&fused[i], &burn[i]);
                assert!(err < 1e-5, "{what} of {shape:?} in {groups} groups: {err}");
            }
        }
    }

    #[test]
    fn fused_group_norm_equals_burns() {
        check([2, 8, 5, 5], 4);
        check([3, 6, 7], 2);
        check([2, 4, 3, 3], 1);
        check([4, 4, 2, 2], 4);
        // 2^18 values: split over the threads, a chunk holding several samples' groups.
        check([4, 16, 64, 64], 2);
    }

    #[test]
    fn inference_forward_equals_burns() {
        let device = Device::flex();
        let mut norm = GroupNormConfig::new(2, 6).init(&device);
        norm.gamma = Some(burn::module::Param::from_tensor(values([6], 3, 1.5, &device)));
        let x = values([3, 6, 4, 4], 4, 2.0, &device);
        let fused = group_norm(&norm, x.clone()).into_data().try_to_vec::<f32>().unwrap();
        let burn = norm.forward(x).into_data().try_to_vec::<f32>().unwrap();
        assert!(max_rel(&fused, &burn) < 1e-5);
    }
}
