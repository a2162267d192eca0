//! Shared pieces of the policy tests: a tiny policy on toy data.
#![allow(dead_code)]

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use diffusion::normalizer::{LinearNormalizer, NormalizerMode};
use diffusion::policy::{DiffusionPolicy, DiffusionPolicyConfig, ObservationBatch};
use diffusion::scheduler::DdpmSchedulerConfig;
use diffusion::unet::ConditionalUnet1dConfig;
use equi_nn::encoder::{FeatureRepresentation, ImageEncoder};

/// An encoder that ignores the image (the toy observation carries no information).
#[derive(Module, Debug)]
pub struct Blind {
    pub features: usize,
}

impl ImageEncoder for Blind {
    fn encode(&self, images: Tensor<4>) -> equi_nn::Result<Tensor<2>> {
        Ok(Tensor::zeros([images.dims()[0], self.features], &images.device()))
    }
    fn output(&self) -> FeatureRepresentation {
        FeatureRepresentation::Plain { dim: self.features }
    }
}

pub fn config() -> DiffusionPolicyConfig {
    DiffusionPolicyConfig::new(
        1,
        ConditionalUnet1dConfig::new(1)
            .with_down_dims(vec![16, 32])
            .with_diffusion_step_embed_dim(16)
            .with_kernel_size(3),
        DdpmSchedulerConfig::new().with_num_train_timesteps(50),
    )
    .with_action_dim(1)
    .with_horizon(4)
    .with_n_obs_steps(1)
    .with_n_action_steps(2)
}

pub fn policy(device: &Device) -> DiffusionPolicy<Blind> {
    let actions = LinearNormalizer::fit(&[-1.0, 1.0], 1, &[NormalizerMode::Range], device).unwrap();
    let proprio = LinearNormalizer::fit(&[0.0, 0.0], 1, &[NormalizerMode::Range], device).unwrap();
    config().init(Blind { features: 1 }, actions, proprio, device).unwrap()
}

pub fn obs(b: usize, device: &Device) -> ObservationBatch {
    ObservationBatch {
        images: Tensor::zeros([b, 1, 1, 2, 2], device),
        proprio: Tensor::zeros([b, 1, 1], device),
    }
}
