//! The building blocks of Diffusion Policy's conditional 1-D U-Net.
//!
//! - `Conv1dBlock`: Conv1d(k, pad k/2) -> GroupNorm(groups) -> Mish, on `[B, C, T]`;
//! - `ConditionalResidualBlock1d`: two Conv1dBlocks with FiLM between them
//!   (`Mish -> Linear(cond) -> scale * x + bias`, or `x + bias` without scale), plus a 1x1
//!   residual conv when the widths differ;
//! - `ResidualBlockConvs`: a block's convolutions as [`MatmulConv1d`]s, built once per
//!   forward or sampled chunk (the U-Net's training and sampling both run their convolutions through them);
//! - `sinusoidal_embedding`: `[sin(t w_i), cos(t w_i)]`, `w_i = exp(-i ln(10000) / (half - 1))`.

use burn::module::Module;
use burn::nn::conv::{Conv1d, Conv1dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, Linear, LinearConfig, PaddingConfig1d};
use burn::tensor::{Device, Tensor, TensorData};
use equi_nn::kernels::group_norm;

use crate::kernels::mish;

use crate::kernels::{HostWeights, MatmulConv1d};

/// Conv1d -> GroupNorm -> Mish.
#[derive(Module, Debug)]
pub struct Conv1dBlock {
    /// `block.0` in Diffusion Policy.
    pub conv: Conv1d,
    /// `block.1`.
    pub norm: GroupNorm,
}

impl Conv1dBlock {
    /// `cin -> cout` with a `k` kernel and `groups` norm groups.
    pub fn new(cin: usize, cout: usize, k: usize, groups: usize, device: &Device) -> Self {
        Self {
            conv: Conv1dConfig::new(cin, cout, k)
                .with_padding(PaddingConfig1d::Explicit(k / 2, k / 2))
                .init(device),
            norm: GroupNormConfig::new(groups, cout).init(device),
        }
    }

    /// `[B, cin, T] -> [B, cout, T]`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        mish(group_norm(&self.norm, self.conv.forward(x)))
    }

    /// [`Self::forward`], with `conv` (this block's conv as a matrix product) when given.
    pub fn forward_with(&self, conv: Option<&MatmulConv1d>, x: Tensor<3>) -> Tensor<3> {
        let y = match conv {
            Some(c) => c.forward(x),
            None => self.conv.forward(x),
        };
        mish(group_norm(&self.norm, y))
    }
}

/// The convolutions of a [`ConditionalResidualBlock1d`] as matrix products.
#[derive(Clone, Debug)]
pub struct ResidualBlockConvs {
    blocks: [MatmulConv1d; 2],
    residual: Option<MatmulConv1d>,
}

impl ResidualBlockConvs {
    /// `block`'s current weights, laid out for matrix products.
    pub fn of(block: &ConditionalResidualBlock1d) -> crate::Result<Self> {
        Ok(Self {
            blocks: [
                MatmulConv1d::from_conv1d(&block.blocks[0].conv)?,
                MatmulConv1d::from_conv1d(&block.blocks[1].conv)?,
            ],
            residual: block.residual_conv.as_ref().map(MatmulConv1d::from_conv1d).transpose()?,
        })
    }

    /// The same convolutions with their host copies in `p`.
    pub fn with_host_weights(self, p: HostWeights) -> Self {
        Self {
            blocks: self.blocks.map(|c| c.with_host_weights(p)),
            residual: self.residual.map(|c| c.with_host_weights(p)),
        }
    }
}

/// The FiLM-conditioned residual block.
#[derive(Module, Debug)]
pub struct ConditionalResidualBlock1d {
    /// The two conv blocks.
    pub blocks: Vec<Conv1dBlock>,
    /// `cond_encoder.1`: Linear(cond_dim, out or 2 out), after a Mish.
    pub cond_encoder: Linear,
    /// 1x1 conv when the widths differ.
    pub residual_conv: Option<Conv1d>,
    out_channels: usize,
    scale: bool,
}

impl ConditionalResidualBlock1d {
    /// `cin -> cout` conditioned on a `cond_dim` vector; `scale`: FiLM with scale and bias.
    pub fn new(
        cin: usize,
        cout: usize,
        cond_dim: usize,
        k: usize,
        groups: usize,
        scale: bool,
        device: &Device,
    ) -> Self {
        Self {
            blocks: vec![
                Conv1dBlock::new(cin, cout, k, groups, device),
                Conv1dBlock::new(cout, cout, k, groups, device),
            ],
            cond_encoder: LinearConfig::new(cond_dim, if scale { 2 * cout } else { cout })
                .init(device),
            residual_conv: (cin != cout).then(|| Conv1dConfig::new(cin, cout, 1).init(device)),
            out_channels: cout,
            scale,
        }
    }

    /// `x: [B, cin, T]`, `cond: [B, cond_dim]` -> `[B, cout, T]`.
    pub fn forward(&self, x: Tensor<3>, cond: Tensor<2>) -> Tensor<3> {
        self.forward_with(None, x, self.film(mish(cond)))
    }

    /// The FiLM projection `Linear(Mish(cond))` from `mish_cond = Mish(cond)` (which every
    /// block shares): `[B, cond_dim] -> [B, cout]` (bias only) or `[B, 2 cout]` (scale, then
    /// bias).
    pub fn film(&self, mish_cond: Tensor<2>) -> Tensor<2> {
        self.cond_encoder.forward(mish_cond)
    }

    /// The block on `x: [B, cin, T]` with FiLM values `embed` (`[B or 1, cout or 2 cout]`, see
    /// [`Self::film`]), and its convolutions as matrix products `convs` when given (the U-Net
    /// always gives them; burn's conv kernels otherwise).
    pub fn forward_with(
        &self,
        convs: Option<&ResidualBlockConvs>,
        x: Tensor<3>,
        embed: Tensor<2>,
    ) -> Tensor<3> {
        let out = self.blocks[0].forward_with(convs.map(|c| &c.blocks[0]), x.clone());
        let b = embed.dims()[0];
        let c = self.out_channels;
        let out = if self.scale {
            let e = embed.reshape([b, 2, c, 1]);
            let scale = e.clone().narrow(1, 0, 1).reshape([b, c, 1]);
            let bias = e.narrow(1, 1, 1).reshape([b, c, 1]);
            out * scale + bias
        } else {
            out + embed.reshape([b, c, 1])
        };
        let out = self.blocks[1].forward_with(convs.map(|c| &c.blocks[1]), out);
        let res = match (convs.and_then(|c| c.residual.as_ref()), &self.residual_conv) {
            (Some(m), _) => m.forward(x),
            (None, Some(r)) => r.forward(x),
            (None, None) => x,
        };
        out + res
    }
}

/// Sinusoidal embedding of timesteps: `[B] -> [B, dim]` (sin half, then cos half).
pub fn sinusoidal_embedding(timesteps: &[f32], dim: usize, device: &Device) -> Tensor<2> {
    let half = dim / 2;
    let scale = (10000f64).ln() / (half as f64 - 1.0);
    let mut v = Vec::with_capacity(timesteps.len() * dim);
    for &t in timesteps {
        let args: Vec<f32> = (0..half).map(|i| t * ((-(i as f64) * scale).exp() as f32)).collect();
        v.extend(args.iter().map(|a| a.sin()));
        v.extend(args.iter().map(|a| a.cos()));
    }
    Tensor::from_data(TensorData::new(v, [timesteps.len(), 2 * half]), device)
}
