//! equi-core: the math of symmetric robot policies, in plain f64 with nalgebra (no burn).
//!
//! - [`group`]: the planar groups C_N and D_N and their action on R^2;
//! - [`irrep`] and [`repr`]: irreps, representations and their decomposition into irreps;
//! - [`basis`]: steerable kernel bases on R^2 with escnn's defaults, bias expansion and the
//!   generalized He initialisation statistics;
//! - [`se3`]: poses, action (absolute / relative / delta) and proprioception representations.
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
