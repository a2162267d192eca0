//! The policy the CLI trains: a [`DiffusionPolicy`] around the configured image encoder, built
//! from a [`RunConfig`] and fitted normalisers.

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use diffusion::kernels::HostWeights;
use diffusion::normalizer::{LinearNormalizer, NormalizerMode};
use diffusion::policy::{DiffusionPolicy, DiffusionPolicyConfig, Sampler, SamplingWeights};
use diffusion::scheduler::DdpmSchedulerConfig;
use diffusion::unet::ConditionalUnet1dConfig;
use equi_core::se3::ProprioRepresentation;
use equi_nn::encoder::{
    EquiResNetEncoder, EquiResNetEncoderConfig, ExportedEquiResNet, FeatureRepresentation,
    ImageEncoder, PreparedCnnEncoder, PreparedEquiResNet, PreparedFaEncoder, PretrainedFaEncoder,
    PretrainedFaEncoderConfig, ResNetCnnEncoder, ResNetCnnEncoderConfig,
};

use crate::config::{EncoderKind, RunConfig, SamplerKind};
use crate::dataset::sampler::{proprio_dim, GRIPPER_STATE};
use crate::error::{Error, Result};

/// The image encoders of the study behind one module (a policy holds one, so the variants'
/// sizes do not matter).
#[derive(Module, Debug)]
#[allow(clippy::large_enum_variant)]
pub enum Encoder {
    /// The C_N-equivariant ResNet.
    Equi(EquiResNetEncoder),
    /// The CNN baseline.
    Cnn(ResNetCnnEncoder),
    /// ResNet + AttentionPool2d, Frame-Averaged over C_N (C_1 for plain `pretrain`); it
    /// takes images in [0, 1].
    Pretrained(PretrainedFaEncoder),
}

/// [`ImageEncoder`] for an enum of the three encoder kinds (`Equi`, `Cnn`, `Pretrained`), each
/// variant delegating; images come in [-1, 1], and the Frame-Averaged ResNet takes them in
/// [0, 1].
macro_rules! delegate_image_encoder {
    ($ty:ty) => {
        impl ImageEncoder for $ty {
            fn encode(&self, images: Tensor<4>) -> equi_nn::Result<Tensor<2>> {
                match self {
                    Self::Equi(e) => e.encode(images),
                    Self::Cnn(e) => e.encode(images),
                    Self::Pretrained(e) => e.encode((images + 1.0) / 2.0),
                }
            }

            fn output(&self) -> FeatureRepresentation {
                match self {
                    Self::Equi(e) => e.output(),
                    Self::Cnn(e) => e.output(),
                    Self::Pretrained(e) => e.output(),
                }
            }
        }
    };
}

delegate_image_encoder!(Encoder);

impl Encoder {
    /// The encoder as inference runs it on fixed weights: the equivariant encoder exported
    /// (filters expanded, norms folded), the others as they are. [`Exported::prepare`] then
    /// lays every convolution's weights out once.
    pub fn export(&self) -> Exported<'_> {
        match self {
            Self::Equi(e) => Exported::Equi(e.export()),
            Self::Cnn(e) => Exported::Cnn(e),
            Self::Pretrained(e) => Exported::Pretrained(e),
        }
    }
}

/// [`Encoder::export`]'s inference form of an encoder.
#[allow(clippy::large_enum_variant)]
pub enum Exported<'a> {
    /// The equivariant encoder as plain convolutions.
    Equi(ExportedEquiResNet),
    /// The CNN baseline.
    Cnn(&'a ResNetCnnEncoder),
    /// The Frame-Averaged ResNet.
    Pretrained(&'a PretrainedFaEncoder),
}

impl Exported<'_> {
    /// Every convolution with its weights laid out once: the function of the [`Encoder`] it
    /// was exported from, to the export's rounding (within 1e-6 relative of the equivariant
    /// modules' features; the other encoders' bits).
    pub fn prepare(&self) -> PreparedEncoder<'_> {
        match self {
            Self::Equi(e) => PreparedEncoder::Equi(e.prepare()),
            Self::Cnn(e) => PreparedEncoder::Cnn(e.prepare()),
            Self::Pretrained(e) => PreparedEncoder::Pretrained(e.prepare()),
        }
    }
}

