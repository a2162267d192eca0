//! Action representations of a horizon of target poses `A_0 .. A_{n-1}` given the current
//! gripper pose `T` (the pose at the last observation step):
//!
//! - Absolute: `a_i = A_i`;
//! - Relative: `a_i = T^-1 A_i`, decoded as `A_i = T a_i`;
//! - Delta: `d_0 = T^-1 A_0`, `d_i = A_{i-1}^-1 A_i`, decoded by chaining `A_i = A_{i-1} d_i`.
//!
//! Relative and Delta make an eye-in-hand policy SE(3)-invariant (the paper's Propositions 1
//! and 2). Pose-level functions are f64; the batched ones work in place on flat f32 buffers
//! `[batch, horizon, 10]` (`[pos, rot6d, gripper]`, the gripper passing through) with no
//! allocation.

use nalgebra::{Matrix3, Vector3};

use super::pose::Pose;
use super::rotation::matrix_from_rot6d;
use crate::error::{EquiError, Result};

/// How target poses are turned into the policy's action vectors.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize,
)]
pub enum ActionRepresentation {
    /// World-frame target poses.
    Absolute,
    /// Target poses in the current gripper frame (the paper's best).
    #[default]
    Relative,
    /// The first target in the gripper frame, then each target relative to the previous one.
    Delta,
}

/// The width of one action vector: `[pos(3), rot6d(6), gripper(1)]`.
pub const ACTION_DIM: usize = 10;

fn check_horizon(n: usize) -> Result<()> {
    if n == 0 {
        return Err(EquiError::LengthMismatch {
            what: "action horizon (at least one step is needed)".into(),
            expected: 1,
            actual: 0,
        });
    }
    Ok(())
}

impl ActionRepresentation {
    /// Encodes target poses at the current pose `current`.
    pub fn encode(&self, current: &Pose, targets: &[Pose]) -> Result<Vec<Pose>> {
        check_horizon(targets.len())?;
        Ok(match self {
            Self::Absolute => targets.to_vec(),
            Self::Relative => targets.iter().map(|a| current.between(a)).collect(),
            Self::Delta => {
                let mut prev = *current;
                targets
                    .iter()
                    .map(|a| {
                        let d = prev.between(a);
                        prev = *a;
                        d
                    })
                    .collect()
            }
        })
    }

    /// Decodes actions back into absolute target poses at the current pose `current`.
    pub fn decode(&self, current: &Pose, actions: &[Pose]) -> Result<Vec<Pose>> {
        check_horizon(actions.len())?;
        Ok(match self {
            Self::Absolute => actions.to_vec(),
            Self::Relative => actions.iter().map(|a| *current * *a).collect(),
            Self::Delta => {
                let mut acc = *current;
                actions
                    .iter()
                    .map(|d| {
                        acc = acc * *d;
                        acc
                    })
                    .collect()
            }
        })
    }

    /// Encodes `[batch, horizon, 10]` absolute actions in place; `currents` has one pose per
    /// window.
    pub fn encode_batch(
        &self,
        currents: &[Pose],
        actions: &mut [f32],
        horizon: usize,
    ) -> Result<()> {
        self.batch(currents, actions, horizon, true)
    }

    /// Decodes `[batch, horizon, 10]` actions in place into absolute `[pos, rot6d, gripper]`.
    pub fn decode_batch(
        &self,
        currents: &[Pose],
        actions: &mut [f32],
        horizon: usize,
    ) -> Result<()> {
        self.batch(currents, actions, horizon, false)
    }

    /// Replaces every finite rot6d of `[batch, horizon, 10]` actions that Gram-Schmidt cannot
    /// decode (zero or parallel rows) by this representation's "no turn": the current
    /// orientation for `Absolute`, the identity for `Relative` and `Delta`; returns how many.
    /// For sampled network outputs, which Diffusion Policy decodes with an epsilon instead;
    /// user data goes through [`Self::decode_batch`] and its errors.
    pub fn repair_rot6d(&self, currents: &[Pose], actions: &mut [f32], horizon: usize) -> usize {
        let mut repaired = 0;
        for (current, window) in
            currents.iter().zip(actions.chunks_mut(horizon.max(1) * ACTION_DIM))
        {
            let still = match self {
                Self::Absolute => current.rot6d(),
                Self::Relative | Self::Delta => Pose::identity().rot6d(),
            };
            for v in window.chunks_exact_mut(ACTION_DIM) {
                if v.iter().all(|x| x.is_finite()) && !rows_decodable(v) {
                    for (dst, &src) in v[3..9].iter_mut().zip(&still) {
                        *dst = src as f32;
                    }
                    repaired += 1;
                }
            }
        }
        repaired
    }

