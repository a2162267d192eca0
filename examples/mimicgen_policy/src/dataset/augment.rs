//! Rotation augmentation: a training window seen as if the world had turned about the gripper's
//! approach axis, the gripper kept fixed, by an angle `theta` (counter-clockwise seen from
//! above). Its eye-in-hand images turn counter-clockwise by `theta` about their centre
//! (bilinear, zero outside; the fingers turn with them, as under Frame Averaging), and its
//! relative actions by `-theta` about the gripper's z axis, which points down:
//! `a_i -> R_z(-theta) a_i`. The gripper-relative proprioception is unchanged: the gripper's
//! poses and openings stay where they were.
//!
//! This is the non-equivariant route to the symmetry that the equivariant encoders build in:
//! a CNN trained on turned windows sees every cube yaw, instead of learning from the demos'
//! own yaws which way to turn.

use std::f64::consts::TAU;

use burn::tensor::{Tensor, TensorData};
use diffusion::policy::ObservationBatch;
use equi_core::se3::rotate_action10_about_z;
use equi_nn::geometric_tensor::rotate_each;
use rand::Rng;

use crate::error::{Error, Result};

/// One uniform angle in `[0, 2 pi)` per window.
pub fn random_angles(rng: &mut impl Rng, windows: usize) -> Vec<f64> {
    (0..windows).map(|_| rng.random_range(0.0..TAU)).collect()
}

/// Window `i` of `obs` (images `[B, n_obs, C, H, W]`) and of `actions` (`[B, horizon, 10]`,
/// relative to the current gripper pose) turned by `angles[i]` (see the module docs).
pub fn rotate_windows(
    obs: ObservationBatch,
    actions: Tensor<3>,
    angles: &[f64],
) -> Result<(ObservationBatch, Tensor<3>)> {
    let [b, o, c, h, w] = obs.images.dims();
    let [ab, horizon, dim] = actions.dims();
    if angles.len() != b || ab != b || dim != 10 {
        return Err(Error::Invalid(format!(
            "rotation augmentation: {} angles for images {:?} and actions {:?} (expected one \
             angle per window and 10-D actions)",
            angles.len(),
            obs.images.dims(),
            actions.dims()
        )));
    }
    let device = actions.device();
    let turned = rotate_each(obs.images.reshape([b, o * c, h, w]), angles)
        .map_err(|e| Error::Invalid(format!("rotation augmentation: {e}")))?;
    let mut values: Vec<f32> = actions
        .into_data()
        .try_to_vec()
        .map_err(|e| Error::Invalid(format!("rotation augmentation: actions: {e:?}")))?;
    for (window, &theta) in values.chunks_exact_mut(horizon * 10).zip(angles) {
        rotate_action10_about_z(-theta, window);
    }
    Ok((
        ObservationBatch { images: turned.reshape([b, o, c, h, w]), proprio: obs.proprio },
        Tensor::from_data(TensorData::new(values, [b, horizon, 10]), &device),
    ))
}

#[cfg(test)]
mod tests {
    use std::f64::consts::PI;

    use burn::tensor::Device;
    use rand::rngs::StdRng;
    use rand::SeedableRng;

    use super::*;

    fn batch(device: &Device) -> (ObservationBatch, Tensor<3>) {
        let images: Vec<f32> = (0..2 * 3 * 4 * 4).map(|v| v as f32).collect();
        let actions: Vec<f32> = (0..2 * 2)
            .flat_map(|k| [0.1 * k as f32, 0.02, 0.3, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.5])
            .collect();
        (
            ObservationBatch {
                images: Tensor::from_data(TensorData::new(images, [2, 1, 3, 4, 4]), device),
                proprio: Tensor::from_data(TensorData::new(vec![0.5f32; 24], [2, 1, 12]), device),
            },
            Tensor::from_data(TensorData::new(actions, [2, 2, 10]), device),
        )
    }

    #[test]
    fn a_half_turn_reverses_images_and_planar_actions_and_keeps_proprioception() {
        let device = Device::default();
        let (obs, actions) = batch(&device);
        let (turned, a) = rotate_windows(obs.clone(), actions.clone(), &[PI, 0.0]).unwrap();
        let img: Vec<f32> = obs.images.into_data().try_to_vec().unwrap();
        let got: Vec<f32> = turned.images.into_data().try_to_vec().unwrap();
        // Window 0, each plane read backwards; window 1 as it was.
        for (p, plane) in img[..48].chunks(16).enumerate() {
            for (i, v) in plane.iter().rev().enumerate() {
                assert!((got[16 * p + i] - v).abs() < 1e-4, "plane {p} pixel {i}");
            }
        }
        assert!(got[48..].iter().zip(&img[48..]).all(|(x, y)| (x - y).abs() < 1e-4));
        let (a0, a): (Vec<f32>, Vec<f32>) =
            (actions.into_data().try_to_vec().unwrap(), a.into_data().try_to_vec().unwrap());
        for (before, after) in a0[..20].chunks(10).zip(a[..20].chunks(10)) {
            // A half turn about z negates x, y and the first two rows of the rotation (the
            // rot6d values); z and the gripper stay.
            for k in 0..10 {
                let expect = if k == 2 || k == 9 { before[k] } else { -before[k] };
                assert!((after[k] - expect).abs() < 1e-6, "entry {k}: {after:?}");
            }
        }
        assert_eq!(a[20..], a0[20..]);
        let p: Vec<f32> = turned.proprio.into_data().try_to_vec().unwrap();
        assert!(p.iter().all(|&v| v == 0.5));
    }

    #[test]
    fn angles_are_uniform_on_the_circle_and_must_match_the_batch() {
        let mut rng = StdRng::seed_from_u64(3);
        let angles = random_angles(&mut rng, 4000);
        assert!(angles.iter().all(|t| (0.0..TAU).contains(t)));
        let mean = angles.iter().sum::<f64>() / 4000.0;
        assert!((mean - PI).abs() < 0.1, "mean {mean}");
        let device = Device::default();
        let (obs, actions) = batch(&device);
        let err = rotate_windows(obs, actions, &[0.0]).unwrap_err().to_string();
        assert!(err.contains("1 angles for images [2, 1, 3, 4, 4]"), "{err}");
    }
}
