//! equi-core: the math of symmetric robot policies, in plain f64 with nalgebra (no burn).
//!
//! - [`group`]: the planar groups C_N and D_N and their action on R^2;
//! - [`irrep`] and [`repr`]: irreps, representations and their decomposition into irreps;
//! - [`basis`]: steerable kernel bases on R^2 with escnn's defaults, bias expansion and the
//!   generalized He initialisation statistics;
//! - [`se3`]: poses, action (absolute / relative / delta) and proprioception representations.
//!
//! Group elements act on the plane, representations on feature vectors, and an action
//! representation turns target poses into what the policy predicts:
//!
//! ```
//! use equi_core::se3::{ActionRepresentation, Pose};
//! use equi_core::{Group, Representation};
//!
//! # fn main() -> equi_core::Result<()> {
//! let c8 = Group::cyclic(8)?;
//! let quarter = c8.element(2)?; // rotation by 2 * 45 degrees
//! let r = c8.action_matrix(quarter); // [[0, -1], [1, 0]]
//! assert!((r[(1, 0)] - 1.0).abs() < 1e-12);
//! // The regular representation permutes the 8 channels of a field: a cyclic shift by 2.
//! let regular = Representation::regular(c8).matrix(quarter);
//! assert!((regular[(2, 0)] - 1.0).abs() < 1e-12 && regular[(0, 0)].abs() < 1e-12);
//!
//! // A relative trajectory: targets in the current gripper frame, decoded back exactly.
//! let current = Pose::from_pos_axis_angle([0.1, 0.0, 0.9], [0.0, 0.0, 0.5])?;
//! let targets = [Pose::from_pos_axis_angle([0.2, 0.1, 0.8], [0.1, 0.0, 0.4])?];
//! let relative = ActionRepresentation::Relative.encode(&current, &targets)?;
//! let decoded = ActionRepresentation::Relative.decode(&current, &relative)?;
//! let (metres, radians) = decoded[0].distance(&targets[0]);
//! assert!(metres < 1e-12 && radians < 1e-9);
//! # Ok(())
//! # }
//! ```
#![warn(missing_docs)]

pub mod basis;
pub mod error;
pub mod group;
pub mod irrep;
pub mod repr;
pub mod se3;

pub use error::{EquiError, Result};
pub use group::{CyclicGroup, DihedralGroup, Group, GroupElement};
pub use irrep::IrrepId;
pub use repr::Representation;
