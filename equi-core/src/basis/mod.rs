//! Steerable kernel bases on R^2 (escnn's `kernels` + `BasisExpansion` sampling), and the
//! initialisation statistics that go with them.

mod config;
mod harmonic;
mod init;
mod kernel_basis;

pub use config::{BasisConfig, FrequencyCutoff, Ring};
pub use harmonic::{solve as solve_angular, AngularSolution};
pub use init::generalized_he_std;
pub use kernel_basis::{constraint_error, BasisElement, KernelBasis};
