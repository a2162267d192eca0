//! The built-in tabletop simulator: world and kinematics ([`world`]), tasks and levels
//! ([`task`]), episodes with robomimic-style observations ([`env`](mod@env)) and batches of episodes
//! ([`vec_env`]).

pub mod env;
pub mod task;
pub mod vec_env;
pub mod world;

pub use env::{Env, EnvConfig, Observation, Release};
pub use task::{Level, Task, TaskKind};
pub use vec_env::VecEnv;
pub use world::{Closing, GraspMiss, World};
