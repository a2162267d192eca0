//! Diffusion Policy's ConditionalUnet1D (`conditional_unet1d.py`): a 1-D U-Net over the action
//! horizon, conditioned by FiLM on `[step embedding, global condition]`.
//!
//! Down path: two residual blocks per level, Conv1d(3, stride 2, pad 1) except at the last level;
//! two mid blocks; up path: concat the skip, two residual blocks, ConvTranspose1d(4, 2, 1);
//! final Conv1dBlock + 1x1 conv. Step embedding: sinusoidal(d), Linear(d, 4d), Mish,
//! Linear(4d, d). Parameter names map onto Diffusion Policy's state_dict keys
//! ([`ConditionalUnet1d::load_diffusion_policy`]).

use std::path::Path;

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv1d, Conv1dConfig, ConvTranspose1d, ConvTranspose1dConfig};
use burn::nn::{Linear, LinearConfig, PaddingConfig1d};
use burn::store::{ModuleSnapshot, PyTorchToBurnAdapter, SafetensorsStore};
use burn::tensor::{Device, Tensor};

use super::blocks::{
    sinusoidal_embedding, ConditionalResidualBlock1d, Conv1dBlock, ResidualBlockConvs,
};
use crate::error::DiffusionError;
use crate::kernels::mish;
use crate::kernels::{HostWeights, MatmulConv1d};

/// Configuration of a [`ConditionalUnet1d`]; defaults follow the paper.
#[derive(Config, Debug)]
pub struct ConditionalUnet1dConfig {
    /// Action dimension (channels of the sample).
    pub input_dim: usize,
    /// Global condition size (observation features), 0 for none.
    #[config(default = 0)]
    pub global_cond_dim: usize,
    /// Step embedding size.
    #[config(default = 128)]
    pub diffusion_step_embed_dim: usize,
    /// Channels per level.
    #[config(default = "vec![512, 1024, 2048]")]
    pub down_dims: Vec<usize>,
    /// Conv kernel size.
    #[config(default = 5)]
    pub kernel_size: usize,
    /// GroupNorm groups.
    #[config(default = 8)]
    pub n_groups: usize,
    /// FiLM with scale and bias (else bias only).
    #[config(default = true)]
    pub cond_predict_scale: bool,
}

/// One down level: two residual blocks and an optional downsampling conv.
#[derive(Module, Debug)]
pub struct DownLevel {
    /// First residual block.
    pub res1: ConditionalResidualBlock1d,
    /// Second residual block.
    pub res2: ConditionalResidualBlock1d,
    /// Conv1d(3, stride 2, pad 1), absent at the last level.
    pub downsample: Option<Conv1d>,
}

/// One up level: two residual blocks and the upsampling transposed conv.
#[derive(Module, Debug)]
pub struct UpLevel {
    /// First residual block (takes the concatenated skip).
    pub res1: ConditionalResidualBlock1d,
    /// Second residual block.
    pub res2: ConditionalResidualBlock1d,
    /// ConvTranspose1d(4, stride 2, pad 1).
    pub upsample: ConvTranspose1d,
}

/// The conditional 1-D U-Net (see the module docs).
#[derive(Module, Debug)]
pub struct ConditionalUnet1d {
    /// `diffusion_step_encoder.1`.
    pub step_linear1: Linear,
    /// `diffusion_step_encoder.3`.
    pub step_linear2: Linear,
    /// Down levels.
    pub down_modules: Vec<DownLevel>,
    /// The two mid blocks.
    pub mid_modules: Vec<ConditionalResidualBlock1d>,
    /// Up levels.
    pub up_modules: Vec<UpLevel>,
    /// `final_conv.0`.
    pub final_block: Conv1dBlock,
    /// `final_conv.1`.
    pub final_conv: Conv1d,
    step_embed_dim: usize,
    input_dim: usize,
    global_cond_dim: usize,
}

