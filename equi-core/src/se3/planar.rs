//! The planar symmetry an eye-in-hand camera sees: rotations about the gripper's approach (z)
//! axis. Rotating the eye-in-hand image by `g` pairs with `a_i -> R_z(theta) a_i` on a relative
//! trajectory (the relative actions of a gripper frame turned by `-theta` about its own z).

use nalgebra::{UnitQuaternion, Vector3};

use super::pose::Pose;

/// The SE(3) element "rotate by `theta` about z" (no translation).
pub fn rotation_about_z(theta: f64) -> Pose {
    Pose::new(Vector3::zeros(), UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta))
}

/// `a_i -> R_z(theta) a_i` for each relative action.
pub fn rotate_relative_trajectory(theta: f64, actions: &[Pose]) -> Vec<Pose> {
    let g = rotation_about_z(theta);
    actions.iter().map(|a| g * *a).collect()
}

/// The same action on 10-D vectors `[pos, rot6d, gripper]`, in place (`len % 10 == 0`): the
/// position's xy and each column of the rot6d rows turn as 2-D vectors, z and the gripper stay.
pub fn rotate_action10_about_z(theta: f64, actions: &mut [f32]) {
    let (s, c) = theta.sin_cos();
    let turn = |x: f32, y: f32| {
        ((c * x as f64 - s * y as f64) as f32, (s * x as f64 + c * y as f64) as f32)
    };
    for v in actions.chunks_exact_mut(10) {
        (v[0], v[1]) = turn(v[0], v[1]);
        // Rows r1 = v[3..6], r2 = v[6..9] of R become those of R_z R: column k is (r1k, r2k).
        for k in 0..3 {
            (v[3 + k], v[6 + k]) = turn(v[3 + k], v[6 + k]);
        }
    }
}
