//! The error type of equi-core: every input a user can get wrong is reported here, with the
//! value at fault, instead of a panic deep inside the math.

use thiserror::Error;

/// Errors returned by equi-core.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum EquiError {
    /// A group was requested with an order that does not exist.
    #[error("invalid group order {order}: the number of rotations N of C_N / D_N must be >= 1")]
    InvalidGroupOrder {
        /// The order that was requested.
        order: usize,
    },
    /// An irrep id that the group does not have.
    #[error("group {group} has no irrep {irrep}")]
    UnknownIrrep {
        /// The group, e.g. `C8`.
        group: String,
        /// The requested irrep, e.g. `psi_5`.
        irrep: String,
    },
    /// Two objects that must live on the same group do not.
    #[error("{what}: representations of different groups ({left} and {right})")]
    GroupMismatch {
        /// What was being built.
        what: String,
        /// The first group.
        left: String,
        /// The second group.
        right: String,
    },
    /// A representation given by its matrices is not an orthogonal group homomorphism.
    #[error("representation '{name}' is not valid: {reason}")]
    InvalidRepresentation {
        /// The representation's name.
        name: String,
        /// What check failed, with the element and the error.
        reason: String,
    },
    /// An invalid kernel or basis parameter.
    #[error("invalid kernel basis parameter: {0}")]
    InvalidBasisConfig(String),
    /// The constraint has no solution on the sampled grid.
    #[error("empty kernel basis for {rep_in} -> {rep_out} with kernel size {kernel_size}: {hint}")]
    EmptyBasis {
        /// Input representation name.
        rep_in: String,
        /// Output representation name.
        rep_out: String,
        /// Kernel size.
        kernel_size: usize,
        /// Why, and what to do about it.
        hint: String,
    },
    /// A number that must be finite is not.
    #[error("non-finite value in {what}: {value}")]
    NonFinite {
        /// Where the value was found.
        what: String,
        /// The value (NaN or +-inf).
        value: f64,
    },
    /// A geometric input that is degenerate (zero-norm quaternion, parallel rot6d rows...).
    #[error("degenerate {what}: {reason}")]
    Degenerate {
        /// The kind of input.
        what: String,
        /// Why it cannot be used.
        reason: String,
    },
    /// A buffer or sequence of the wrong length.
    #[error("{what}: expected length {expected}, got {actual}")]
    LengthMismatch {
        /// The buffer at fault.
        what: String,
        /// The length it must have.
        expected: usize,
        /// The length it has.
        actual: usize,
    },
}

/// Result alias of equi-core.
pub type Result<T> = std::result::Result<T, EquiError>;
