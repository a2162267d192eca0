//! The error type of the diffusion crate.

use thiserror::Error;

/// Errors returned by the diffusion crate.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum DiffusionError {
    /// An invalid scheduler, model or training configuration.
    #[error("invalid configuration of {what}: {reason}")]
    Config {
        /// The component.
        what: String,
        /// What is wrong.
        reason: String,
    },
    /// A timestep outside the schedule.
    #[error("timestep {timestep} is outside the schedule (0..{train_timesteps})")]
    Timestep {
        /// The timestep.
        timestep: usize,
        /// The number of training timesteps.
        train_timesteps: usize,
    },
    /// A timestep in range but not in the sampler's current inference schedule.
    #[error("timestep {timestep} is not in the {sampler} inference schedule ({schedule}): step at one of its timesteps, or set_timesteps first")]
    OffSchedule {
        /// The timestep.
        timestep: usize,
        /// The sampler.
        sampler: String,
        /// The schedule, summarised.
        schedule: String,
    },
    /// A tensor shape the operation cannot take.
    #[error("{what}: {reason}")]
    Shape {
        /// The operation.
        what: String,
        /// The shapes involved.
        reason: String,
    },
}

/// Result alias of the diffusion crate.
pub type Result<T> = std::result::Result<T, DiffusionError>;
