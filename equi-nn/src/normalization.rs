//! InnerBatchNorm (escnn): batch normalisation of permutation fields with one mean, variance
//! and affine pair per field, the statistics shared over the field's channels (so they are
//! invariant to the channel permutations `rho(g)`).

use burn::module::{Module, Param};
use burn::nn::conv::Conv2d;
use burn::nn::{BatchNorm, BatchNormConfig};
use burn::tensor::{Device, Tensor};

use crate::error::{NnError, Result};
use crate::field_type::{FieldRun, FieldType};
use crate::geometric_tensor::GeometricTensor;

/// Batch norm per field of a permutation field type.
#[derive(Module, Debug)]
pub struct InnerBatchNorm {
    /// One burn `BatchNorm` per run of equal fields, over `[B, fields, size * H * W]`.
    pub norms: Vec<BatchNorm>,
    #[module(skip)]
    field_type: FieldType,
}

impl InnerBatchNorm {
    /// Errors on fields that are not permutation representations.
    pub fn new(field_type: FieldType, device: &Device) -> Result<Self> {
        field_type.check_pointwise("InnerBatchNorm", "batch norm")?;
        let norms =
            field_type.runs().iter().map(|r| BatchNormConfig::new(r.fields).init(device)).collect();
        Ok(Self { norms, field_type })
    }

    /// `[B, C, H, W] -> [B, C, H, W]`; batch statistics on an autodiff device in training,
    /// running statistics otherwise.
    pub fn forward(&self, x: GeometricTensor) -> Result<GeometricTensor> {
        x.expect_type("InnerBatchNorm", &self.field_type)?;
        let [b, _, h, w] = x.tensor.dims();
        let tensor = self.cat_runs(1, |run, bn| {
            let size = run.rep.size();
            let t = x.tensor.clone().narrow(1, run.first_channel, run.fields * size);
            bn.forward(t.reshape([b, run.fields, size * h * w])).reshape([
                b,
                run.fields * size,
                h,
                w,
            ])
        });
        Ok(GeometricTensor { tensor, field_type: x.field_type })
    }

    /// Folds the running statistics into the convolution that feeds this norm:
    /// `w'_o = w_o s_f`, `b'_o = (b_o - mean_f) s_f + beta_f` with `s_f = gamma_f / sqrt(var_f + eps)`
    /// for output channel `o` of field `f`; the result equals `conv` then this norm at inference.
    /// Errors when `conv`'s output channels are not this norm's field type.
    pub fn fold_into(&self, conv: Conv2d) -> Result<Conv2d> {
        let [o, ..] = conv.weight.dims();
        if o != self.field_type.size() {
            return Err(NnError::Shape {
                layer: "InnerBatchNorm::fold_into".into(),
                reason: format!(
                    "the convolution has {o} output channels, the norm's field type {} has {}",
                    self.field_type,
                    self.field_type.size()
                ),
            });
        }
        // A per-field value of every norm, repeated over the field's channels: `[C]`.
        let per_channel = |field_values: &dyn Fn(&BatchNorm) -> Tensor<1>| {
            self.cat_runs(0, |run, bn| {
                let size = run.rep.size();
                field_values(bn)
                    .reshape([run.fields, 1])
                    .repeat_dim(1, size)
                    .reshape([run.fields * size])
            })
        };
        let scale = per_channel(&|bn| {
            bn.gamma.val() / bn.running_var.value().add_scalar(bn.epsilon).sqrt()
        });
        let mean = per_channel(&|bn| bn.running_mean.value());
        let beta = per_channel(&|bn| bn.beta.val());
        let weight = conv.weight.val();
        let bias = match &conv.bias {
            Some(b) => b.val(),
            None => Tensor::zeros([o], &weight.device()),
        };
        let bias = (bias - mean) * scale.clone() + beta;
        Ok(Conv2d {
            weight: Param::from_tensor((weight * scale.reshape([o, 1, 1, 1])).detach()),
            bias: Some(Param::from_tensor(bias.detach())),
            ..conv
        })
    }

    /// `f` on every run of equal fields with its norm, concatenated along `dim` in channel order.
    fn cat_runs<const D: usize>(
        &self,
        dim: usize,
        f: impl Fn(&FieldRun, &BatchNorm) -> Tensor<D>,
    ) -> Tensor<D> {
        let parts =
            self.field_type.runs().iter().zip(&self.norms).map(|(r, bn)| f(r, bn)).collect();
        Tensor::cat(parts, dim)
    }
}
