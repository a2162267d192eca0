//! The run configuration: every choice of the paper's study (encoder, action representation,
//! observation, proprioception, group order), the task, and the training and evaluation
//! budget, with the `cpu` and `paper` presets. It is saved next to every checkpoint, so a
//! checkpoint alone rebuilds its policy.

use std::path::Path;

use clap::ValueEnum;
use equi_core::se3::{ActionRepresentation, ProprioRepresentation};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::sim::{EnvConfig, Level, Task, TaskKind};

/// The image encoder.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum EncoderKind {
    /// Diffusion Policy's ResNet-18 (GroupNorm) + SpatialSoftmax, no symmetry.
    Cnn,
    /// The paper's C_N-equivariant ResNet (regular fields out).
    Equi,
    /// ResNet-18 (GroupNorm) + AttentionPool2d on ImageNet-normalised images, torchvision
    /// weights from `--pretrained` (random without).
    Pretrain,
    /// The same made C_N-equivariant by Frame Averaging (regular mode), the paper's best.
    PretrainFa,
}

/// The action representation the policy predicts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum ActionKind {
    /// Absolute target poses in the world frame.
    Abs,
    /// Relative trajectory: every pose in the current gripper frame.
    Rel,
    /// Delta: each pose relative to the previous one.
    Delta,
}

impl ActionKind {
    /// The equi-core representation.
    pub fn representation(self) -> ActionRepresentation {
        match self {
            Self::Abs => ActionRepresentation::Absolute,
            Self::Rel => ActionRepresentation::Relative,
            Self::Delta => ActionRepresentation::Delta,
        }
    }
}

/// Cameras the policy sees.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum ObservationKind {
    /// The eye-in-hand camera only.
    #[value(name = "in-hand")]
    InHand,
    /// Eye-in-hand and external cameras, stacked as channels.
    #[value(name = "in-hand+external")]
    InHandExternal,
}

/// Proprioception frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum ProprioKind {
    /// World-frame position and quaternion (the paper's code).
    World,
    /// Past poses in the current gripper frame (UMI).
    GripperRelative,
}

impl ProprioKind {
    /// The equi-core representation.
    pub fn representation(self) -> ProprioRepresentation {
        match self {
            Self::World => ProprioRepresentation::World,
            Self::GripperRelative => ProprioRepresentation::GripperRelative,
        }
    }
}

/// The backend.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum DeviceKind {
    /// burn's pure-Rust CPU backend.
    Flex,
    /// The ndarray CPU backend.
    Ndarray,
    /// wgpu (a GPU, or lavapipe on CPU).
    Wgpu,
}

impl DeviceKind {
    /// The burn device.
    #[allow(deprecated)] // burn 0.22 deprecates ndarray in favour of flex; it is still offered.
    pub fn device(self) -> burn::tensor::Device {
        match self {
            Self::Flex => burn::tensor::Device::flex(),
            Self::Ndarray => burn::tensor::Device::ndarray(),
            Self::Wgpu => burn::tensor::Device::wgpu(burn::tensor::DeviceKind::DefaultDevice),
        }
    }
}

/// The equivariant encoder's pointwise nonlinearity.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize, ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Activation {
    /// `max(x, 0)` (the paper's).
    #[default]
    Relu,
    /// `x` for x > 0, `e^x - 1` otherwise: a colour that every stem filter answers negatively
    /// at initialisation still reaches the later layers and passes a gradient back.
    Elu,
}

impl Activation {
    /// The encoder's nonlinearity.
    pub fn nonlinearity(self) -> equi_nn::Nonlinearity {
        match self {
            Self::Relu => equi_nn::Nonlinearity::Relu,
            Self::Elu => equi_nn::Nonlinearity::Elu(1.0),
        }
    }
}

/// The sampler at evaluation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum SamplerKind {
    /// DDPM over every training timestep.
    Ddpm,
    /// DDIM with `ddim_steps` steps.
    Ddim,
}

/// The precision of the weights that sampling on a CPU device reads: the U-Net's at batch 1
/// and 2, and the prepared encoder's convolutions (but 1x1 kernels; the head's weights alone).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize, ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Precision {
    /// As trained.
    #[default]
    F32,
    /// Rounded to bfloat16: half the bytes read per denoising step, and on CPUs with
    /// AVX512-BF16 the encoder's 3x3 products in bfloat16 pairs (its features within 1e-2 of
    /// f32's).
    Bf16,
}

