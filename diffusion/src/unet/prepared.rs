//! The U-Net prepared for sampling one action chunk.
//!
//! Every FiLM projection is `W [dsed + G, C'] ` applied to `Mish([step(t), g])`, and Mish acts
//! per entry, so it splits as `Mish(step(t)) W_s + (Mish(g) W_g + b)`. Within a chunk `g` is
//! fixed and `t` runs over the scheduler's timesteps: the global half is computed once, the step
//! half is tabulated for all timesteps with one product per block, and the convolution weights
//! are laid out once ([`MatmulConv1d`](crate::kernels::MatmulConv1d)). A denoising step then reads only
//! the convolution and norm weights.

use std::borrow::Cow;

use burn::tensor::Tensor;

use super::conditional_unet1d::{ConditionalUnet1d, UnetConvs};
use crate::error::DiffusionError;
use crate::kernels::mish;

/// [`ConditionalUnet1d`] with the per-chunk work done (see the module docs).
#[derive(Debug)]
pub struct PreparedUnet1d<'a> {
    unet: &'a ConditionalUnet1d,
    convs: Cow<'a, UnetConvs>,
    /// Per block: `Mish(g) W_g + b`, `[B, C']` (`[1, C']`, the bias alone, without a condition).
    global_film: Vec<Tensor<2>>,
    /// Per block: `Mish(step(t)) W_s` for each tabulated timestep, `[n_t, C']`.
    step_film: Vec<Tensor<2>>,
    timesteps: Vec<usize>,
    batch: Option<usize>,
}

impl ConditionalUnet1d {
    /// Prepares sampling for the denoising `timesteps` with `global_cond: [B, G]` (None when the
    /// network has no global condition), laying out the convolutions' weights for this chunk.
    pub fn prepare(
        &self,
        timesteps: &[usize],
        global_cond: Option<Tensor<2>>,
    ) -> crate::Result<PreparedUnet1d<'_>> {
        self.prepare_cow(Cow::Owned(UnetConvs::of(self)?), timesteps, global_cond)
    }

    /// [`prepare`](Self::prepare) with weights laid out beforehand (`UnetConvs::of(self)`,
    /// once per set of weights: a checkpoint served for many chunks, or the parts of a batch).
    pub fn prepare_with<'a>(
        &'a self,
        convs: &'a UnetConvs,
        timesteps: &[usize],
        global_cond: Option<Tensor<2>>,
    ) -> crate::Result<PreparedUnet1d<'a>> {
        self.prepare_cow(Cow::Borrowed(convs), timesteps, global_cond)
    }

    fn prepare_cow<'a>(
        &'a self,
        convs: Cow<'a, UnetConvs>,
        timesteps: &[usize],
        global_cond: Option<Tensor<2>>,
    ) -> crate::Result<PreparedUnet1d<'a>> {
        let (device, batch) = match &global_cond {
            Some(g) => {
                let [b, d] = g.dims();
                if d != self.global_cond_dim() || d == 0 {
                    return Err(DiffusionError::Shape {
                        what: "ConditionalUnet1d global condition".into(),
                        reason: format!("got [{b}, {d}], expected [B, {}]", self.global_cond_dim()),
                    });
                }
                (g.device(), Some(b))
            }
            None if self.global_cond_dim() > 0 => {
                return Err(DiffusionError::Shape {
                    what: "ConditionalUnet1d global condition".into(),
                    reason: format!("missing, expected [B, {}]", self.global_cond_dim()),
                })
            }
            None => (self.step_linear1.weight.val().device(), None),
        };
        if timesteps.is_empty() {
            return Err(DiffusionError::Config {
                what: "ConditionalUnet1d::prepare".into(),
                reason: "no timesteps to tabulate".into(),
            });
        }
        let ts: Vec<f32> = timesteps.iter().map(|&t| t as f32).collect();
        let step = mish(self.step_embedding(&ts, &device));
        let global = global_cond.map(mish);
        let dsed = self.step_embed_dim();
        let (mut global_film, mut step_film) = (vec![], vec![]);
        for block in self.blocks() {
            let lin = &block.cond_encoder;
            let w = lin.weight.val();
            let [rows, out] = w.dims();
            step_film.push(step.clone().matmul(w.clone().narrow(0, 0, dsed)));
            let bias = match &lin.bias {
                Some(b) => b.val().reshape([1, out]),
                None => Tensor::zeros([1, out], &device),
            };
            global_film.push(match &global {
                Some(g) => g.clone().matmul(w.narrow(0, dsed, rows - dsed)) + bias,
                None => bias,
            });
        }
        Ok(PreparedUnet1d {
            unet: self,
            convs,
            global_film,
            step_film,
            timesteps: timesteps.to_vec(),
            batch,
        })
    }
}

impl PreparedUnet1d<'_> {
    /// The prediction for `sample: [B, T, input_dim]` at `timestep` (one of the prepared ones),
    /// equal to `ConditionalUnet1d::forward` with that timestep for every batch element.
    pub fn forward(&self, sample: Tensor<3>, timestep: usize) -> crate::Result<Tensor<3>> {
        let b = sample.dims()[0];
        self.unet.check_sample(sample.dims(), self.batch.unwrap_or(b))?;
        let i = self.timesteps.iter().position(|&t| t == timestep).ok_or_else(|| {
            DiffusionError::Config {
                what: "PreparedUnet1d".into(),
                reason: format!("timestep {timestep} was not prepared ({:?})", self.timesteps),
            }
        })?;
        let films: Vec<Tensor<2>> = self
            .global_film
            .iter()
            .zip(&self.step_film)
            .map(|(g, s)| g.clone() + s.clone().narrow(0, i, 1))
            .collect();
        Ok(self.unet.forward_with(&self.convs, sample, &films))
    }
}