impl ConditionalUnet1dConfig {
    /// Builds the network.
    pub fn init(&self, device: &Device) -> crate::Result<ConditionalUnet1d> {
        let bad =
            |reason: String| DiffusionError::Config { what: "ConditionalUnet1d".into(), reason };
        if self.down_dims.is_empty() || self.input_dim == 0 {
            return Err(bad("needs at least one level and input_dim >= 1".into()));
        }
        if self.n_groups == 0 {
            return Err(bad("n_groups must be >= 1".into()));
        }
        if let Some(d) = self.down_dims.iter().find(|&&d| !d.is_multiple_of(self.n_groups)) {
            return Err(bad(format!("width {d} is not divisible by n_groups {}", self.n_groups)));
        }
        if self.kernel_size.is_multiple_of(2) {
            return Err(bad(format!(
                "kernel size {} must be odd to keep the horizon",
                self.kernel_size
            )));
        }
        let dsed = self.diffusion_step_embed_dim;
        if dsed < 4 || !dsed.is_multiple_of(2) {
            return Err(bad(format!("step embedding {dsed} must be even and >= 4")));
        }
        let cond = dsed + self.global_cond_dim;
        let (k, g, s) = (self.kernel_size, self.n_groups, self.cond_predict_scale);
        let block = |a, b| ConditionalResidualBlock1d::new(a, b, cond, k, g, s, device);
        let mut dims = vec![self.input_dim];
        dims.extend(&self.down_dims);
        let in_out: Vec<(usize, usize)> = dims.windows(2).map(|w| (w[0], w[1])).collect();
        let down_modules = in_out
            .iter()
            .enumerate()
            .map(|(i, &(a, b))| DownLevel {
                res1: block(a, b),
                res2: block(b, b),
                downsample: (i + 1 < in_out.len()).then(|| {
                    Conv1dConfig::new(b, b, 3)
                        .with_stride(2)
                        .with_padding(PaddingConfig1d::Explicit(1, 1))
                        .init(device)
                }),
            })
            .collect();
        let mid = *dims.last().expect("levels");
        let up_modules = in_out[1..]
            .iter()
            .rev()
            .map(|&(a, b)| UpLevel {
                res1: block(2 * b, a),
                res2: block(a, a),
                upsample: ConvTranspose1dConfig::new([a, a], 4)
                    .with_stride(2)
                    .with_padding(1)
                    .init(device),
            })
            .collect();
        let start = self.down_dims[0];
        Ok(ConditionalUnet1d {
            step_linear1: LinearConfig::new(dsed, 4 * dsed).init(device),
            step_linear2: LinearConfig::new(4 * dsed, dsed).init(device),
            down_modules,
            mid_modules: vec![block(mid, mid), block(mid, mid)],
            up_modules,
            final_block: Conv1dBlock::new(start, start, k, g, device),
            final_conv: Conv1dConfig::new(start, self.input_dim, 1).init(device),
            step_embed_dim: dsed,
            input_dim: self.input_dim,
            global_cond_dim: self.global_cond_dim,
        })
    }
}

impl ConditionalUnet1d {
    /// The FiLM condition `[step embedding, global condition]`: `[B, dsed + global]`. It is the
    /// same for every denoising step of one action chunk but the step embedding.
    pub fn condition(
        &self,
        timesteps: &[f32],
        global_cond: Option<Tensor<2>>,
        device: &Device,
    ) -> crate::Result<Tensor<2>> {
        let step = self.step_embedding(timesteps, device);
        match (global_cond, self.global_cond_dim) {
            (None, 0) => Ok(step),
            (Some(g), d) if g.dims() == [timesteps.len(), d] && d > 0 => {
                Ok(Tensor::cat(vec![step, g], 1))
            }
            (g, d) => Err(DiffusionError::Shape {
                what: "ConditionalUnet1d global condition".into(),
                reason: format!(
                    "got {:?}, expected [{}, {d}]",
                    g.map(|t| t.dims()),
                    timesteps.len()
                ),
            }),
        }
    }

    /// Checks `sample: [B, T, input_dim]` against the network and `b` timesteps.
    pub(crate) fn check_sample(&self, dims: [usize; 3], b: usize) -> crate::Result<()> {
        let [n, t, d] = dims;
        let factor = 1 << (self.down_modules.len() - 1);
        if d != self.input_dim || b != n || !t.is_multiple_of(factor) {
            return Err(DiffusionError::Shape {
                what: "ConditionalUnet1d".into(),
                reason: format!(
                    "sample [{n}, {t}, {d}] with {b} timesteps: expected [B, T, {}], B timesteps, T divisible by {factor}",
                    self.input_dim
                ),
            });
        }
        Ok(())
    }

