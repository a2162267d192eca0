//! Training batches: random windows of the demonstrations (Diffusion Policy's sampler), each
//! image randomly cropped (and, with [`WindowBatches::with_rotation_augmentation`], turned
//! about the gripper's axis: [`super::augment`]), as policy tensors. The batch of a step depends
//! only on the seed and the step, so a resumed run sees the same data.

use std::f64::consts::TAU;

use burn::tensor::{Device, Tensor, TensorData};
use diffusion::policy::ObservationBatch;
use diffusion::trainer::BatchSource;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

use super::augment::{random_angles, rotate_windows};
use super::sampler::{SequenceSampler, Window, WindowSpec};
use super::trajectory::Trajectory;
use crate::error::{Error, Result};

/// The window batches of a set of trajectories.
pub struct WindowBatches {
    trajectories: Vec<Trajectory>,
    sampler: SequenceSampler,
    spec: WindowSpec,
    batch_size: usize,
    crop: usize,
    rotation_augmentation: bool,
    seed: u64,
}

/// Crops `[planes, n, n]` (flat) to `[planes, crop, crop]` at `(top, left)`.
pub fn crop_planes(images: &[f32], n: usize, crop: usize, top: usize, left: usize) -> Vec<f32> {
    let planes = images.len() / (n * n);
    let mut out = Vec::with_capacity(planes * crop * crop);
    for p in 0..planes {
        for r in top..top + crop {
            let row = p * n * n + r * n;
            out.extend_from_slice(&images[row + left..row + left + crop]);
        }
    }
    out
}

impl WindowBatches {
    /// Windows of `horizon` steps over `trajectories` with Diffusion Policy's padding
    /// (`n_obs_steps - 1` before, `n_action_steps - 1` after).
    pub fn new(
        trajectories: Vec<Trajectory>,
        spec: WindowSpec,
        horizon: usize,
        n_action_steps: usize,
        batch_size: usize,
        crop: usize,
        seed: u64,
    ) -> Result<Self> {
        let lengths: Vec<usize> = trajectories.iter().map(Trajectory::len).collect();
        let sampler =
            SequenceSampler::new(&lengths, horizon, spec.n_obs_steps - 1, n_action_steps - 1);
        if sampler.is_empty() {
            return Err(Error::Invalid(format!(
                "no training windows: {} demos of lengths {lengths:?} for a horizon of {horizon}",
                trajectories.len()
            )));
        }
        if let Some(t) = trajectories.iter().find(|t| t.resolution < crop) {
            return Err(Error::Invalid(format!(
                "crop {crop} is larger than the {0}x{0} images",
                t.resolution
            )));
        }
        Ok(Self {
            trajectories,
            sampler,
            spec,
            batch_size,
            crop,
            rotation_augmentation: false,
            seed,
        })
    }

    /// Turns each training window by a random angle about the gripper's axis (`on`), or not.
    pub fn with_rotation_augmentation(self, on: bool) -> Self {
        Self { rotation_augmentation: on, ..self }
    }

    /// Number of windows.
    pub fn len(&self) -> usize {
        self.sampler.len()
    }

    /// Whether there are none (never, by construction).
    pub fn is_empty(&self) -> bool {
        self.sampler.is_empty()
    }

    /// Window `i`'s trajectory and time indices.
    pub fn steps(&self, i: usize) -> (usize, Vec<usize>) {
        self.sampler.window(i)
    }

    fn window(&self, i: usize) -> Result<Window> {
        let (k, steps) = self.sampler.window(i);
        self.spec.window(&self.trajectories[k], &steps)
    }

    /// Every window's actions (`[windows * horizon, 10]`; with rotation augmentation each
    /// window at 16 angles) and proprioception (`[windows * n_obs, P]`), flat, for fitting the
    /// normalisers.
    pub fn normalizer_data(&self) -> Result<(Vec<f32>, Vec<f32>)> {
        let parts: Vec<(Vec<f32>, Vec<f32>)> = (0..self.len())
            .into_par_iter()
            .map(|i| self.window(i).map(|w| (w.actions, w.proprio)))
            .collect::<Result<_>>()?;
        let (mut a, mut p) = (vec![], vec![]);
        for (x, y) in parts {
            if self.rotation_augmentation {
                // The actions turned by the 16 multiples of 22.5 degrees: a turned window's
                // planar values then stay within 2% (1 - cos 11.25 degrees) of the fitted range.
                for k in 0..16 {
                    let mut turned = x.clone();
                    equi_core::se3::rotate_action10_about_z(k as f64 * TAU / 16.0, &mut turned);
                    a.extend(turned);
                }
            } else {
                a.extend(x);
            }
            p.extend(y);
        }
        Ok((a, p))
    }

    /// The batch of windows `indices`, cropped at `offsets` (one `(top, left)` per window).
    pub fn gather(
        &self,
        indices: &[usize],
        offsets: &[(usize, usize)],
        device: &Device,
    ) -> Result<(ObservationBatch, Tensor<3>)> {
        let windows: Vec<Window> =
            indices.par_iter().map(|&i| self.window(i)).collect::<Result<_>>()?;
        let n = self.trajectories[0].resolution;
        let (b, o, c, s) = (indices.len(), self.spec.n_obs_steps, self.spec.channels(), self.crop);
        let (mut images, mut proprio, mut actions) = (vec![], vec![], vec![]);
        for (w, &(top, left)) in windows.iter().zip(offsets) {
            images.extend(crop_planes(&w.images, n, s, top, left));
            proprio.extend_from_slice(&w.proprio);
            actions.extend_from_slice(&w.actions);
        }
        let horizon = actions.len() / (b * 10);
        let p = proprio.len() / (b * o);
        Ok((
            ObservationBatch {
                images: Tensor::from_data(TensorData::new(images, [b, o, c, s, s]), device),
                proprio: Tensor::from_data(TensorData::new(proprio, [b, o, p]), device),
            },
            Tensor::from_data(TensorData::new(actions, [b, horizon, 10]), device),
        ))
    }
}

impl BatchSource for WindowBatches {
    fn batch(
        &mut self,
        step: usize,
        device: &Device,
    ) -> diffusion::Result<(ObservationBatch, Tensor<3>)> {
        let mut rng =
            StdRng::seed_from_u64(self.seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ step as u64);
        let span = self.trajectories[0].resolution - self.crop + 1;
        let indices: Vec<usize> =
            (0..self.batch_size).map(|_| rng.random_range(0..self.len())).collect();
        let offsets: Vec<(usize, usize)> = (0..self.batch_size)
            .map(|_| (rng.random_range(0..span), rng.random_range(0..span)))
            .collect();
        let angles = self.rotation_augmentation.then(|| random_angles(&mut rng, self.batch_size));
        let batch =
            self.gather(&indices, &offsets, device).and_then(|(obs, actions)| match angles {
                Some(angles) => rotate_windows(obs, actions, &angles),
                None => Ok((obs, actions)),
            });
        batch.map_err(|e| diffusion::DiffusionError::Config {
            what: format!("training batch {step}"),
            reason: e.to_string(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crops_every_plane_at_the_offset() {
        // Two 4x4 planes holding their own indices.
        let img: Vec<f32> = (0..32).map(|v| v as f32).collect();
        assert_eq!(crop_planes(&img, 4, 2, 1, 2), [6.0, 7.0, 10.0, 11.0, 22.0, 23.0, 26.0, 27.0]);
        assert_eq!(crop_planes(&img, 4, 4, 0, 0), img);
    }
}
