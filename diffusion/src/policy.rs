//! DiffusionPolicy: an image encoder (the equi-nn interface) plus proprioception give the global
//! condition of a ConditionalUnet1d that denoises a horizon of (normalised) actions with DDPM.
//!
//! Observation: images `[B, n_obs, C, H, W]`, proprioception `[B, n_obs, P]`; actions
//! `[B, horizon, A]`. The condition is `[encoder(images) per step, normalised proprio]`
//! flattened, `n_obs * (F + P)` values. The executed chunk is steps
//! `n_obs - 1 .. n_obs - 1 + n_action_steps` of the sampled horizon (Diffusion Policy).

use burn::config::Config;
use burn::module::Module;
use burn::tensor::{Device, Distribution, Tensor};
use equi_core::se3::{ActionRepresentation, Pose, ACTION_DIM};
use equi_nn::encoder::ImageEncoder;
use rayon::prelude::*;

use crate::error::DiffusionError;
use crate::kernels::HostWeights;
use crate::normalizer::LinearNormalizer;
use crate::scheduler::{
    DdimScheduler, DdimSchedulerConfig, DdpmScheduler, DdpmSchedulerConfig, PredictionType,
};
use crate::unet::{ConditionalUnet1d, ConditionalUnet1dConfig, UnetConvs};

/// An executed action chunk decoded to absolute poses.
#[derive(Clone, Debug, PartialEq)]
pub struct AbsoluteChunk {
    /// `[B, n_action_steps, 10]` absolute `[pos, rot6d, gripper]` actions, row-major.
    pub actions: Vec<f32>,
    /// Sampled horizon steps whose rotation could not be decoded and was replaced by "no turn".
    pub repaired_rotations: usize,
}

/// Configuration of a [`DiffusionPolicy`]; defaults are the paper's.
#[derive(Config, Debug)]
pub struct DiffusionPolicyConfig {
    /// Action vector size A (10: position, rotation 6D, gripper).
    #[config(default = 10)]
    pub action_dim: usize,
    /// Proprioception size P per observation step.
    pub proprio_dim: usize,
    /// Predicted action steps.
    #[config(default = 16)]
    pub horizon: usize,
    /// Observation steps.
    #[config(default = 2)]
    pub n_obs_steps: usize,
    /// Executed action steps.
    #[config(default = 8)]
    pub n_action_steps: usize,
    /// The U-Net (its `input_dim` and `global_cond_dim` are set from the policy).
    pub unet: ConditionalUnet1dConfig,
    /// The noise scheduler (training, and DDPM sampling).
    pub scheduler: DdpmSchedulerConfig,
    /// How chunks are sampled.
    #[config(default = "Sampler::Ddpm")]
    pub sampler: Sampler,
    /// The action representation the actions are expressed in (the data pipeline encodes with
    /// it; [`DiffusionPolicy::predict_absolute`] decodes back to absolute poses).
    #[config(default = "ActionRepresentation::Relative")]
    pub action_representation: ActionRepresentation,
    /// The precision of the U-Net weights that batch-1 sampling on a CPU device reads
    /// ([`HostWeights`]); the module's own weights stay f32.
    #[config(default = "HostWeights::F32")]
    pub host_weights: HostWeights,
}

/// The sampler used at inference.
#[derive(Config, Debug, Copy, PartialEq)]
pub enum Sampler {
    /// DDPM over every inference timestep of the scheduler (100 in the paper).
    Ddpm,
    /// DDIM (eta 0) with this many steps, on the same noise schedule.
    Ddim(usize),
}

/// A batch of observations.
#[derive(Clone, Debug)]
pub struct ObservationBatch {
    /// `[B, n_obs, C, H, W]`.
    pub images: Tensor<5>,
    /// `[B, n_obs, P]`.
    pub proprio: Tensor<3>,
}

impl ObservationBatch {
    /// The batch size `B`; an error when the images' and the proprioception's differ.
    pub fn batch_size(&self) -> crate::Result<usize> {
        let (b, pb) = (self.images.dims()[0], self.proprio.dims()[0]);
        if b != pb {
            return Err(shape_err(
                "DiffusionPolicy observation",
                format!(
                    "images {:?} and proprio {:?} have different batch sizes",
                    self.images.dims(),
                    self.proprio.dims()
                ),
            ));
        }
        Ok(b)
    }

