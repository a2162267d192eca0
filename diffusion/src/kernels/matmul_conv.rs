//! A 1-D convolution as one matrix product, with its weight laid out once.
//!
//! `y[b, o, t] = bias[o] + sum_{j, i} W[o, i, j] x_pad[b, i, s t + j]` is
//! `W' [C_out, C_in k] @ cols [B, C_in k, T_out]` with `W'[o, i k + j] = W[o, i, j]` (the
//! weight itself, reshaped) and `cols[b, i k + j, t] = x_pad[b, i, s t + j]` (k shifted copies
//! of the padded input).
//! A transposed convolution is the same product on the input with `s - 1` zeros between samples,
//! padded by `k - 1 - p`, with the kernel flipped and its in/out channels swapped.
//!
//! burn's own conv re-lays-out the weight on every call; at batch 1 a U-Net step is bound by
//! reading weights, so sampling keeps `W'` and reuses it for every denoising step. On a CPU
//! device (flex, ndarray) a product with at most [`MAX_SKINNY_N`] columns reads a packed host
//! copy of `W'` once per call ([`SkinnyWeights`]); wider products, other devices, and weights or inputs
//! that track gradients use burn's matmul. In training the product is differentiable: its
//! backward is two matrix products and the slices' scatter, where burn's conv1d backward runs a
//! transposed convolution (the CPU preset's U-Net, forward + backward at batch 16 on flex:
//! 0.10-0.12 s -> 0.07-0.08 s). On flex and ndarray, with a bias, the columns, the product and
//! the bias are one differentiable operation (`conv1d_op.rs`) that computes the burn-op
//! composition's output and gradients bit for bit with fewer copies.

use std::sync::{Arc, OnceLock};

use burn::nn::conv::{Conv1d, ConvTranspose1d};
use burn::nn::PaddingConfig1d;
use burn::tensor::{DType, Tensor, TensorData};

use equi_nn::kernels::is_cpu;

use super::conv1d_op::{matmul_conv1d, Geometry};
use super::skinny_matmul::{SkinnyWeights, MAX_SKINNY_N};
use super::HostWeights;
use crate::error::DiffusionError;

/// A `Conv1d` or `ConvTranspose1d` (dilation 1, one group) as a matrix product.
#[derive(Clone, Debug)]
pub struct MatmulConv1d {
    /// `[C_out, C_in k]`, input-channel major.
    weight: Weight,
    bias: Option<Tensor<1>>,
    /// Kernel, stride, zeros at the ends and between input samples (`stride - 1` of a
    /// transposed conv).
    geometry: Geometry,
}

fn unsupported(what: &str, reason: String) -> DiffusionError {
    DiffusionError::Config { what: format!("MatmulConv1d from {what}"), reason }
}

/// `[C_out, C_in, k] -> [C_out, C_in k]`.
fn flatten(weight: Tensor<3>) -> Tensor<2> {
    let [o, i, k] = weight.dims();
    weight.reshape([o, i * k])
}

/// `W'`, with the packed host copy that [`SkinnyWeights`] multiplies, made on the first product
/// that uses it.
#[derive(Clone, Debug)]
struct Weight {
    tensor: Tensor<2>,
    precision: HostWeights,
    /// `Some` for an `f32` weight of a CPU device that tracks no gradient.
    host: OnceLock<Option<Arc<SkinnyWeights>>>,
}

impl Weight {
    fn new(tensor: Tensor<2>) -> Self {
        Self { tensor, precision: HostWeights::F32, host: OnceLock::new() }
    }

    /// The packed host copy, where the host product may read it (a weight that tracks
    /// gradients stays a tensor, so the product stays differentiable).
    fn host(&self) -> Option<&SkinnyWeights> {
        let packed = self.host.get_or_init(|| {
            let readable = is_cpu(&self.tensor.device())
                && self.tensor.dtype() == DType::F32
                && !self.tensor.is_tracked();
            readable.then(|| {
                let [m, k] = self.tensor.dims();
                let data = self.tensor.clone().into_data();
                let w = data.as_slice::<f32>().expect("an f32 weight");
                Arc::new(SkinnyWeights::pack(w, m, k, self.precision))
            })
        });
        packed.as_deref()
    }
}

