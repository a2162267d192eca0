//! A rigid pose in SE(3) (f64, over nalgebra's `Isometry3`) and its conversions at the data
//! boundary: position + quaternion (xyzw as in robomimic/MimicGen, or wxyz), rotation matrix,
//! axis-angle, rotation 6D, 4x4 matrix, and the 10-D `[pos, rot6d, gripper]` and 7-D
//! `[pos, axis-angle, gripper]` action vectors.

use std::ops::Mul;

use nalgebra::{Isometry3, Matrix3, Matrix4, Translation3, UnitQuaternion, Vector3};

use super::rotation::{
    axis_angle, check_finite, quaternion_wxyz, quaternion_xyzw, rot6d, rotation_from_axis_angle,
    rotation_from_matrix, rotation_from_rot6d,
};
use crate::error::{EquiError, Result};

/// A rigid transform `x -> R x + p` (e.g. the gripper pose in the world frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// The underlying isometry.
    pub iso: Isometry3<f64>,
}

impl Default for Pose {
    fn default() -> Self {
        Self::identity()
    }
}

impl Mul for Pose {
    type Output = Pose;

    /// Composition `self * rhs` (apply `rhs` first).
    fn mul(self, rhs: Pose) -> Pose {
        Pose { iso: self.iso * rhs.iso }
    }
}

fn position(p: [f64; 3]) -> Result<Translation3<f64>> {
    check_finite("position", &p)?;
    Ok(Translation3::new(p[0], p[1], p[2]))
}

fn slice<const N: usize>(what: &str, v: &[f64]) -> Result<[f64; N]> {
    v.try_into().map_err(|_| EquiError::LengthMismatch {
        what: what.into(),
        expected: N,
        actual: v.len(),
    })
}

impl Pose {
    /// The identity.
    pub fn identity() -> Self {
        Self { iso: Isometry3::identity() }
    }

    /// From a translation and a rotation.
    pub fn new(translation: Vector3<f64>, rotation: UnitQuaternion<f64>) -> Self {
        Self { iso: Isometry3::from_parts(translation.into(), rotation) }
    }

    /// From a position and a quaternion in robomimic's `(x, y, z, w)` order (normalised).
    pub fn from_pos_quat_xyzw(p: [f64; 3], q: [f64; 4]) -> Result<Self> {
        Ok(Self { iso: Isometry3::from_parts(position(p)?, quaternion_xyzw(q)?) })
    }

    /// From a position and a quaternion in `(w, x, y, z)` order (normalised).
    pub fn from_pos_quat_wxyz(p: [f64; 3], q: [f64; 4]) -> Result<Self> {
        Ok(Self { iso: Isometry3::from_parts(position(p)?, quaternion_wxyz(q)?) })
    }

    /// From a position and a rotation matrix (orthonormal, det +1, to 1e-6).
    pub fn from_pos_matrix(p: [f64; 3], r: &Matrix3<f64>) -> Result<Self> {
        Ok(Self { iso: Isometry3::from_parts(position(p)?, rotation_from_matrix(r)?) })
    }

    /// From a position and an axis-angle vector.
    pub fn from_pos_axis_angle(p: [f64; 3], aa: [f64; 3]) -> Result<Self> {
        Ok(Self { iso: Isometry3::from_parts(position(p)?, rotation_from_axis_angle(aa)?) })
    }

    /// From a position and rotation 6D (Gram-Schmidt decoding).
    pub fn from_pos_rot6d(p: [f64; 3], r: [f64; 6]) -> Result<Self> {
        Ok(Self { iso: Isometry3::from_parts(position(p)?, rotation_from_rot6d(&r)?) })
    }