    /// The `len` observations from batch index `start` on.
    pub fn narrow(&self, start: usize, len: usize) -> Self {
        Self {
            images: self.images.clone().narrow(0, start, len),
            proprio: self.proprio.clone().narrow(0, start, len),
        }
    }
}

/// `(start, len)` of `parts` near-equal parts of a batch of `b` (at least one part, at most
/// `b` when `b > 0`): part `k` starts at `k b / parts`.
pub fn part_bounds(b: usize, parts: usize) -> impl Iterator<Item = (usize, usize)> {
    let parts = parts.min(b).max(1);
    (0..parts).map(move |k| (k * b / parts, (k + 1) * b / parts - k * b / parts))
}

/// What sampling reads that stays fixed across chunks, laid out once by a server or an
/// evaluation: the U-Net's weights as its products read them, and the encoder of the global
/// condition, the policy's own or an inference form of it with the same function (e.g. its
/// filters expanded and laid out once).
pub struct SamplingWeights<'a> {
    /// The U-Net's convolutions ([`DiffusionPolicy::unet_convs`]).
    pub unet: UnetConvs,
    /// The image encoder.
    pub encoder: &'a (dyn ImageEncoder + Sync),
}

/// The diffusion policy (see the module docs).
#[derive(Module, Debug)]
pub struct DiffusionPolicy<E> {
    /// The image encoder.
    pub encoder: E,
    /// The denoiser.
    pub unet: ConditionalUnet1d,
    /// Action normaliser (fitted on the dataset).
    pub action_normalizer: LinearNormalizer,
    /// Proprioception normaliser.
    pub proprio_normalizer: LinearNormalizer,
    #[module(skip)]
    scheduler: DdpmScheduler,
    #[module(skip)]
    ddim: Option<DdimScheduler>,
    #[module(skip)]
    action_representation: ActionRepresentation,
    #[module(skip)]
    host_weights: HostWeights,
    horizon: usize,
    n_obs_steps: usize,
    n_action_steps: usize,
    action_dim: usize,
    proprio_dim: usize,
}

fn shape_err(what: &str, reason: String) -> DiffusionError {
    DiffusionError::Shape { what: what.into(), reason }
}

impl DiffusionPolicyConfig {
    /// Builds the policy around `encoder` and fitted normalisers.
    pub fn init<E: ImageEncoder + Module>(
        &self,
        encoder: E,
        action_normalizer: LinearNormalizer,
        proprio_normalizer: LinearNormalizer,
        device: &burn::tensor::Device,
    ) -> crate::Result<DiffusionPolicy<E>> {
        let bad =
            |reason: String| DiffusionError::Config { what: "DiffusionPolicy".into(), reason };
        if self.n_obs_steps == 0 || self.n_action_steps == 0 {
            return Err(bad("n_obs_steps and n_action_steps must be >= 1".into()));
        }
        if self.horizon < self.n_obs_steps + self.n_action_steps - 1 {
            return Err(bad(format!(
                "horizon {} is shorter than n_obs_steps + n_action_steps - 1 = {}",
                self.horizon,
                self.n_obs_steps + self.n_action_steps - 1
            )));
        }
        if action_normalizer.features() != self.action_dim
            || proprio_normalizer.features() != self.proprio_dim
        {
            return Err(bad(format!(
                "normalisers for {} actions / {} proprio values, config {} / {}",
                action_normalizer.features(),
                proprio_normalizer.features(),
                self.action_dim,
                self.proprio_dim
            )));
        }
        let cond = self.n_obs_steps * (encoder.output().dim() + self.proprio_dim);
        let unet = ConditionalUnet1dConfig {
            input_dim: self.action_dim,
            global_cond_dim: cond,
            ..self.unet.clone()
        }
        .init(device)?;
        let ddim = ddim_for(&self.scheduler, self.sampler)?;
        Ok(DiffusionPolicy {
            encoder,
            unet,
            action_normalizer,
            proprio_normalizer,
            scheduler: self.scheduler.init()?,
            ddim,
            action_representation: self.action_representation,
            host_weights: self.host_weights,
            horizon: self.horizon,
            n_obs_steps: self.n_obs_steps,
            n_action_steps: self.n_action_steps,
            action_dim: self.action_dim,
            proprio_dim: self.proprio_dim,
        })
    }
}