impl MatmulConv1d {
    /// The same map as `conv` (weights read now: rebuild after an optimizer step).
    pub fn from_conv1d(conv: &Conv1d) -> crate::Result<Self> {
        if conv.dilation != 1 || conv.groups != 1 {
            return Err(unsupported(
                "Conv1d",
                format!("dilation {} and groups {} (needs 1 and 1)", conv.dilation, conv.groups),
            ));
        }
        let padding = match &conv.padding {
            PaddingConfig1d::Valid => (0, 0),
            PaddingConfig1d::Explicit(l, r) => (*l, *r),
            other => return Err(unsupported("Conv1d", format!("padding {other:?}"))),
        };
        Ok(Self {
            weight: Weight::new(flatten(conv.weight.val())),
            bias: conv.bias.as_ref().map(|b| b.val()),
            geometry: Geometry {
                kernel: conv.kernel_size,
                stride: conv.stride,
                left: padding.0,
                right: padding.1,
                upsample: 0,
            },
        })
    }

    /// The same map as the transposed convolution `conv`.
    pub fn from_conv_transpose1d(conv: &ConvTranspose1d) -> crate::Result<Self> {
        let k = conv.kernel_size;
        if conv.dilation != 1 || conv.groups != 1 || conv.padding + 1 > k {
            return Err(unsupported(
                "ConvTranspose1d",
                format!(
                    "dilation {}, groups {}, padding {} with kernel {k} (needs 1, 1, padding < kernel)",
                    conv.dilation, conv.groups, conv.padding
                ),
            ));
        }
        // [C_in, C_out, k] -> [C_out, C_in, k] flipped along k.
        let w = conv.weight.val().swap_dims(0, 1).flip([2]);
        let edge = k - 1 - conv.padding;
        Ok(Self {
            weight: Weight::new(flatten(w)),
            bias: conv.bias.as_ref().map(|b| b.val()),
            geometry: Geometry {
                kernel: k,
                stride: 1,
                left: edge,
                right: edge + conv.padding_out,
                upsample: conv.stride - 1,
            },
        })
    }

    /// The same map with its host copy in `precision` (see [`HostWeights`]).
    pub fn with_host_weights(mut self, precision: HostWeights) -> Self {
        if precision != self.weight.precision {
            self.weight = Weight { precision, ..Weight::new(self.weight.tensor) };
        }
        self
    }

