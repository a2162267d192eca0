//! Pinhole cameras: the eye-in-hand camera on the gripper and a fixed external camera.
//!
//! Camera frames follow OpenCV: z forward, x right, y down. A pixel `(row, col)` of a `W x W`
//! image has its centre on the ray `(u / f, v / f, 1)` with `u = col + 1/2 - W/2`,
//! `v = row + 1/2 - W/2` and `f = (W/2) / tan(fov/2)`. The grid is symmetric about the optical
//! axis, so turning the scene by 90 degrees about that axis permutes the pixels exactly.

use equi_core::se3::Pose;
use nalgebra::{Point3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::sim::World;

/// Image size, field of view and supersampling of a camera.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraConfig {
    /// Width and height in pixels (square images).
    pub resolution: usize,
    /// Full field of view across the image (degrees).
    pub fov_deg: f64,
    /// Rays per pixel along each axis: a pixel is the mean of `samples²` rays on a regular
    /// sub-pixel grid (1: one ray through its centre). Configurations saved without it read 1.
    #[serde(default = "one")]
    pub samples: usize,
}

/// 1: the serde default of the counts that older files lack (rays per pixel side, data-parallel
/// parts).
pub(crate) fn one() -> usize {
    1
}

impl CameraConfig {
    /// Checks the resolution and field of view.
    pub fn validate(&self, what: &str) -> Result<()> {
        if self.resolution < 8 || self.resolution > 1024 {
            return Err(Error::Invalid(format!(
                "{what} camera: resolution {} outside 8..=1024",
                self.resolution
            )));
        }
        if !(self.fov_deg > 1.0 && self.fov_deg < 170.0) {
            return Err(Error::Invalid(format!(
                "{what} camera: field of view {} degrees outside (1, 170)",
                self.fov_deg
            )));
        }
        if !(1..=MAX_SAMPLES).contains(&self.samples) {
            return Err(Error::Invalid(format!(
                "{what} camera: {} samples per pixel side outside 1..={MAX_SAMPLES}",
                self.samples
            )));
        }
        Ok(())
    }

    /// A camera of `resolution` pixels and `fov_deg` degrees, one ray per pixel.
    pub fn new(resolution: usize, fov_deg: f64) -> Self {
        Self { resolution, fov_deg, samples: 1 }
    }

    /// Focal length in pixels.
    pub fn focal(&self) -> f64 {
        self.resolution as f64 / 2.0 / (self.fov_deg.to_radians() / 2.0).tan()
    }
}

/// The most rays per pixel side [`CameraConfig::validate`] accepts.
pub const MAX_SAMPLES: usize = 8;

/// Height of the eye-in-hand camera above the TCP, on the approach axis (m).
///
/// 0.15 rather than 0.1: seen from 0.1 m a held cube covers a third of the image width, and a
/// policy that lost sight of the green cube released where it could not see it (51 of 127
/// releases more than 20 cm from it on a 3000-step checkpoint). Stack D1, seed 0, the CPU
/// preset: 24/50 successes at 0.15 against 17/50 at 0.1.
pub const EYE_IN_HAND_OFFSET: f64 = 0.15;

/// The eye-in-hand camera's pose: the gripper frame moved back along its approach axis. Image
/// right is the finger axis; seen from above at yaw 0, image right is world x and image up is
/// world y.
pub fn eye_in_hand_pose(world: &World) -> Pose {
    world.gripper.pose()
        * Pose::new(Vector3::new(0.0, 0.0, -EYE_IN_HAND_OFFSET), UnitQuaternion::identity())
}

/// The fixed external camera (in front of the table, looking at its centre, like robomimic's
/// agentview).
pub fn external_pose() -> Pose {
    look_at(Point3::new(0.0, -0.62, 0.52), Point3::new(0.0, 0.0, 0.04))
}

/// A camera at `eye` looking at `target` with image up close to world z.
pub fn look_at(eye: Point3<f64>, target: Point3<f64>) -> Pose {
    let z = (target - eye).normalize();
    let x = z.cross(&Vector3::z()).normalize();
    let y = z.cross(&x);
    let m = nalgebra::Matrix3::from_columns(&[x, y, z]);
    let r = UnitQuaternion::from_matrix(&m);
    Pose { iso: nalgebra::Isometry3::from_parts(Translation3::from(eye.coords), r) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_outside_one_to_eight_are_refused_and_older_configs_read_one() {
        for (samples, ok) in [(0, false), (1, true), (8, true), (9, false)] {
            let cam = CameraConfig { samples, ..CameraConfig::new(40, 90.0) };
            let got = cam.validate("eye-in-hand");
            assert_eq!(got.is_ok(), ok, "{samples}: {got:?}");
            if let Err(e) = got {
                assert!(
                    e.to_string().contains(&format!("{samples} samples per pixel side")),
                    "{e}"
                );
            }
        }
        let old: CameraConfig =
            serde_json::from_str(r#"{"resolution": 40, "fov_deg": 90.0}"#).unwrap();
        assert_eq!(old, CameraConfig::new(40, 90.0));
    }
}
