//! Many environments stepped together, so that a policy is called once per step for all of
//! them; stepping and rendering run in parallel across environments.

use equi_core::se3::Pose;
use rayon::prelude::*;

use super::env::{Env, EnvConfig, Observation};

/// A batch of environments.
pub struct VecEnv {
    /// The environments, one per seed.
    pub envs: Vec<Env>,
}

impl VecEnv {
    /// One environment per seed.
    pub fn new(config: EnvConfig, seeds: impl IntoIterator<Item = u64>) -> Self {
        Self { envs: seeds.into_iter().map(|s| Env::new(config, s)).collect() }
    }

    /// Observations of every environment.
    pub fn observe(&mut self) -> Vec<Observation> {
        self.envs.par_iter_mut().map(Env::observe).collect()
    }

    /// One action per environment (finished ones ignore theirs).
    pub fn step(&mut self, actions: &[(Pose, f64)]) {
        assert_eq!(actions.len(), self.envs.len(), "VecEnv::step: one action per environment");
        self.envs.par_iter_mut().zip(actions).for_each(|(e, (p, g))| e.step(p, *g));
    }

    /// Whether every episode is over.
    pub fn all_done(&self) -> bool {
        self.envs.iter().all(Env::done)
    }
}