impl Precision {
    /// The diffusion crate's setting.
    pub fn host_weights(self) -> diffusion::kernels::HostWeights {
        match self {
            Self::F32 => diffusion::kernels::HostWeights::F32,
            Self::Bf16 => diffusion::kernels::HostWeights::Bf16,
        }
    }
}

/// What the denoiser predicts (diffusers' `prediction_type`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize, ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum PredictionKind {
    /// The added noise (Diffusion Policy's choice).
    #[default]
    Epsilon,
    /// The clean action sequence.
    Sample,
}

impl PredictionKind {
    /// The scheduler's prediction type.
    pub fn prediction_type(self) -> diffusion::scheduler::PredictionType {
        match self {
            Self::Epsilon => diffusion::scheduler::PredictionType::Epsilon,
            Self::Sample => diffusion::scheduler::PredictionType::Sample,
        }
    }
}

/// Hyper-parameter presets.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// Sized for a 2-core CPU: one observation step, 40 px renders without random crop, a C8
    /// encoder of 2-2-4-8-16-32 regular fields with ELU whose residual blocks start as their
    /// shortcuts, a [64, 128, 256] U-Net predicting the clean actions, 4000 steps of batch 16
    /// trained as two data-parallel halves, DDIM-16 at evaluation (docs/experiments.md gives
    /// the measurements behind each choice).
    Cpu,
    /// The paper's hyper-parameters, for a GPU: pass `--device wgpu`
    /// there (a preset leaves the backend at flex).
    Paper,
}

impl Preset {
    /// The peak learning rate for an encoder. The paper's preset uses Diffusion Policy's 1e-4
    /// for every encoder. The CPU preset's short budget uses 1e-3 for the equivariant encoder
    /// (5e-4 and 2e-3 both did worse at 4000 steps). The torchvision ResNet encoders (`cnn`,
    /// `pretrain`, `pretrain-fa`) keep Diffusion Policy's 1e-4: the CNN learns nothing at 1e-3 in
    /// 4000 steps, but does learn at 1e-4 (docs/experiments.md).
    pub fn lr(self, encoder: EncoderKind) -> f64 {
        match (self, encoder) {
            (Self::Cpu, EncoderKind::Equi) => 1e-3,
            _ => 1e-4,
        }
    }
}

/// The CPU preset's eye-in-hand field of view: the 40 centre pixels of a 44-pixel render at 90
/// degrees, `2 atan(40 / 44)`, rendered at 40 pixels (the same focal length, no crop).
///
/// The preset trains without random crop: with relative actions an eye-in-hand image shifted
/// by the crop no longer matches its action (2 pixels are about 2 cm at the hover height).
/// On Stack D1, seed 0, 1000 steps: 8/50 successes without it, 4/50 with a 44-to-40 crop.
pub const CPU_FOV_DEG: f64 = 84.55;

