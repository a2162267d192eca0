//! The error type of equi-nn: wrong field types, shapes and configurations, reported with the
//! layer at fault and the shapes involved.

use equi_core::EquiError;
use thiserror::Error;

/// Errors returned by equi-nn.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum NnError {
    /// An error from the group / representation / basis math.
    #[error(transparent)]
    Core(#[from] EquiError),
    /// The input's field type is not the one the layer was built for.
    #[error("{layer}: input field type {actual} does not match the layer's {expected}")]
    FieldTypeMismatch {
        /// The layer.
        layer: String,
        /// The field type the layer expects.
        expected: String,
        /// The field type it got.
        actual: String,
    },
    /// A tensor shape the layer cannot take.
    #[error("{layer}: {reason}")]
    Shape {
        /// The layer.
        layer: String,
        /// What is wrong, with the shapes.
        reason: String,
    },
    /// A pointwise operation on a representation that is not a permutation.
    #[error("{layer}: field '{rep}' is not a permutation representation, so a pointwise {op} would break equivariance; use permutation fields (trivial, regular) or a norm nonlinearity")]
    NotPointwise {
        /// The layer.
        layer: String,
        /// The offending representation.
        rep: String,
        /// The operation.
        op: String,
    },
    /// A weight file that cannot be loaded into a module.
    #[error("loading {file}: {reason}")]
    Load {
        /// The file.
        file: String,
        /// What went wrong (missing, unexpected or mis-shaped keys, unreadable file).
        reason: String,
    },
    /// An invalid layer or encoder configuration.
    #[error("invalid configuration of {layer}: {reason}")]
    Config {
        /// The layer.
        layer: String,
        /// What is wrong.
        reason: String,
    },
}

/// Result alias of equi-nn.
pub type Result<T> = std::result::Result<T, NnError>;
