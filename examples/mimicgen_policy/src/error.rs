//! Errors of the example: each names the file, demo, key or option at fault.

use std::path::PathBuf;

/// An error of the simulator, the datasets or the CLI.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A bad option or configuration value.
    #[error("{0}")]
    Invalid(String),
    /// A problem with a dataset file: which file, and what in it.
    #[error("{}: {reason}", path.display())]
    Dataset {
        /// The file.
        path: PathBuf,
        /// What is wrong (demo, key, shape).
        reason: String,
    },
    /// A file system error.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// An error from the policy stack.
    #[error(transparent)]
    Policy(#[from] diffusion::DiffusionError),
}

/// Result with [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
