//! The flagship example as a library: the built-in tabletop simulator ([`sim`]) with its
//! software cameras ([`render`]) and scripted experts ([`expert`]), robomimic/MimicGen HDF5
//! datasets ([`dataset`]), the symmetric diffusion policy ([`policy`], [`config`]), its
//! training ([`train`]) and closed-loop evaluation ([`eval`]), the report ([`report`]), and the
//! policy server for openpi's websocket clients ([`serve`]);
//! [`pipeline`] ties them into the CLI's commands.
//!
//! One episode of the scripted Stack expert in the built-in simulator, observed as robomimic
//! stores it:
//!
//! ```
//! use mimicgen_policy::expert::Expert;
//! use mimicgen_policy::sim::{Env, EnvConfig, Level, Task, TaskKind};
//!
//! let task = Task { kind: TaskKind::Stack, level: Level::D1 };
//! let mut env = Env::new(EnvConfig::new(task, 40), 3); // 40 x 40 cameras, episode seed 3
//! let mut expert = Expert::new(&task, &env.world, 3);
//! while !env.done() {
//!     let obs = env.observe();
//!     assert_eq!(obs.in_hand.len(), 40 * 40 * 3); // robot0_eye_in_hand_image, HWC u8
//!     let (target, gripper) = expert.act(&env.world); // world-frame pose, gripper command
//!     env.step(&target, gripper);
//! }
//! assert!(env.success && env.picks == [0]);
//! ```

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
pub mod sweep;
pub mod train;

pub use error::{Error, Result};

pub use equi_nn::kernels::keep_freed_memory;