    fn batch(
        &self,
        currents: &[Pose],
        buf: &mut [f32],
        horizon: usize,
        encode: bool,
    ) -> Result<()> {
        check_horizon(horizon)?;
        let expected = currents.len() * horizon * ACTION_DIM;
        if buf.len() != expected {
            return Err(EquiError::LengthMismatch {
                what: format!("action buffer [batch {}, horizon {horizon}, 10]", currents.len()),
                expected,
                actual: buf.len(),
            });
        }
        // Validate everything first (cheaply) so that an error leaves the buffer untouched.
        for (i, v) in buf.chunks_exact(ACTION_DIM).enumerate() {
            validate(v).map_err(|e| at_step(e, i / horizon, i % horizon))?;
        }
        if *self == Self::Absolute {
            return Ok(());
        }
        for (current, window) in currents.iter().zip(buf.chunks_exact_mut(horizon * ACTION_DIM)) {
            let t = Frame::from_pose(current);
            let t_inv = t.inverse();
            let mut prev = t;
            for v in window.chunks_exact_mut(ACTION_DIM) {
                let a = Frame::read(v);
                let out = match (self, encode) {
                    (Self::Relative, true) => t_inv * a,
                    (Self::Relative, false) => t * a,
                    (_, true) => {
                        let d = prev.inverse() * a;
                        prev = a;
                        d
                    }
                    (_, false) => {
                        prev = prev * a;
                        prev
                    }
                };
                out.write(v);
            }
        }
        Ok(())
    }
}

/// Whether Gram-Schmidt can decode the rot6d of one `[pos, rot6d, gripper]` vector (rows
/// neither zero nor parallel).
fn rows_decodable(v: &[f32]) -> bool {
    let a = Vector3::new(v[3] as f64, v[4] as f64, v[5] as f64);
    let b = Vector3::new(v[6] as f64, v[7] as f64, v[8] as f64);
    let (na2, nb2) = (a.norm_squared(), b.norm_squared());
    // |b - (a.b) a / |a|^2| = |a x b| / |a|, compared as in `matrix_from_rot6d`.
    na2 >= 1e-24 && a.cross(&b).norm_squared() > 1e-18 * na2 * nb2.max(1e-6)
}

/// Checks one `[pos, rot6d, gripper]` vector: finite, and a rot6d that Gram-Schmidt can
/// decode (the full decoder runs only to word the error).
fn validate(v: &[f32]) -> Result<()> {
    let ok_finite = v.iter().all(|x| x.is_finite());
    if ok_finite && rows_decodable(v) {
        return Ok(());
    }
    let v64: Vec<f64> = v.iter().map(|&x| x as f64).collect();
    super::rotation::check_finite("position", &v64[..3])?;
    super::rotation::check_finite("gripper", &v64[9..])?;
    matrix_from_rot6d(&v64[3..9])?;
    Ok(())
}

fn at_step(e: EquiError, batch: usize, step: usize) -> EquiError {
    match e {
        EquiError::NonFinite { what, value } => {
            EquiError::NonFinite { what: format!("{what} of action [{batch}, {step}]"), value }
        }
        EquiError::Degenerate { what, reason } => {
            EquiError::Degenerate { what: format!("{what} of action [{batch}, {step}]"), reason }
        }
        other => other,
    }
}

/// A pose as a rotation matrix and a translation: the fast path of the batched functions.
#[derive(Clone, Copy)]
struct Frame {
    r: Matrix3<f64>,
    p: Vector3<f64>,
}

impl std::ops::Mul for Frame {
    type Output = Frame;
    fn mul(self, o: Frame) -> Frame {
        Frame { r: self.r * o.r, p: self.r * o.p + self.p }
    }
}

impl Frame {
    fn from_pose(pose: &Pose) -> Self {
        Frame { r: pose.matrix3(), p: pose.iso.translation.vector }
    }

    fn inverse(&self) -> Self {
        let rt = self.r.transpose();
        Frame { r: rt, p: -(rt * self.p) }
    }

    /// Decodes a validated vector (see [`validate`]): Gram-Schmidt on the rot6d rows.
    fn read(v: &[f32]) -> Self {
        let a = Vector3::new(v[3] as f64, v[4] as f64, v[5] as f64);
        let b = Vector3::new(v[6] as f64, v[7] as f64, v[8] as f64);
        let a1 = a / a.norm();
        let b2 = b - a1 * a1.dot(&b);
        let a2 = b2 / b2.norm();
        let a3 = a1.cross(&a2);
        let r = Matrix3::new(a1.x, a1.y, a1.z, a2.x, a2.y, a2.z, a3.x, a3.y, a3.z);
        Frame { r, p: Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64) }
    }

    fn write(&self, v: &mut [f32]) {
        for k in 0..3 {
            v[k] = self.p[k] as f32;
            v[3 + k] = self.r[(0, k)] as f32;
            v[6 + k] = self.r[(1, k)] as f32;
        }
    }
}
