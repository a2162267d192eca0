//! The flagship example as a library: the built-in tabletop simulator ([`sim`]) with its
//! software cameras ([`render`]) and scripted experts ([`expert`]), robomimic/MimicGen HDF5
//! datasets ([`dataset`]), the symmetric diffusion policy ([`policy`], [`config`]), its
//! training ([`train`]) and closed-loop evaluation ([`eval`]), the report ([`report`]), and the
//! policy server for openpi's websocket clients ([`serve`]);
//! [`pipeline`] ties them into the CLI's commands.

pub mod config;
pub mod dataset;
pub mod error;
pub mod eval;
pub mod expert;
pub mod pipeline;
pub mod policy;
pub mod render;
pub mod report;
pub mod serve;
pub mod sim;
pub mod train;

pub use error::{Error, Result};

/// Keeps the memory a run frees for its next allocations. burn allocates and frees its tensors
/// at every operation; by default glibc gives the top of the heap back to the system once 128
/// KiB are free there, and maps large blocks afresh, so each step faults its buffers in again.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
pub fn keep_freed_memory() {
    // SAFETY: mallopt sets allocator parameters; call it before any other thread exists.
    // 32 MiB is the largest mmap threshold glibc accepts.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}

/// Nothing to do outside glibc.
#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
pub fn keep_freed_memory() {}