/// The DDIM scheduler of `sampler` on the DDPM configuration's noise schedule.
fn ddim_for(s: &DdpmSchedulerConfig, sampler: Sampler) -> crate::Result<Option<DdimScheduler>> {
    Ok(match sampler {
        Sampler::Ddpm => None,
        Sampler::Ddim(steps) => Some(
            DdimSchedulerConfig::new()
                .with_num_train_timesteps(s.num_train_timesteps)
                .with_beta_start(s.beta_start)
                .with_beta_end(s.beta_end)
                .with_beta_schedule(s.beta_schedule)
                .with_clip_sample(s.clip_sample)
                .with_clip_sample_range(s.clip_sample_range)
                .with_prediction_type(s.prediction_type)
                .with_trained_betas(s.trained_betas.clone())
                .init(steps)?,
        ),
    })
}

/// `x: [B, ...]` with every row repeated `k` times in place: `[k B, ...]`, row `k i + j` is
/// row `i` (`k = 1` returns `x` itself).
fn repeat_rows<const D: usize>(x: Tensor<D>, k: usize) -> Tensor<D> {
    if k == 1 {
        return x;
    }
    let dims = x.dims();
    let mut out = dims;
    out[0] *= k;
    x.reshape([dims[0], 1, dims[1..].iter().product()]).repeat_dim(1, k).reshape(out)
}

fn check_finite<const D: usize>(what: &str, t: &Tensor<D>) -> crate::Result<()> {
    let bad = t.clone().is_nan().any().into_scalar::<bool>()
        || t.clone().abs().max().into_scalar::<f32>().is_infinite();
    if bad {
        return Err(shape_err(what, format!("{:?} contains NaN or infinite values", t.dims())));
    }
    Ok(())
}

impl<E: ImageEncoder + Module> DiffusionPolicy<E> {
    /// The noise scheduler.
    pub fn scheduler(&self) -> &DdpmScheduler {
        &self.scheduler
    }

    /// The same policy sampling with another sampler (e.g. DDIM with 16 steps for speed).
    pub fn with_sampler(mut self, sampler: Sampler) -> crate::Result<Self> {
        self.ddim = ddim_for(self.scheduler.config(), sampler)?;
        Ok(self)
    }

    /// The U-Net's global condition for an observation batch: `[B, n_obs * (F + P)]`.
    pub fn global_condition(&self, obs: &ObservationBatch) -> crate::Result<Tensor<2>> {
        self.global_condition_with(&self.encoder, obs)
    }

    /// [`global_condition`](Self::global_condition) with `encoder` in place of the policy's
    /// (one with the same function and output).
    pub fn global_condition_with(
        &self,
        encoder: &dyn ImageEncoder,
        obs: &ObservationBatch,
    ) -> crate::Result<Tensor<2>> {
        let [b, n, c, h, w] = obs.images.dims();
        let [pb, pn, p] = obs.proprio.dims();
        if n != self.n_obs_steps || pb != b || pn != n || p != self.proprio_dim {
            return Err(shape_err(
                "DiffusionPolicy observation",
                format!(
                    "images {:?} and proprio {:?}: expected [B, {o}, C, H, W] and [B, {o}, {}]",
                    obs.images.dims(),
                    obs.proprio.dims(),
                    self.proprio_dim,
                    o = self.n_obs_steps
                ),
            ));
        }
        check_finite("DiffusionPolicy images", &obs.images)?;
        check_finite("DiffusionPolicy proprio", &obs.proprio)?;
        let feats = encoder
            .encode(obs.images.clone().reshape([b * n, c, h, w]))
            .map_err(|e| shape_err("DiffusionPolicy encoder", e.to_string()))?;
        let f = feats.dims()[1];
        let proprio = self.proprio_normalizer.normalize(obs.proprio.clone())?.reshape([b, n * p]);
        Ok(Tensor::cat(vec![feats.reshape([b, n * f]), proprio], 1))
    }

    /// The denoising loss (MSE to the noise, or to the clean actions for sample prediction)
    /// at random timesteps; `actions: [B, horizon, A]` in the policy's action representation.
    /// The same as [`draw_noise`](Self::draw_noise) then [`loss_with`](Self::loss_with).
    pub fn compute_loss(
        &self,
        obs: &ObservationBatch,
        actions: Tensor<3>,
    ) -> crate::Result<Tensor<1>> {
        let (noise, timesteps) = self.draw_noise(actions.dims()[0], &actions.device());
        self.loss_with(obs, actions, noise, &timesteps)
    }

