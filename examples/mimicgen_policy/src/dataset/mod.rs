//! robomimic/MimicGen datasets: the in-memory layout ([`demo`]), training batches ([`batches`]) and their rotation augmentation ([`augment`]), HDF5 files ([`hdf5`]),
//! conversion to policy trajectories ([`trajectory`]), demonstration generation with the
//! experts ([`generate`]) and Diffusion Policy's sequence sampler ([`sampler`]).

pub mod augment;
pub mod batches;
pub mod demo;
pub mod generate;
pub mod hdf5;
pub mod sampler;
pub mod trajectory;

pub use demo::{keys, Array, ArrayData, Dataset, Demo};
pub use trajectory::{ActionFormat, Trajectory};
