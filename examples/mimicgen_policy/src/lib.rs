//! The flagship example as a library: the built-in tabletop simulator ([`sim`]) with its
//! software cameras ([`render`]) and scripted experts ([`expert`]), and robomimic/MimicGen HDF5
//! datasets ([`dataset`]).

pub mod dataset;
pub mod error;
pub mod expert;
pub mod render;
pub mod report;
pub mod sim;

pub use error::{Error, Result};