    /// The training draws of a batch of `b` from `device`'s generator: noise
    /// `[b, horizon, A] ~ N(0, 1)`, then one timestep per sample, uniform in `0..T`.
    pub fn draw_noise(&self, b: usize, device: &Device) -> (Tensor<3>, Vec<usize>) {
        let shape = [b, self.horizon, self.action_dim];
        let noise = Tensor::<3>::random(shape, Distribution::Normal(0.0, 1.0), device);
        let steps = self.scheduler.config().num_train_timesteps;
        let draws: Vec<f32> =
            Tensor::<1>::random([b], Distribution::Uniform(0.0, steps as f64), device)
                .into_data()
                .try_to_vec()
                .expect("floats");
        (noise, draws.iter().map(|&v| (v as usize).min(steps - 1)).collect())
    }

    /// The denoising loss with given draws: `mean((unet(add_noise(x0, noise, t)) - target)^2)`
    /// over `[K B, horizon, A]`, the target being `noise` or `x0`; `noise: [K B, horizon, A]`,
    /// `timesteps: [K B]`, sample-major (rows `K i .. K i + K` are sample `i`'s `K` draws,
    /// which share its observation's condition, computed once).
    pub fn loss_with(
        &self,
        obs: &ObservationBatch,
        actions: Tensor<3>,
        noise: Tensor<3>,
        timesteps: &[usize],
    ) -> crate::Result<Tensor<1>> {
        let [b, t, a] = actions.dims();
        if t != self.horizon || a != self.action_dim {
            return Err(shape_err(
                "DiffusionPolicy actions",
                format!(
                    "{:?}, expected [B, {}, {}]",
                    actions.dims(),
                    self.horizon,
                    self.action_dim
                ),
            ));
        }
        let k = noise.dims()[0] / b.max(1);
        if k == 0 || noise.dims() != [k * b, t, a] || timesteps.len() != k * b {
            return Err(shape_err(
                "DiffusionPolicy noise",
                format!(
                    "noise {:?} and {} timesteps for actions {:?}: expected [K B, {t}, {a}] \
                     and K B timesteps",
                    noise.dims(),
                    timesteps.len(),
                    [b, t, a]
                ),
            ));
        }
        check_finite("DiffusionPolicy actions", &actions)?;
        let cond = repeat_rows(self.global_condition(obs)?, k);
        let x0 = repeat_rows(self.action_normalizer.normalize(actions)?, k);
        let noisy = self.scheduler.add_noise(x0.clone(), noise.clone(), timesteps)?;
        let tf: Vec<f32> = timesteps.iter().map(|&t| t as f32).collect();
        let pred = self.unet.forward(noisy, &tf, Some(cond))?;
        let target = match self.scheduler.config().prediction_type {
            PredictionType::Epsilon => noise,
            PredictionType::Sample => x0,
        };
        Ok((pred - target).powf_scalar(2.0).mean())
    }

    /// Samples a full horizon of actions `[B, horizon, A]` (unnormalised) with the scheduler's
    /// timesteps; the condition is computed once per chunk.
    pub fn sample_horizon(&self, obs: &ObservationBatch) -> crate::Result<Tensor<3>>
    where
        E: Sync,
    {
        self.sample_horizon_in_parts(obs, 1)
    }

    /// [`sample_horizon`](Self::sample_horizon) with the batch cut into `parts` near-equal
    /// parts, encoded and denoised side by side on rayon's pool (data parallelism on one
    /// device). Every draw is made for the whole batch first, in the order one part makes them
    /// (`x_T`, then DDPM's noise of each step but the last), so a sample's draws do not depend
    /// on `parts`.
    pub fn sample_horizon_in_parts(
        &self,
        obs: &ObservationBatch,
        parts: usize,
    ) -> crate::Result<Tensor<3>>
    where
        E: Sync,
    {
        self.sample_horizon_drawn(&self.sampling_weights()?, obs, parts)
    }

    /// [`sample_horizon_in_parts`](Self::sample_horizon_in_parts) with `weights` laid out
    /// beforehand.
    pub fn sample_horizon_drawn(
        &self,
        weights: &SamplingWeights,
        obs: &ObservationBatch,
        parts: usize,
    ) -> crate::Result<Tensor<3>>
    where
        E: Sync,
    {
        let b = obs.batch_size()?;
        let device = obs.images.device();
        let shape = [b, self.horizon, self.action_dim];
        let draw = || Tensor::<3>::random(shape, Distribution::Normal(0.0, 1.0), &device);
        let x = draw();
        let step_noise: Vec<Tensor<3>> = (0..self.noised_steps()).map(|_| draw()).collect();
        self.sample_horizon_with(weights, obs, x, &step_noise, parts)
    }