/// Everything a run needs (see the module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunConfig {
    /// The preset the values started from.
    pub preset: Preset,
    /// Task and level.
    pub task: Task,
    /// Demonstrations generated (built-in task).
    pub demos: usize,
    /// Seed of demos, initialisation, batches and evaluation episodes.
    pub seed: u64,
    /// Image encoder.
    pub encoder: EncoderKind,
    /// N of C_N for the equivariant encoder.
    pub group_order: usize,
    /// Action representation.
    pub actions: ActionKind,
    /// Cameras.
    pub observation: ObservationKind,
    /// Proprioception frame.
    pub proprio: ProprioKind,
    /// Rendered image size.
    pub resolution: usize,
    /// Crop fed to the encoder (random in training, centre in evaluation).
    pub crop: usize,
    /// Rotation augmentation: each training window seen with the world turned about the
    /// gripper's approach axis by a uniform random angle (the eye-in-hand images turned
    /// bilinearly, the relative actions with them); older configurations read false.
    #[serde(default)]
    pub rotation_augmentation: bool,
    /// Eye-in-hand field of view (degrees).
    pub fov_deg: f64,
    /// Rays per pixel side of the rendered cameras (1: one ray through each pixel centre; `s`:
    /// each pixel the mean of an `s x s` sub-pixel grid). Older configurations read 1.
    #[serde(default = "crate::render::camera::one")]
    pub render_samples: usize,
    /// Predicted steps.
    pub horizon: usize,
    /// Observation steps.
    pub n_obs_steps: usize,
    /// Executed steps per chunk.
    pub n_action_steps: usize,
    /// U-Net widths.
    pub down_dims: Vec<usize>,
    /// Step embedding size.
    pub step_embed_dim: usize,
    /// Regular fields of the equivariant encoder: stem, four stages, output.
    pub equi_fields: Vec<usize>,
    /// Start every residual block of the equivariant encoder as its shortcut (its second
    /// convolution at zero); older checkpoints, trained without, read as false.
    #[serde(default)]
    pub zero_init_residual: bool,
    /// The equivariant encoder's nonlinearity; older checkpoints, trained with ReLU, read as
    /// ReLU.
    #[serde(default)]
    pub equi_activation: Activation,
    /// Regular fields of the equivariant encoder's stem keypoints (equivariant spatial
    /// softmax), each appended to the features as two regular fields; older checkpoints read 0.
    #[serde(default)]
    pub equi_keypoints: usize,
    /// First-stage width of the CNN encoder (64 = ResNet-18).
    pub cnn_width: usize,
    /// DDPM training timesteps.
    pub train_timesteps: usize,
    /// Batch size.
    pub batch_size: usize,
    /// Parts each training batch is cut into, trained on their own threads with their
    /// gradients summed, and each evaluation batch, sampled side by side (data parallelism on
    /// one device). Older configurations read 1.
    #[serde(default = "crate::render::camera::one")]
    pub data_parallel: usize,
    /// Noise draws per training window, averaged in its loss; the window's observation is
    /// encoded once for all of them. Older configurations read 1 (Diffusion Policy's).
    #[serde(default = "crate::render::camera::one")]
    pub noise_samples: usize,
    /// Optimisation steps.
    pub steps: usize,
    /// Peak learning rate.
    pub lr: f64,
    /// Warm-up steps.
    pub warmup_steps: usize,
    /// Evaluate (closed loop) every this many steps as well as at the end (0: only the end).
    pub eval_every: usize,
    /// Early stopping: once the policy has succeeded, training ends after this many
    /// evaluations in a row without a success rate above the best before them (0: train for
    /// `steps`). `steps` stays the length of the learning-rate schedule.
    #[serde(default)]
    pub patience: usize,
    /// Evaluation episodes.
    pub eval_episodes: usize,
    /// What the denoiser predicts.
    #[serde(default)]
    pub prediction: PredictionKind,
    /// Sampler at evaluation.
    pub sampler: SamplerKind,
    /// DDIM steps.
    pub ddim_steps: usize,
    /// The weights sampling reads ([`Precision`]); older configurations read f32.
    #[serde(default, alias = "unet_weights")]
    pub precision: Precision,
    /// Backend.
    pub device: DeviceKind,
    /// torchvision ResNet weights (`resnet18-f37072fd.pth`) for the pretrained encoders.
    #[serde(default)]
    pub pretrained: Option<std::path::PathBuf>,
    /// The demonstration file trained on (`train --dataset`); `None` for the built-in task's
    /// generated demonstrations.
    #[serde(default)]
    pub dataset: Option<DatasetSource>,
}

/// The robomimic/MimicGen file a run trained on, as its report and `serve`'s metadata name it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetSource {
    /// The file, as given.
    pub path: std::path::PathBuf,
    /// `env_args["env_name"]` (e.g. `Stack`).
    pub env_name: String,
    /// Demos of `mask/train` (all demos without masks).
    pub train_demos: usize,
    /// Demos of `mask/valid`.
    pub valid_demos: usize,
    /// Time steps of the training demos.
    pub train_steps: usize,
    /// The file's `env_args`, so a client can rebuild its environment (cameras, field of view).
    pub env_args: serde_json::Value,
}

impl RunConfig {
    /// Sets the action representation; `abs` also takes world-frame proprioception (Diffusion
    /// Policy's), the only one that tells an absolute policy where the gripper is.
    pub fn set_actions(&mut self, actions: ActionKind) {
        self.actions = actions;
        if actions == ActionKind::Abs {
            self.proprio = ProprioKind::World;
        }
    }

    /// Sets the image encoder and the preset's learning rate for it ([`Preset::lr`]); an
    /// explicit `--lr` is applied after it.
    pub fn set_encoder(&mut self, encoder: EncoderKind) {
        self.encoder = encoder;
        self.lr = self.preset.lr(encoder);
    }

