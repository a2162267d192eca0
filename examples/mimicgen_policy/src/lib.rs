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