    /// The precision of the host weights sampling reads ([`DiffusionPolicyConfig::host_weights`]).
    pub fn host_weights(&self) -> HostWeights {
        self.host_weights
    }

    /// The U-Net's weights as sampling lays them out: `UnetConvs::of(&self.unet)` with the
    /// configured [`HostWeights`].
    pub fn unet_convs(&self) -> crate::Result<UnetConvs> {
        Ok(UnetConvs::of(&self.unet)?.with_host_weights(self.host_weights))
    }

    /// The policy's own [`SamplingWeights`]: [`unet_convs`](Self::unet_convs) and its encoder.
    pub fn sampling_weights(&self) -> crate::Result<SamplingWeights<'_>>
    where
        E: Sync,
    {
        Ok(SamplingWeights { unet: self.unet_convs()?, encoder: &self.encoder })
    }

    /// DDPM's steps that add noise (every one but the last); 0 for DDIM (eta 0).
    pub fn noised_steps(&self) -> usize {
        match &self.ddim {
            None => self.scheduler.timesteps().iter().filter(|&&t| t > 0).count(),
            Some(_) => 0,
        }
    }

    /// [`sample_horizon_in_parts`](Self::sample_horizon_in_parts) from given draws: `x_T:
    /// [B, horizon, A]` and [`noised_steps`](Self::noised_steps) noises of the same shape.
    pub fn sample_horizon_from(
        &self,
        obs: &ObservationBatch,
        x: Tensor<3>,
        step_noise: &[Tensor<3>],
        parts: usize,
    ) -> crate::Result<Tensor<3>>
    where
        E: Sync,
    {
        self.sample_horizon_with(&self.sampling_weights()?, obs, x, step_noise, parts)
    }

    /// [`sample_horizon_from`](Self::sample_horizon_from) with `weights` laid out beforehand,
    /// as a server does once for all its chunks; every part of the batch reads the same copy.
    pub fn sample_horizon_with(
        &self,
        weights: &SamplingWeights,
        obs: &ObservationBatch,
        x: Tensor<3>,
        step_noise: &[Tensor<3>],
        parts: usize,
    ) -> crate::Result<Tensor<3>>
    where
        E: Sync,
    {
        let b = obs.batch_size()?;
        let shape = [b, self.horizon, self.action_dim];
        if x.dims() != shape
            || step_noise.len() != self.noised_steps()
            || step_noise.iter().any(|n| n.dims() != shape)
        {
            return Err(shape_err(
                "DiffusionPolicy sampling",
                format!(
                    "x_T {:?} and {} step noises for {shape:?} and {} noised steps",
                    x.dims(),
                    step_noise.len(),
                    self.noised_steps()
                ),
            ));
        }
        let jobs: Vec<_> = part_bounds(b, parts)
            .map(|(start, len)| {
                let noise = step_noise.iter().map(|n| n.clone().narrow(0, start, len)).collect();
                (obs.narrow(start, len), x.clone().narrow(0, start, len), noise)
            })
            .collect();
        let mut denoised = jobs
            .into_par_iter()
            .map(|(obs, x, noise)| self.denoise(weights, &obs, x, noise))
            .collect::<crate::Result<Vec<_>>>()?;
        let x = if denoised.len() == 1 { denoised.remove(0) } else { Tensor::cat(denoised, 0) };
        self.action_normalizer.unnormalize(x)
    }

    /// Denoises `x_T: [B, horizon, A]` given the observations, with DDPM's per-step noise
    /// `step_noise` (one `[B, horizon, A]` per step but the last) or DDIM (eta 0).
    fn denoise(
        &self,
        weights: &SamplingWeights,
        obs: &ObservationBatch,
        mut x: Tensor<3>,
        step_noise: Vec<Tensor<3>>,
    ) -> crate::Result<Tensor<3>> {
        let cond = self.global_condition_with(weights.encoder, obs)?;
        let convs = &weights.unet;
        match &self.ddim {
            None => {
                let unet = self.unet.prepare_with(convs, self.scheduler.timesteps(), Some(cond))?;
                let mut noise = step_noise.into_iter();
                for &t in self.scheduler.timesteps() {
                    let pred = unet.forward(x.clone(), t)?;
                    let eps = if t > 0 { noise.next() } else { None };
                    x = self.scheduler.step(pred, t, x, eps)?.prev_sample;
                }
            }
            Some(ddim) => {
                let unet = self.unet.prepare_with(convs, ddim.timesteps(), Some(cond))?;
                for &t in ddim.timesteps() {
                    let pred = unet.forward(x.clone(), t)?;
                    x = ddim.step(pred, t, x, 0.0, None)?.prev_sample;
                }
            }
        }
        Ok(x)
    }