    /// `sample: [B, T, input_dim]`, one timestep per batch element, `global_cond: [B, G]` ->
    /// the prediction `[B, T, input_dim]`. T must be divisible by 2^(levels - 1). The
    /// convolutions run as matrix products ([`UnetConvs`]), differentiable in the weights; for
    /// many denoising steps of one chunk, [`Self::prepare`] lays them out once.
    pub fn forward(
        &self,
        sample: Tensor<3>,
        timesteps: &[f32],
        global_cond: Option<Tensor<2>>,
    ) -> crate::Result<Tensor<3>> {
        self.check_sample(sample.dims(), timesteps.len())?;
        let cond = self.condition(timesteps, global_cond, &sample.device())?;
        let cond = mish(cond);
        let films: Vec<Tensor<2>> = self.blocks().iter().map(|r| r.film(cond.clone())).collect();
        Ok(self.forward_with(&UnetConvs::of(self)?, sample, &films))
    }

    /// Every residual block in forward order (down levels, mid, up levels).
    pub fn blocks(&self) -> Vec<&ConditionalResidualBlock1d> {
        let mut v = vec![];
        for l in &self.down_modules {
            v.extend([&l.res1, &l.res2]);
        }
        v.extend(&self.mid_modules);
        for l in &self.up_modules {
            v.extend([&l.res1, &l.res2]);
        }
        v
    }

    /// The global condition's size (0 for none).
    pub fn global_cond_dim(&self) -> usize {
        self.global_cond_dim
    }

    /// The step embedding's size.
    pub fn step_embed_dim(&self) -> usize {
        self.step_embed_dim
    }

    /// The step embedding MLP on sinusoidal features: `[n] -> [n, dsed]`.
    pub fn step_embedding(&self, timesteps: &[f32], device: &Device) -> Tensor<2> {
        let emb = sinusoidal_embedding(timesteps, self.step_embed_dim, device);
        self.step_linear2.forward(mish(self.step_linear1.forward(emb)))
    }

    /// The network on `sample: [B, T, input_dim]` with one FiLM value per residual block (in
    /// [`Self::blocks`] order, `[B or 1, C or 2C]`) and its convolutions as the matrix products
    /// `convs`.
    pub(crate) fn forward_with(
        &self,
        convs: &UnetConvs,
        sample: Tensor<3>,
        films: &[Tensor<2>],
    ) -> Tensor<3> {
        let mut film = films.iter().cloned();
        let mut next = || film.next().expect("one FiLM value per residual block");
        let mut x = sample.swap_dims(1, 2);
        let mut skips = vec![];
        for (level, c) in self.down_modules.iter().zip(&convs.down) {
            x = level.res1.forward_with(Some(&c.0), x, next());
            x = level.res2.forward_with(Some(&c.1), x, next());
            skips.push(x.clone());
            if let Some(m) = &c.2 {
                x = m.forward(x);
            }
        }
        for (m, c) in self.mid_modules.iter().zip(&convs.mid) {
            x = m.forward_with(Some(c), x, next());
        }
        for (level, c) in self.up_modules.iter().zip(&convs.up) {
            let skip = skips.pop().expect("one skip per level");
            x = Tensor::cat(vec![x, skip], 1);
            x = level.res1.forward_with(Some(&c.0), x, next());
            x = level.res2.forward_with(Some(&c.1), x, next());
            x = c.2.forward(x);
        }
        let x = self.final_block.forward_with(Some(&convs.final_block), x);
        convs.final_conv.forward(x).swap_dims(1, 2)
    }