    /// The preset's values for the default study choice (relative trajectory, C8 equivariant
    /// encoder, eye-in-hand only) on Stack D1.
    pub fn preset(preset: Preset) -> Self {
        let task = Task { kind: TaskKind::Stack, level: Level::D1 };
        match preset {
            Preset::Cpu => Self {
                preset,
                task,
                demos: 100,
                seed: 0,
                encoder: EncoderKind::Equi,
                group_order: 8,
                actions: ActionKind::Rel,
                observation: ObservationKind::InHand,
                proprio: ProprioKind::GripperRelative,
                resolution: 40,
                crop: 40,
                rotation_augmentation: false,
                fov_deg: CPU_FOV_DEG,
                render_samples: 1,
                horizon: 16,
                n_obs_steps: 1,
                n_action_steps: 8,
                down_dims: vec![64, 128, 256],
                step_embed_dim: 64,
                equi_fields: vec![2, 2, 4, 8, 16, 32],
                zero_init_residual: true,
                equi_activation: Activation::Elu,
                equi_keypoints: 4,
                cnn_width: 16,
                train_timesteps: 100,
                batch_size: 16,
                data_parallel: 2,
                noise_samples: 1,
                steps: 4000,
                lr: Preset::Cpu.lr(EncoderKind::Equi),
                warmup_steps: 100,
                eval_every: 1000,
                patience: 0,
                eval_episodes: 50,
                prediction: PredictionKind::Sample,
                sampler: SamplerKind::Ddim,
                ddim_steps: 16,
                precision: Precision::F32,
                device: DeviceKind::Flex,
                pretrained: None,
                dataset: None,
            },
            Preset::Paper => Self {
                preset,
                resolution: 84,
                crop: 76,
                fov_deg: 90.0,
                n_obs_steps: 2,
                down_dims: vec![512, 1024, 2048],
                step_embed_dim: 128,
                equi_fields: vec![8, 8, 16, 32, 64, 128],
                zero_init_residual: false,
                equi_activation: Activation::Relu,
                equi_keypoints: 0,
                cnn_width: 64,
                batch_size: 64,
                data_parallel: 1,
                noise_samples: 1,
                steps: 50_000,
                lr: Preset::Paper.lr(EncoderKind::Equi),
                warmup_steps: 500,
                eval_every: 5_000,
                prediction: PredictionKind::Epsilon,
                sampler: SamplerKind::Ddpm,
                ..Self::preset(Preset::Cpu)
            },
        }
    }

    /// The environment of this configuration (the in-hand camera at `fov_deg`).
    pub fn env(&self) -> EnvConfig {
        let mut env = EnvConfig::new(self.task, self.resolution);
        env.in_hand.fov_deg = self.fov_deg;
        env.in_hand.samples = self.render_samples;
        if let Some(external) = &mut env.external {
            external.samples = self.render_samples;
        }
        if self.observation == ObservationKind::InHand {
            env.external = None;
        }
        env
    }

    /// Image channels per observation step.
    pub fn channels(&self) -> usize {
        match self.observation {
            ObservationKind::InHand => 3,
            ObservationKind::InHandExternal => 6,
        }
    }