    /// The executed chunk as absolute `[pos, rot6d, gripper]` actions, `[B, n_action_steps,
    /// 10]` flat: the sampled horizon decoded with the policy's action representation at the
    /// current gripper poses (one per batch element).
    pub fn predict_absolute(
        &self,
        obs: &ObservationBatch,
        currents: &[Pose],
    ) -> crate::Result<AbsoluteChunk>
    where
        E: Sync,
    {
        self.predict_absolute_in_parts(obs, currents, 1)
    }

    /// [`predict_absolute`](Self::predict_absolute) sampled in `parts` parts side by side
    /// (see [`sample_horizon_in_parts`](Self::sample_horizon_in_parts)).
    pub fn predict_absolute_in_parts(
        &self,
        obs: &ObservationBatch,
        currents: &[Pose],
        parts: usize,
    ) -> crate::Result<AbsoluteChunk>
    where
        E: Sync,
    {
        self.predict_absolute_with(&self.sampling_weights()?, obs, currents, parts)
    }

    /// [`predict_absolute_in_parts`](Self::predict_absolute_in_parts) with `weights` laid out
    /// beforehand, as an evaluation does once for all its chunks.
    pub fn predict_absolute_with(
        &self,
        weights: &SamplingWeights,
        obs: &ObservationBatch,
        currents: &[Pose],
        parts: usize,
    ) -> crate::Result<AbsoluteChunk>
    where
        E: Sync,
    {
        self.decode_chunk(self.sample_horizon_drawn(weights, obs, parts)?, currents)
    }

    /// A sampled horizon `[B, horizon, 10]` (unnormalised, in the policy's representation)
    /// decoded at the current poses into the absolute executed chunk `[B, n_action_steps, 10]`.
    /// A sampled rotation that Gram-Schmidt cannot decode (zero or parallel rows) is replaced
    /// by the representation's "no turn" ([`ActionRepresentation::repair_rot6d`]) and counted.
    pub fn decode_chunk(
        &self,
        horizon: Tensor<3>,
        currents: &[Pose],
    ) -> crate::Result<AbsoluteChunk> {
        let [b, t, a] = horizon.dims();
        if a != ACTION_DIM || t != self.horizon {
            return Err(shape_err(
                "decode_chunk",
                format!(
                    "horizon {:?}: needs [B, {}, {ACTION_DIM}] pose actions",
                    horizon.dims(),
                    self.horizon
                ),
            ));
        }
        if currents.len() != b {
            return Err(shape_err(
                "decode_chunk",
                format!("{} current poses for a batch of {b}", currents.len()),
            ));
        }
        let mut buf: Vec<f32> = horizon.into_data().try_to_vec().expect("float actions");
        let repaired_rotations =
            self.action_representation.repair_rot6d(currents, &mut buf, self.horizon);
        self.action_representation
            .decode_batch(currents, &mut buf, self.horizon)
            .map_err(|e| shape_err("predict_absolute", e.to_string()))?;
        let start = self.n_obs_steps - 1;
        let mut out = Vec::with_capacity(b * self.n_action_steps * ACTION_DIM);
        for w in buf.chunks_exact(self.horizon * ACTION_DIM) {
            out.extend_from_slice(
                &w[start * ACTION_DIM..(start + self.n_action_steps) * ACTION_DIM],
            );
        }
        Ok(AbsoluteChunk { actions: out, repaired_rotations })
    }

    /// The executed action chunk `[B, n_action_steps, A]`.
    pub fn predict_action(&self, obs: &ObservationBatch) -> crate::Result<Tensor<3>>
    where
        E: Sync,
    {
        let start = self.n_obs_steps - 1;
        Ok(self.sample_horizon(obs)?.narrow(1, start, self.n_action_steps))
    }
}