/// [`Exported::prepare`]'s encoder, what `serve` and evaluation encode with.
pub enum PreparedEncoder<'a> {
    /// The exported equivariant encoder.
    Equi(PreparedEquiResNet<'a>),
    /// The CNN baseline.
    Cnn(PreparedCnnEncoder<'a>),
    /// The Frame-Averaged ResNet; it takes images in [0, 1].
    Pretrained(PreparedFaEncoder<'a>),
}

delegate_image_encoder!(PreparedEncoder<'_>);

impl PreparedEncoder<'_> {
    /// The same encoder with its Winograd layers' products in `precision` (bfloat16: features
    /// within 1e-2 of f32's, see `equi_nn::kernels::PreparedConvs::with_host_weights`).
    pub fn with_host_weights(self, precision: HostWeights) -> Self {
        match self {
            Self::Equi(e) => Self::Equi(e.with_host_weights(precision)),
            Self::Cnn(e) => Self::Cnn(e.with_host_weights(precision)),
            Self::Pretrained(e) => Self::Pretrained(e.with_host_weights(precision)),
        }
    }
}

/// The trained policy.
pub type Policy = DiffusionPolicy<Encoder>;

/// Runs `f` with `policy`'s weights laid out once for many chunks, as `serve` and evaluation
/// sample: the encoder exported and prepared ([`Encoder::export`]), the U-Net's convolutions
/// as its products read them.
pub fn with_sampling_weights<T>(
    policy: &Policy,
    f: impl FnOnce(&SamplingWeights) -> Result<T>,
) -> Result<T> {
    let exported = policy.encoder.export();
    let encoder = exported.prepare().with_host_weights(policy.host_weights());
    f(&SamplingWeights { unet: policy.unet_convs()?, encoder: &encoder })
}

/// Max-pool sizes of the four stages for a stem output of `size` pixels: 2 or 3 where they
/// divide evenly, ending as close to 3x3 (the head's kernel) as possible.
pub fn pools_for(size: usize) -> Vec<usize> {
    let mut left = size;
    (0..4)
        .map(|_| {
            let p =
                [2, 3].into_iter().find(|&p| left.is_multiple_of(p) && left / p >= 3).unwrap_or(1);
            left /= p;
            p
        })
        .collect()
}

/// The configured encoder.
pub fn encoder(config: &RunConfig, device: &Device) -> Result<Encoder> {
    let nn = |e: equi_nn::NnError| Error::Invalid(format!("{} encoder: {e}", config.method()));
    Ok(match config.encoder {
        EncoderKind::Equi => {
            let f = &config.equi_fields;
            Encoder::Equi(
                EquiResNetEncoderConfig::new()
                    .with_group_order(config.group_order)
                    .with_in_channels(config.channels())
                    .with_input_size(config.crop)
                    .with_stem_fields(f[0])
                    .with_stage_fields(f[1..5].to_vec())
                    .with_pools(pools_for(config.crop.saturating_sub(4)))
                    .with_out_fields(f[5])
                    .with_zero_init_residual(config.zero_init_residual)
                    .with_keypoint_fields(config.equi_keypoints)
                    .with_nonlinearity(config.equi_activation.nonlinearity())
                    .init(device)
                    .map_err(nn)?,
            )
        }
        EncoderKind::Cnn => Encoder::Cnn(
            ResNetCnnEncoderConfig::new()
                .with_in_channels(config.channels())
                .with_width(config.cnn_width)
                .init(device)
                .map_err(nn)?,
        ),
        EncoderKind::Pretrain | EncoderKind::PretrainFa => {
            if config.channels() != 3 {
                return Err(Error::Invalid(format!(
                    "{}: the pretrained encoders take the eye-in-hand camera only",
                    config.method()
                )));
            }
            let n = if config.encoder == EncoderKind::Pretrain { 1 } else { config.group_order };
            let e = PretrainedFaEncoderConfig::new()
                .with_group_order(n)
                .with_input_size(config.crop)
                .with_crop_size(config.crop)
                .with_width(config.cnn_width)
                .with_features(8 * config.cnn_width)
                .init(device)
                .map_err(nn)?;
            Encoder::Pretrained(match &config.pretrained {
                Some(p) => e.load_torchvision(p).map_err(nn)?,
                None => e,
            })
        }
    })
}

/// The diffusion policy configuration.
pub fn policy_config(config: &RunConfig) -> DiffusionPolicyConfig {
    let proprio = proprio_dim(config.proprio.representation());
    DiffusionPolicyConfig::new(
        proprio,
        ConditionalUnet1dConfig::new(10)
            .with_down_dims(config.down_dims.clone())
            .with_diffusion_step_embed_dim(config.step_embed_dim),
        DdpmSchedulerConfig::new()
            .with_num_train_timesteps(config.train_timesteps)
            .with_prediction_type(config.prediction.prediction_type()),
    )
    .with_horizon(config.horizon)
    .with_n_obs_steps(config.n_obs_steps)
    .with_n_action_steps(config.n_action_steps)
    .with_sampler(match config.sampler {
        SamplerKind::Ddpm => Sampler::Ddpm,
        SamplerKind::Ddim => Sampler::Ddim(config.ddim_steps),
    })
    .with_action_representation(config.actions.representation())
    .with_host_weights(config.precision.host_weights())
}

/// The paper's per-feature normalisation: positions and gripper range-normalised to [-1, 1],
/// rotations (6D or quaternion) unchanged.
pub fn action_modes() -> Vec<NormalizerMode> {
    use NormalizerMode::*;
    [vec![Range; 3], vec![Identity; 6], vec![Range]].concat()
}

/// Normalisation of the proprioception of one step.
pub fn proprio_modes(p: ProprioRepresentation) -> Vec<NormalizerMode> {
    use NormalizerMode::*;
    let rotation = match p {
        ProprioRepresentation::World => 4,
        ProprioRepresentation::GripperRelative => 6,
    };
    [vec![Range; 3], vec![Identity; rotation], vec![Range; GRIPPER_STATE]].concat()
}

/// Builds the policy with normalisers fitted on `actions` (`[samples, 10]`) and `proprio`
/// (`[samples, P]`) values.
pub fn build(
    config: &RunConfig,
    actions: &[f32],
    proprio: &[f32],
    device: &Device,
) -> Result<Policy> {
    let p = config.proprio.representation();
    let a = LinearNormalizer::fit(actions, 10, &action_modes(), device)?;
    let q = LinearNormalizer::fit(proprio, proprio_dim(p), &proprio_modes(p), device)?;
    Ok(policy_config(config).init(encoder(config, device)?, a, q, device)?)
}

/// The configured policy with random weights and shape-correct placeholder normalisers: the
/// skeleton a checkpoint is loaded into (its normalisers are part of the record), or a model
/// to time.
pub fn untrained(config: &RunConfig, device: &Device) -> Result<Policy> {
    let p = proprio_dim(config.proprio.representation());
    build(config, &[0.0; 10], &vec![0.0; p], device)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pools_end_at_the_heads_kernel() {
        assert_eq!(pools_for(72), [2, 2, 2, 3], "the paper's 76x76 input");
        assert_eq!(pools_for(36), [2, 2, 3, 1]);
        assert_eq!(pools_for(28), [2, 2, 1, 1]);
    }

    /// The preset's policy samples the same chunks with the batch cut into parts (evaluation's
    /// data parallelism), to the bit in the encoder and within 1e-5 after the U-Net: its
    /// products take the narrow-matrix kernel or the GEMM by their column count (batch times
    /// horizon), which sums in another order.
    #[test]
    fn the_presets_policy_samples_the_same_chunks_in_parts() {
        use crate::config::{Preset, RunConfig};
        use burn::tensor::Distribution;
        use diffusion::policy::ObservationBatch;
        let config = RunConfig::preset(Preset::Cpu);
        let device = Device::flex();
        device.seed(3);
        let policy = untrained(&config, &device).unwrap();
        let (b, s, p) = (5, config.crop, proprio_dim(config.proprio.representation()));
        let obs = ObservationBatch {
            images: Tensor::random([b, 1, 3, s, s], Distribution::Uniform(-1.0, 1.0), &device),
            proprio: Tensor::random([b, 1, p], Distribution::Uniform(-1.0, 1.0), &device),
        };
        let values = |t: Tensor<2>| -> Vec<f32> { t.into_data().try_to_vec().unwrap() };
        let halves = [0..2, 2..5]
            .map(|r| values(policy.global_condition(&obs.narrow(r.start, r.len())).unwrap()));
        assert_eq!(halves.concat(), values(policy.global_condition(&obs).unwrap()));
        // Draws made once (the device's generator is shared by tests running at once).
        let shape = [b, config.horizon, 10];
        let x_t = Tensor::<3>::random(shape, Distribution::Normal(0.0, 1.0), &device);
        let sample = |parts: usize| -> Vec<f32> {
            let x = policy.sample_horizon_from(&obs, x_t.clone(), &[], parts).unwrap();
            x.into_data().try_to_vec().unwrap()
        };
        let whole = sample(1);
        assert!(whole.iter().any(|&v| (v - whole[0]).abs() > 1e-3));
        for parts in [2, 3] {
            for (i, (a, g)) in whole.iter().zip(sample(parts)).enumerate() {
                assert!((a - g).abs() <= 1e-5, "{parts} parts, value {i}: {g} vs {a}");
            }
        }
    }
}