    /// Checks the values that can be wrong before anything is built.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Invalid(m));
        self.env().in_hand.validate("eye-in-hand")?;
        if self.crop > self.resolution || self.crop < 16 {
            return bad(format!(
                "crop {} must be in 16..={} (the resolution)",
                self.crop, self.resolution
            ));
        }
        if self.demos == 0
            || self.batch_size == 0
            || self.noise_samples == 0
            || self.steps == 0
            || self.eval_episodes == 0
        {
            return bad(
                "demos, batch size, noise samples, steps and evaluation episodes must all be >= 1"
                    .into(),
            );
        }
        if self.data_parallel == 0 || self.data_parallel > self.batch_size {
            return bad(format!(
                "data parallel {} must be in 1..={} (the batch size)",
                self.data_parallel, self.batch_size
            ));
        }
        if self.n_obs_steps == 0
            || self.n_action_steps == 0
            || self.horizon < self.n_obs_steps + self.n_action_steps - 1
        {
            return bad(format!(
                "horizon {} must be at least n_obs_steps + n_action_steps - 1 = {} (both >= 1)",
                self.horizon,
                self.n_obs_steps + self.n_action_steps - 1
            ));
        }
        if self.actions == ActionKind::Abs
            && self.proprio == ProprioKind::GripperRelative
            && self.observation == ObservationKind::InHand
        {
            return bad("absolute actions with the eye-in-hand camera only and gripper-relative \
                 proprioception: nothing the policy sees tells where the gripper is in the world \
                 (use --proprio world, as Diffusion Policy does)"
                .into());
        }
        if self.rotation_augmentation
            && (self.actions != ActionKind::Rel
                || self.observation != ObservationKind::InHand
                || self.proprio != ProprioKind::GripperRelative)
        {
            return bad("rotation augmentation turns the eye-in-hand view about the gripper's \
                 axis: it needs relative actions, the eye-in-hand camera only and gripper-relative \
                 proprioception (a world-frame action, camera or pose does not turn with it)"
                .into());
        }
        if ![1, 2, 4, 8, 16].contains(&self.group_order) {
            return bad(format!("group order {} is not one of 1, 2, 4, 8, 16", self.group_order));
        }
        if self.equi_fields.len() != 6 || self.equi_fields.contains(&0) {
            return bad(format!(
                "equi fields {:?}: give 6 values >= 1 (stem, 4 stages, out)",
                self.equi_fields
            ));
        }
        if self.sampler == SamplerKind::Ddim
            && (self.ddim_steps == 0 || self.ddim_steps > self.train_timesteps)
        {
            return bad(format!(
                "ddim steps {} must be in 1..={}",
                self.ddim_steps, self.train_timesteps
            ));
        }
        if let Some(p) = &self.pretrained {
            if !matches!(self.encoder, EncoderKind::Pretrain | EncoderKind::PretrainFa) {
                return bad(format!(
                    "--pretrained {} needs --encoder pretrain or pretrain-fa",
                    p.display()
                ));
            }
            if !p.is_file() {
                return bad(format!("{}: no such file (torchvision weights)", p.display()));
            }
            if self.cnn_width != 64 {
                return bad(format!(
                    "torchvision weights need the ResNet-18 width 64, this run has {}",
                    self.cnn_width
                ));
            }
        }
        Ok(())
    }

    /// Writes the configuration as JSON.
    pub fn save(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self).expect("a serialisable config");
        crate::report::write_atomic(path, text.as_bytes())
    }

    /// Reads a configuration written by [`RunConfig::save`].
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| Error::Io { path: path.into(), source })?;
        serde_json::from_str(&text).map_err(|e| Error::Dataset {
            path: path.into(),
            reason: format!("not a run configuration: {e}"),
        })
    }

    /// A short name of the study cell: `rel-equi-c8-in-hand`.
    pub fn method(&self) -> String {
        let enc = match self.encoder {
            EncoderKind::Equi => format!("equi-c{}", self.group_order),
            EncoderKind::Cnn => "cnn".into(),
            EncoderKind::Pretrain => "pretrain".into(),
            EncoderKind::PretrainFa => format!("pretrain-fa-c{}", self.group_order),
        };
        let obs = match self.observation {
            ObservationKind::InHand => "in-hand",
            ObservationKind::InHandExternal => "in-hand+external",
        };
        let aug = if self.rotation_augmentation { "+rot-aug" } else { "" };
        format!("{}-{enc}{aug}-{obs}", self.actions.to_possible_value().expect("named").get_name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_augmentation_names_its_cell_and_needs_what_turns_with_the_gripper() {
        let mut c = RunConfig::preset(Preset::Cpu);
        c.set_encoder(EncoderKind::Cnn);
        c.rotation_augmentation = true;
        c.validate().unwrap();
        assert_eq!(c.method(), "rel-cnn+rot-aug-in-hand");
        let mut abs = c.clone();
        abs.set_actions(ActionKind::Abs);
        let mut external = c.clone();
        external.observation = ObservationKind::InHandExternal;
        for bad in [abs, external] {
            let err = bad.validate().unwrap_err().to_string();
            assert!(err.contains("rotation augmentation"), "{err}");
        }
    }

    #[test]
    fn presets_validate_and_the_paper_preset_has_the_papers_values() {
        let cpu = RunConfig::preset(Preset::Cpu);
        cpu.validate().unwrap();
        assert_eq!(cpu.method(), "rel-equi-c8-in-hand");
        let p = RunConfig::preset(Preset::Paper);
        p.validate().unwrap();
        assert_eq!((p.horizon, p.n_obs_steps, p.n_action_steps, p.batch_size), (16, 2, 8, 64));
        assert_eq!((p.resolution, p.crop, p.step_embed_dim, p.train_timesteps), (84, 76, 128, 100));
        assert_eq!((p.fov_deg, cpu.resolution, cpu.crop), (90.0, 40, 40));
        assert_eq!(p.down_dims, [512, 1024, 2048]);
        assert_eq!((p.lr, p.warmup_steps, p.sampler), (1e-4, 500, SamplerKind::Ddpm));
        assert_eq!(
            (cpu.prediction, p.prediction),
            (PredictionKind::Sample, PredictionKind::Epsilon)
        );
        assert_eq!(p.equi_fields, [8, 8, 16, 32, 64, 128]);
        assert_eq!((cpu.zero_init_residual, p.zero_init_residual), (true, false));
        assert_eq!((cpu.equi_keypoints, p.equi_keypoints), (4, 0));
        assert_eq!((cpu.equi_activation, p.equi_activation), (Activation::Elu, Activation::Relu));
        assert_eq!((cpu.data_parallel, p.data_parallel), (2, 1));
        assert_eq!((cpu.noise_samples, p.noise_samples), (1, 1));
        assert_eq!((cpu.lr, p.lr), (1e-3, 1e-4));
        for encoder in [EncoderKind::Cnn, EncoderKind::Pretrain, EncoderKind::PretrainFa] {
            let (mut c, mut q) = (cpu.clone(), p.clone());
            c.set_encoder(encoder);
            q.set_encoder(encoder);
            assert_eq!((c.encoder, c.lr, q.lr), (encoder, 1e-4, 1e-4), "{encoder:?}");
            c.set_encoder(EncoderKind::Equi);
            assert_eq!(c, cpu, "back to the equivariant encoder, back to the preset");
        }
        // A preset is hyper-parameters: the backend stays flex unless `--device` names another
        // (wgpu without a GPU is lavapipe, far slower than flex on the same cores).
        assert_eq!((cpu.device, p.device), (DeviceKind::Flex, DeviceKind::Flex));
    }

    #[test]
    fn bad_values_are_refused_with_the_value() {
        let mut c = RunConfig::preset(Preset::Cpu);
        c.horizon = 4;
        assert!(c.validate().unwrap_err().to_string().contains("horizon 4"));
        let mut c = RunConfig::preset(Preset::Cpu);
        c.group_order = 3;
        assert!(c.validate().unwrap_err().to_string().contains("group order 3"));
        for parts in [0, 17] {
            let mut c = RunConfig::preset(Preset::Cpu);
            c.data_parallel = parts;
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains(&format!("data parallel {parts} must be in 1..=16")), "{e}");
        }
        let mut old = serde_json::to_value(RunConfig::preset(Preset::Cpu)).unwrap();
        old.as_object_mut().unwrap().remove("data_parallel");
        old.as_object_mut().unwrap().remove("equi_keypoints");
        old.as_object_mut().unwrap().remove("noise_samples");
        old.as_object_mut().unwrap().remove("equi_activation");
        let old: RunConfig = serde_json::from_value(old).unwrap();
        assert_eq!((old.data_parallel, old.equi_keypoints, old.noise_samples), (1, 0, 1));
        assert_eq!(old.equi_activation, Activation::Relu);
        let mut c = RunConfig::preset(Preset::Cpu);
        c.noise_samples = 0;
        assert!(c.validate().unwrap_err().to_string().contains("noise samples"));
        for fields in [vec![2, 2, 4, 8, 16], vec![2, 0, 4, 8, 16, 32]] {
            let mut c = RunConfig::preset(Preset::Cpu);
            c.equi_fields = fields.clone();
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains(&format!("equi fields {fields:?}")), "{e}");
        }
        let mut c = RunConfig::preset(Preset::Cpu);
        c.actions = ActionKind::Abs;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("absolute actions") && e.contains("--proprio world"), "{e}");
        c.proprio = ProprioKind::World;
        c.validate().unwrap();
        let mut c = RunConfig::preset(Preset::Cpu);
        c.pretrained = Some("/no/weights.pth".into());
        assert!(c.validate().unwrap_err().to_string().contains("needs --encoder pretrain"));
    }
}