    /// `[B, C_in, T] -> [B, C_out, T_out]`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        match self.fused(&x) {
            Some(bias) => matmul_conv1d(x, self.weight.tensor.clone(), bias.clone(), self.geometry),
            None => self.forward_burn_ops(x),
        }
    }

    /// [`Self::forward`] composed of burn ops: zeros concatenated, `k` shifted slices stacked,
    /// one product, a bias add.
    fn forward_burn_ops(&self, x: Tensor<3>) -> Tensor<3> {
        let device = x.device();
        let [b, c, t] = x.dims();
        let g = self.geometry;
        let (spread, t_out) = g.lengths(t);
        let x = match g.upsample {
            0 => x,
            z => {
                let parts = std::iter::once(x.clone().unsqueeze_dim::<4>(3))
                    .chain((0..z).map(|_| Tensor::zeros([b, c, t, 1], &device)))
                    .collect();
                Tensor::cat(parts, 3).reshape([b, c, t * (z + 1)]).narrow(2, 0, spread)
            }
        };
        let (k, s, l, r) = (g.kernel, g.stride, g.left, g.right);
        // Extra zeros on the right so every shifted copy spans t_out * s samples.
        let right = r + (s - 1);
        let mut parts = vec![];
        if l > 0 {
            parts.push(Tensor::zeros([b, c, l], &device));
        }
        parts.push(x);
        if right > 0 {
            parts.push(Tensor::zeros([b, c, right], &device));
        }
        let padded = if parts.len() == 1 { parts.remove(0) } else { Tensor::cat(parts, 2) };
        let shifted: Vec<Tensor<3>> = (0..k)
            .map(|j| {
                let p = padded.clone().narrow(2, j, t_out * s);
                if s == 1 {
                    p
                } else {
                    p.reshape([b, c, t_out, s]).narrow(3, 0, 1).reshape([b, c, t_out])
                }
            })
            .collect();
        let cols = if k == 1 {
            shifted.into_iter().next().expect("k = 1")
        } else {
            Tensor::stack::<4>(shifted, 2).reshape([b, c * k, t_out])
        };
        // One 2-D product over every batch element's columns, so `W'` is read once.
        let kc = cols.dims()[1];
        let cols = cols.swap_dims(0, 1).reshape([kc, b * t_out]);
        let y =
            self.product(cols).reshape([self.weight.tensor.dims()[0], b, t_out]).swap_dims(0, 1);
        match &self.bias {
            Some(bias) => y + bias.clone().reshape([1, bias.dims()[0], 1]),
            None => y,
        }
    }

    /// The bias, where [`matmul_conv1d`] computes this product: on a CPU device in f32, with a
    /// bias, unless the host product reads `W'` (sampling, at most [`MAX_SKINNY_N`] columns).
    fn fused(&self, x: &Tensor<3>) -> Option<&Tensor<1>> {
        let cpu = is_cpu(&x.device()) && x.dtype() == DType::F32;
        let [b, _, t] = x.dims();
        let columns = b * self.geometry.lengths(t).1;
        let tracked = x.is_tracked() || self.weight.tensor.is_tracked();
        let skinny = !tracked && columns <= MAX_SKINNY_N && self.weight.host().is_some();
        self.bias.as_ref().filter(|_| cpu && !skinny)
    }

    /// `W' @ cols`, `[C_out, C_in k] @ [C_in k, N] -> [C_out, N]`.
    fn product(&self, cols: Tensor<2>) -> Tensor<2> {
        let [_, n] = cols.dims();
        // The host product cuts the graph, so an input that tracks gradients goes to burn's.
        let host = n <= MAX_SKINNY_N && cols.dtype() == DType::F32 && !cols.is_tracked();
        match self.weight.host().filter(|_| host) {
            Some(w) => {
                let device = cols.device();
                let data = cols.into_data();
                let x = data.as_slice::<f32>().expect("an f32 input");
                let y = w.matmul(x, n);
                Tensor::from_data(TensorData::new(y, [w.rows(), n]), &device)
            }
            None => self.weight.tensor.clone().matmul(cols),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::conv::{Conv1dConfig, ConvTranspose1dConfig};
    use burn::tensor::{Device, Distribution};

    fn max_diff(a: Tensor<3>, b: Tensor<3>) -> f32 {
        assert_eq!(a.dims(), b.dims());
        (a - b).abs().max().into_scalar::<f32>()
    }

    #[test]
    fn equals_burn_conv1d_for_the_unet_shapes() {
        let d = Device::flex();
        for (cin, cout, k, stride, pad, t) in [
            (6, 8, 5, 1, 2, 16),
            (8, 8, 3, 2, 1, 16),
            (8, 8, 3, 2, 1, 7),
            (5, 3, 1, 1, 0, 4),
            (4, 4, 4, 3, 0, 11),
        ] {
            let conv = Conv1dConfig::new(cin, cout, k)
                .with_stride(stride)
                .with_padding(PaddingConfig1d::Explicit(pad, pad))
                .init(&d);
            let m = MatmulConv1d::from_conv1d(&conv).unwrap();
            assert!(m.weight.host().is_some(), "a flex weight is read to the host");
            // Batch 1 and 2 take the host product (at most 32 columns), batch 5 burn's matmul.
            for batch in [1, 2, 5] {
                let x = Tensor::<3>::random([batch, cin, t], Distribution::Normal(0.0, 1.0), &d);
                let e = max_diff(conv.forward(x.clone()), m.forward(x));
                assert!(e < 1e-5, "conv {cin}->{cout} k{k} s{stride} p{pad} T{t} B{batch}: {e}");
            }
        }
    }

    #[test]
    fn bf16_host_weights_compute_the_conv_of_the_rounded_weights() {
        let d = Device::flex();
        let original =
            Conv1dConfig::new(12, 10, 5).with_padding(PaddingConfig1d::Explicit(2, 2)).init(&d);
        let mut conv = original.clone();
        let m = MatmulConv1d::from_conv1d(&conv).unwrap().with_host_weights(HostWeights::Bf16);
        let x = Tensor::<3>::random([1, 12, 16], Distribution::Normal(0.0, 1.0), &d);
        let exact = conv.forward(x.clone());
        let w = conv.weight.val().into_data();
        let rounded: Vec<f32> = w
            .as_slice::<f32>()
            .unwrap()
            .iter()
            .map(|&v| burn::tensor::bf16::from_f32(v).to_f32())
            .collect();
        conv.weight = burn::module::Param::from_tensor(Tensor::from_data(
            TensorData::new(rounded, [10, 12, 5]),
            &d,
        ));
        let got = m.forward(x.clone());
        assert!(max_diff(conv.forward(x), got.clone()) < 1e-5, "the rounded weights' conv");
        // Rounding moves each weight by at most 2^-8 of itself: the output moves, but little.
        let moved = max_diff(exact.clone(), got);
        let scale = exact.abs().max().into_scalar::<f32>();
        assert!(moved > 0.0 && moved < 2e-2 * scale, "moved {moved} of {scale}");
        // Products wider than the host product takes (5 x 16 columns) use the f32 weights.
        let x5 = Tensor::<3>::random([5, 12, 16], Distribution::Normal(0.0, 1.0), &d);
        assert!(max_diff(original.forward(x5.clone()), m.forward(x5)) < 1e-5);
    }

    #[test]
    fn equals_burn_conv_transpose1d() {
        let d = Device::flex();
        for (cin, cout, k, stride, pad, pad_out, t) in [
            (8, 8, 4, 2, 1, 0, 8),
            (3, 5, 4, 2, 1, 0, 5),
            (4, 2, 3, 3, 0, 1, 6),
            (4, 4, 3, 1, 1, 0, 6),
        ] {
            let conv = ConvTranspose1dConfig::new([cin, cout], k)
                .with_stride(stride)
                .with_padding(pad)
                .with_padding_out(pad_out)
                .init(&d);
            let x = Tensor::<3>::random([2, cin, t], Distribution::Normal(0.0, 1.0), &d);
            let m = MatmulConv1d::from_conv_transpose1d(&conv).unwrap();
            let e = max_diff(conv.forward(x.clone()), m.forward(x));
            assert!(e < 1e-5, "transposed {cin}->{cout} k{k} s{stride} p{pad} T{t}: {e}");
        }
    }

    /// Gradients of `sum(y * r)` through burn's module and through the product agree.
    #[test]
    fn trainable_products_give_burn_convs_gradients() {
        let d = Device::flex().autodiff();
        let grads_of = |y: Tensor<3>, r: &Tensor<3>, x: &Tensor<3>, w: &Tensor<3>| {
            let g = (y * r.clone()).sum().backward();
            (x.grad(&g).unwrap(), w.grad(&g).unwrap())
        };
        let close = |a: Tensor<3>, b: Tensor<3>, what: &str| {
            let scale = b.clone().abs().max().into_scalar::<f32>();
            let e = max_diff(a, b) / scale;
            assert!(e < 1e-5, "{what}: relative error {e}");
        };
        for (cin, cout, k, stride, pad, t) in [(6, 8, 5, 1, 2, 16), (8, 8, 3, 2, 1, 16)] {
            let conv = Conv1dConfig::new(cin, cout, k)
                .with_stride(stride)
                .with_padding(PaddingConfig1d::Explicit(pad, pad))
                .init(&d);
            let m = MatmulConv1d::from_conv1d(&conv).unwrap();
            assert!(m.weight.host().is_none(), "a weight with gradients stays a tensor");
            let x =
                Tensor::<3>::random([5, cin, t], Distribution::Normal(0.0, 1.0), &d).require_grad();
            let (y, y_m) = (conv.forward(x.clone()), m.forward(x.clone()));
            let r = Tensor::<3>::random(y.dims(), Distribution::Normal(0.0, 1.0), &d);
            let (gx, gw) = grads_of(y, &r, &x, &conv.weight.val());
            let (gx_m, gw_m) = grads_of(y_m, &r, &x, &conv.weight.val());
            close(gx_m, gx, &format!("conv {cin}->{cout} k{k} s{stride}: input gradient"));
            close(gw_m, gw, &format!("conv {cin}->{cout} k{k} s{stride}: weight gradient"));
        }
        let conv = ConvTranspose1dConfig::new([8, 4], 4).with_stride(2).with_padding(1).init(&d);
        let m = MatmulConv1d::from_conv_transpose1d(&conv).unwrap();
        let x = Tensor::<3>::random([3, 8, 8], Distribution::Normal(0.0, 1.0), &d).require_grad();
        let (y, y_m) = (conv.forward(x.clone()), m.forward(x.clone()));
        let r = Tensor::<3>::random(y.dims(), Distribution::Normal(0.0, 1.0), &d);
        let (gx, gw) = grads_of(y, &r, &x, &conv.weight.val());
        let (gx_m, gw_m) = grads_of(y_m, &r, &x, &conv.weight.val());
        close(gx_m, gx, "transposed conv: input gradient");
        close(gw_m, gw, "transposed conv: weight gradient");
        use burn::module::Module;
        // A frozen weight goes to the host; an input with gradients at batch 1 (a host-sized
        // product) still gets its gradient.
        let conv = Conv1dConfig::new(6, 8, 5)
            .with_padding(PaddingConfig1d::Explicit(2, 2))
            .init(&d)
            .no_grad();
        let m = MatmulConv1d::from_conv1d(&conv).unwrap();
        assert!(m.weight.host().is_some(), "a frozen weight is read to the host");
        let x = Tensor::<3>::random([1, 6, 16], Distribution::Normal(0.0, 1.0), &d).require_grad();
        let (y, y_m) = (conv.forward(x.clone()), m.forward(x.clone()));
        let r = Tensor::<3>::random(y.dims(), Distribution::Normal(0.0, 1.0), &d);
        let gx = x.grad(&(y * r.clone()).sum().backward()).unwrap();
        let gx_m = x.grad(&(y_m * r).sum().backward()).expect("the input's gradient");
        close(gx_m, gx, "frozen conv: input gradient");
    }

    /// The fused CPU operation computes the output and every gradient of the burn-op
    /// composition bit for bit, on flex and ndarray, for the U-Net's convolutions.
    #[test]
    #[allow(deprecated)] // ndarray, which burn 0.22 deprecates, is still offered.
    fn fused_operation_equals_the_burn_ops_bit_for_bit() {
        use burn::module::Param;
        /// A convolution's builder, its weight and bias, its input channels and length.
        type Case =
            (Box<dyn Fn() -> MatmulConv1d>, Param<Tensor<3>>, Param<Tensor<1>>, usize, usize);
        let bits = |t: Tensor<3>| t.into_data().to_vec::<f32>().unwrap();
        for d in [Device::flex().autodiff(), Device::ndarray().autodiff()] {
            // (C_in, C_out, k, stride, padding, T): the blocks' k5, the 1x1 residual, the
            // stride-2 downsample; then the k4 stride-2 upsample.
            let mut cases: Vec<Case> = vec![];
            for (cin, cout, k, stride, pad, t) in
                [(6, 8, 5, 1, 2, 16), (6, 8, 1, 1, 0, 16), (8, 8, 3, 2, 1, 16)]
            {
                let conv = Conv1dConfig::new(cin, cout, k)
                    .with_stride(stride)
                    .with_padding(PaddingConfig1d::Explicit(pad, pad))
                    .init(&d);
                let (w, b) = (conv.weight.clone(), conv.bias.clone().unwrap());
                cases.push((
                    Box::new(move || MatmulConv1d::from_conv1d(&conv).unwrap()),
                    w,
                    b,
                    cin,
                    t,
                ));
            }
            let up = ConvTranspose1dConfig::new([8, 4], 4).with_stride(2).with_padding(1).init(&d);
            let (w, b) = (up.weight.clone(), up.bias.clone().unwrap());
            cases.push((
                Box::new(move || MatmulConv1d::from_conv_transpose1d(&up).unwrap()),
                w,
                b,
                8,
                8,
            ));
            for (make, weight, bias, cin, t) in cases {
                let x = Tensor::<3>::random([5, cin, t], Distribution::Normal(0.0, 1.0), &d)
                    .require_grad();
                let run = |y: Tensor<3>| {
                    // A fixed probe, so both runs see the same loss.
                    let n = y.dims().iter().product::<usize>();
                    let r: Vec<f32> =
                        (0..n).map(|i| ((i * 7919 % 199) as f32 - 99.0) / 50.0).collect();
                    let r = Tensor::<3>::from_data(TensorData::new(r, y.dims()), &d);
                    let g = (y.clone() * r).sum().backward();
                    let gb = bias.val().grad(&g).unwrap().reshape([1, 1, -1]);
                    [y, x.grad(&g).unwrap(), weight.val().grad(&g).unwrap(), gb].map(bits)
                };
                let m = make();
                assert!(m.fused(&x).is_some(), "training takes the fused op");
                let fused = run(m.forward(x.clone()));
                let composed = run(make().forward_burn_ops(x.clone()));
                for (what, (a, b)) in ["output", "input grad", "weight grad", "bias grad"]
                    .iter()
                    .zip(fused.iter().zip(&composed))
                {
                    let differ =
                        a.iter().zip(b).filter(|(p, q)| p.to_bits() != q.to_bits()).count();
                    assert_eq!(
                        differ,
                        0,
                        "{d:?} k{} s{}: {what}: {differ} of {} differ",
                        m.geometry.kernel,
                        m.geometry.stride,
                        a.len()
                    );
                }
            }
        }
    }

    #[test]
    fn grouped_and_dilated_convs_are_refused_by_name() {
        let d = Device::flex();
        let conv = Conv1dConfig::new(4, 4, 3).with_groups(2).init(&d);
        let e = MatmulConv1d::from_conv1d(&conv).unwrap_err().to_string();
        assert!(e.contains("Conv1d") && e.contains("groups 2"), "{e}");
    }
}