    /// From a homogeneous 4x4 matrix (bottom row `[0 0 0 1]`).
    pub fn from_matrix4(m: &Matrix4<f64>) -> Result<Self> {
        check_finite("4x4 pose matrix", m.as_slice())?;
        let bottom = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
        if bottom != [0.0, 0.0, 0.0, 1.0] {
            return Err(EquiError::Degenerate {
                what: "4x4 pose matrix".into(),
                reason: format!("bottom row {bottom:?} is not [0, 0, 0, 1]"),
            });
        }
        let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
        Self::from_pos_matrix([m[(0, 3)], m[(1, 3)], m[(2, 3)]], &r)
    }

    /// From a 10-D action `[pos(3), rot6d(6), gripper]`: the pose and the gripper command.
    pub fn from_action10(a: &[f64]) -> Result<(Self, f64)> {
        let a: [f64; 10] = slice("10-D action [pos, rot6d, gripper]", a)?;
        check_finite("gripper", &a[9..])?;
        let pose = Self::from_pos_rot6d([a[0], a[1], a[2]], [a[3], a[4], a[5], a[6], a[7], a[8]])?;
        Ok((pose, a[9]))
    }

    /// From a 7-D action `[pos(3), axis-angle(3), gripper]`.
    pub fn from_action7(a: &[f64]) -> Result<(Self, f64)> {
        let a: [f64; 7] = slice("7-D action [pos, axis-angle, gripper]", a)?;
        check_finite("gripper", &a[6..])?;
        Ok((Self::from_pos_axis_angle([a[0], a[1], a[2]], [a[3], a[4], a[5]])?, a[6]))
    }

    /// The position.
    pub fn position(&self) -> [f64; 3] {
        self.iso.translation.vector.into()
    }

    /// The rotation.
    pub fn rotation(&self) -> UnitQuaternion<f64> {
        self.iso.rotation
    }

    /// The quaternion in `(x, y, z, w)` order.
    pub fn quat_xyzw(&self) -> [f64; 4] {
        let q = self.iso.rotation.quaternion();
        [q.i, q.j, q.k, q.w]
    }

    /// The quaternion in `(w, x, y, z)` order.
    pub fn quat_wxyz(&self) -> [f64; 4] {
        let q = self.iso.rotation.quaternion();
        [q.w, q.i, q.j, q.k]
    }

    /// The rotation matrix.
    pub fn matrix3(&self) -> Matrix3<f64> {
        self.iso.rotation.to_rotation_matrix().into_inner()
    }

    /// The axis-angle vector (angle in `[0, pi]`).
    pub fn axis_angle(&self) -> [f64; 3] {
        axis_angle(&self.iso.rotation)
    }

    /// Rotation 6D: the first two rows of the rotation matrix.
    pub fn rot6d(&self) -> [f64; 6] {
        rot6d(&self.iso.rotation)
    }

    /// The homogeneous 4x4 matrix.
    pub fn matrix4(&self) -> Matrix4<f64> {
        self.iso.to_homogeneous()
    }

    /// The 10-D action `[pos, rot6d, gripper]`.
    pub fn action10(&self, gripper: f64) -> [f64; 10] {
        let (p, r) = (self.position(), self.rot6d());
        [p[0], p[1], p[2], r[0], r[1], r[2], r[3], r[4], r[5], gripper]
    }

    /// The 7-D action `[pos, axis-angle, gripper]`.
    pub fn action7(&self, gripper: f64) -> [f64; 7] {
        let (p, a) = (self.position(), self.axis_angle());
        [p[0], p[1], p[2], a[0], a[1], a[2], gripper]
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Self {
        Self { iso: self.iso.inverse() }
    }

    /// `self^-1 * other`: `other` expressed in this frame.
    pub fn between(&self, other: &Pose) -> Self {
        Self { iso: self.iso.inv_mul(&other.iso) }
    }

    /// Translation distance and rotation angle (radians) to another pose.
    pub fn distance(&self, other: &Pose) -> (f64, f64) {
        let d = self.between(other);
        (d.iso.translation.vector.norm(), d.iso.rotation.angle())
    }
}
