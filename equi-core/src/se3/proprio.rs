//! Proprioception representations of an observation history of gripper poses.
//!
//! - World (the paper code): per step `[pos(3), quat_xyzw(4), gripper...]` in the world frame;
//!   not invariant to a global transform, which the paper's ablation is about;
//! - GripperRelative (UMI): per step `[pos(3), rot6d(6), gripper...]` of `T_last^-1 T_i`, so
//!   the last step is the identity and the whole vector is invariant to a global transform.
//!
//! The gripper opening (e.g. robomimic's 2-D `robot0_gripper_qpos`) is kept as is.

use super::pose::Pose;
use super::rotation::check_finite;
use crate::error::{EquiError, Result};

/// How proprioception is fed to the policy.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum ProprioRepresentation {
    /// World-frame position and xyzw quaternion.
    World,
    /// History poses in the current gripper frame, as position + rotation 6D.
    #[default]
    GripperRelative,
}

impl ProprioRepresentation {
    /// Values per observation step for a gripper state of `gripper_dim` values.
    pub fn dim_per_step(&self, gripper_dim: usize) -> usize {
        gripper_dim
            + match self {
                Self::World => 7,
                Self::GripperRelative => 9,
            }
    }

    /// Encodes `poses` (oldest first, the last one current) and `gripper`
    /// (`[steps, gripper_dim]`, flat) into `[steps, dim_per_step]`, flat.
    pub fn encode(&self, poses: &[Pose], gripper: &[f64], gripper_dim: usize) -> Result<Vec<f64>> {
        let last = poses.last().ok_or_else(|| EquiError::LengthMismatch {
            what: "observation history (at least one pose is needed)".into(),
            expected: 1,
            actual: 0,
        })?;
        if gripper.len() != poses.len() * gripper_dim {
            return Err(EquiError::LengthMismatch {
                what: format!("gripper states [{} steps, {gripper_dim}]", poses.len()),
                expected: poses.len() * gripper_dim,
                actual: gripper.len(),
            });
        }
        check_finite("gripper state", gripper)?;
        let mut out = Vec::with_capacity(poses.len() * self.dim_per_step(gripper_dim));
        for (pose, g) in poses.iter().zip(gripper.chunks_exact(gripper_dim.max(1))) {
            match self {
                Self::World => {
                    out.extend_from_slice(&pose.position());
                    out.extend_from_slice(&pose.quat_xyzw());
                }
                Self::GripperRelative => {
                    let rel = last.between(pose);
                    out.extend_from_slice(&rel.position());
                    out.extend_from_slice(&rel.rot6d());
                }
            }
            if gripper_dim > 0 {
                out.extend_from_slice(g);
            }
        }
        Ok(out)
    }
}
