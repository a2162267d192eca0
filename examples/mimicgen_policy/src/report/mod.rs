//! Report artefacts: images and animations of rollouts ([`image`], [`gif`]), charts
//! ([`plot`]) and the run summary with its confidence interval ([`summary`]).

pub mod gif;
pub mod image;
pub mod plot;
pub mod summary;

pub use image::Rgb;

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// Writes `bytes` to `path` through `<path>.tmp` and a rename, so that a reader never sees a
/// half-written file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = PathBuf::from(format!("{}.tmp", path.display()));
    let io = |source| Error::Io { path: path.into(), source };
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}
