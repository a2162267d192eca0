//! An episode of a task: the world, its step counter and success, and what the robot observes
//! (robomimic's observation keys).

use equi_core::se3::Pose;
use serde::{Deserialize, Serialize};

use super::task::Task;
use super::world::{GraspMiss, World};
use crate::render::{render_external, render_in_hand, CameraConfig};

/// The task and the cameras of an environment.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EnvConfig {
    /// Task and level.
    pub task: Task,
    /// The eye-in-hand camera.
    pub in_hand: CameraConfig,
    /// The external camera, if rendered.
    pub external: Option<CameraConfig>,
}

impl EnvConfig {
    /// A wide eye-in-hand camera (90 degrees: from the start height it sees the whole
    /// workspace) at `resolution`, plus an external camera of the same resolution.
    pub fn new(task: Task, resolution: usize) -> Self {
        Self {
            task,
            in_hand: CameraConfig { resolution, fov_deg: 90.0 },
            external: Some(CameraConfig { resolution, fov_deg: 60.0 }),
        }
    }
}

/// One time step's observation, as robomimic stores it.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    /// `robot0_eye_in_hand_image`, `n x n x 3` HWC.
    pub in_hand: Vec<u8>,
    /// `agentview_image`, if the external camera is on.
    pub external: Option<Vec<u8>>,
    /// `robot0_eef_pos`.
    pub eef_pos: [f64; 3],
    /// `robot0_eef_quat` (xyzw).
    pub eef_quat: [f64; 4],
    /// `robot0_gripper_qpos`: the two finger positions `(w/2, -w/2)`.
    pub gripper_qpos: [f64; 2],
}

impl Observation {
    /// The gripper pose of the observation.
    pub fn eef_pose(&self) -> Pose {
        Pose::from_pos_quat_xyzw(self.eef_pos, self.eef_quat).expect("a unit quaternion")
    }
}

/// An episode in progress.
#[derive(Clone, Debug)]
pub struct Env {
    /// Task and cameras.
    pub config: EnvConfig,
    /// The simulated state.
    pub world: World,
    /// Steps taken.
    pub steps: usize,
    /// Whether the task has succeeded (the episode then stops).
    pub success: bool,
    /// Whether the gripper has held a cube at some step (the first subtask of every task).
    pub grasped: bool,
    /// Every closing on a cube between the fingers that held nothing, and why.
    pub grasp_misses: Vec<GraspMiss>,
    scratch: Vec<f64>,
}

impl Env {
    /// Episode `seed` of the configured task.
    pub fn new(config: EnvConfig, seed: u64) -> Self {
        Self {
            world: config.task.spawn(seed),
            config,
            steps: 0,
            success: false,
            grasped: false,
            grasp_misses: vec![],
            scratch: vec![],
        }
    }

    /// Whether the episode is over (success or step limit).
    pub fn done(&self) -> bool {
        self.success || self.steps >= self.config.task.max_steps()
    }

    /// Renders and reads the current observation.
    pub fn observe(&mut self) -> Observation {
        let cam = self.config.in_hand;
        let mut in_hand = vec![0; cam.resolution * cam.resolution * 3];
        render_in_hand(&self.world, &cam, &mut in_hand, &mut self.scratch);
        let external = self.config.external.map(|cam| {
            let mut rgb = vec![0; cam.resolution * cam.resolution * 3];
            render_external(&self.world, &cam, &mut rgb, &mut self.scratch);
            rgb
        });
        let g = &self.world.gripper;
        let pose = g.pose();
        let p = pose.position();
        Observation {
            in_hand,
            external,
            eef_pos: p,
            eef_quat: pose.quat_xyzw(),
            gripper_qpos: [g.width / 2.0, -g.width / 2.0],
        }
    }

    /// Applies one absolute action (target pose, gripper command) unless the episode is over.
    pub fn step(&mut self, target: &Pose, grip: f64) {
        if self.done() {
            return;
        }
        self.grasp_misses.extend(self.world.step(target, grip));
        self.steps += 1;
        self.grasped |= self.world.held().is_some();
        self.success = self.config.task.success(&self.world);
    }

    /// The flat simulator state stored as robomimic's `states`: gripper (x, y, z, yaw, width),
    /// then per cube (x, y, z, yaw, size), then the held cube's index (-1 for none).
    pub fn state(&self) -> Vec<f64> {
        let g = &self.world.gripper;
        let mut s = vec![g.pos.x, g.pos.y, g.pos.z, g.yaw, g.width];
        for c in &self.world.cubes {
            s.extend([c.pos.x, c.pos.y, c.pos.z, c.yaw, c.size]);
        }
        s.push(self.world.held().map_or(-1.0, |i| i as f64));
        s
    }
}