    /// Loads a Diffusion Policy `ConditionalUnet1D` state_dict saved as safetensors, with its
    /// original key names. Missing, unexpected and mis-shaped keys are errors listing the keys.
    pub fn load_diffusion_policy(mut self, path: impl AsRef<Path>) -> crate::Result<Self> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let fail =
            |reason: String| DiffusionError::Config { what: format!("loading {file}"), reason };
        if !path.is_file() {
            return Err(fail("no such file".into()));
        }
        let mut store = SafetensorsStore::from_file(path)
            .with_from_adapter(PyTorchToBurnAdapter)
            .with_key_remapping(r"^diffusion_step_encoder\.1\.", "step_linear1.")
            .with_key_remapping(r"^diffusion_step_encoder\.3\.", "step_linear2.")
            .with_key_remapping(r"blocks\.(\d)\.block\.0\.", "blocks.$1.conv.")
            .with_key_remapping(r"blocks\.(\d)\.block\.1\.", "blocks.$1.norm.")
            .with_key_remapping(r"cond_encoder\.1\.", "cond_encoder.")
            .with_key_remapping(r"^(down|up)_modules\.(\d+)\.0\.", "${1}_modules.$2.res1.")
            .with_key_remapping(r"^(down|up)_modules\.(\d+)\.1\.", "${1}_modules.$2.res2.")
            .with_key_remapping(r"^down_modules\.(\d+)\.2\.conv\.", "down_modules.$1.downsample.")
            .with_key_remapping(r"^up_modules\.(\d+)\.2\.conv\.", "up_modules.$1.upsample.")
            .with_key_remapping(r"^final_conv\.0\.block\.0\.", "final_block.conv.")
            .with_key_remapping(r"^final_conv\.0\.block\.1\.", "final_block.norm.")
            .with_key_remapping(r"^final_conv\.1\.", "final_conv.")
            .allow_partial(true);
        let result = self.load_from(&mut store).map_err(|e| fail(format!("{e}")))?;
        if !result.errors.is_empty() {
            let errs: Vec<String> = result.errors.iter().map(|e| format!("{e}")).collect();
            return Err(fail(format!("mis-shaped or unreadable keys: {}", errs.join("; "))));
        }
        if !result.missing.is_empty() {
            let keys: Vec<&str> = result.missing.iter().map(|(k, _)| k.as_str()).collect();
            return Err(fail(format!("missing keys: {}", keys.join(", "))));
        }
        if !result.unused.is_empty() {
            return Err(fail(format!("unexpected keys: {}", result.unused.join(", "))));
        }
        Ok(self)
    }
}

/// Every convolution of a [`ConditionalUnet1d`] as a matrix product, in forward order: the
/// weights laid out once per sampled chunk ([`ConditionalUnet1d::prepare`]).
#[derive(Clone, Debug)]
pub struct UnetConvs {
    down: Vec<(ResidualBlockConvs, ResidualBlockConvs, Option<MatmulConv1d>)>,
    mid: Vec<ResidualBlockConvs>,
    up: Vec<(ResidualBlockConvs, ResidualBlockConvs, MatmulConv1d)>,
    final_block: MatmulConv1d,
    final_conv: MatmulConv1d,
}

impl UnetConvs {
    /// `unet`'s current weights.
    pub fn of(unet: &ConditionalUnet1d) -> crate::Result<Self> {
        let res = ResidualBlockConvs::of;
        Ok(Self {
            down: unet
                .down_modules
                .iter()
                .map(|l| {
                    Ok((
                        res(&l.res1)?,
                        res(&l.res2)?,
                        l.downsample.as_ref().map(MatmulConv1d::from_conv1d).transpose()?,
                    ))
                })
                .collect::<crate::Result<_>>()?,
            mid: unet.mid_modules.iter().map(res).collect::<crate::Result<_>>()?,
            up: unet
                .up_modules
                .iter()
                .map(|l| {
                    Ok((
                        res(&l.res1)?,
                        res(&l.res2)?,
                        MatmulConv1d::from_conv_transpose1d(&l.upsample)?,
                    ))
                })
                .collect::<crate::Result<_>>()?,
            final_block: MatmulConv1d::from_conv1d(&unet.final_block.conv)?,
            final_conv: MatmulConv1d::from_conv1d(&unet.final_conv)?,
        })
    }

    /// The same convolutions with the host copies that batch-1 sampling reads in `p`
    /// ([`HostWeights::Bf16`] halves the bytes a denoising step reads).
    pub fn with_host_weights(self, p: HostWeights) -> Self {
        let res = |r: ResidualBlockConvs| r.with_host_weights(p);
        let conv = |c: MatmulConv1d| c.with_host_weights(p);
        Self {
            down: self.down.into_iter().map(|(a, b, d)| (res(a), res(b), d.map(conv))).collect(),
            mid: self.mid.into_iter().map(res).collect(),
            up: self.up.into_iter().map(|(a, b, u)| (res(a), res(b), conv(u))).collect(),
            final_block: conv(self.final_block),
            final_conv: conv(self.final_conv),
        }
    }
}
