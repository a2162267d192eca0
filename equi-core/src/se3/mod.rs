//! SE(3) geometry of the policy: poses, rotation parametrisations, action and proprioception
//! representations, and the planar symmetry of an eye-in-hand camera.

mod action;
mod planar;
mod pose;
mod proprio;
mod rotation;

pub use action::{ActionRepresentation, ACTION_DIM};
pub use planar::{rotate_action10_about_z, rotate_relative_trajectory, rotation_about_z};
pub use pose::Pose;
pub use proprio::ProprioRepresentation;
pub use rotation::{
    axis_angle, matrix_from_rot6d, quaternion_wxyz, quaternion_xyzw, rot6d,
    rotation_from_axis_angle, rotation_from_matrix, rotation_from_rot6d,
};
