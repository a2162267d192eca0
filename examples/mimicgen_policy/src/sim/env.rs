//! An episode of a task: the world, its step counter and success, and what the robot observes
//! (robomimic's observation keys).

use equi_core::se3::Pose;
use serde::{Deserialize, Serialize};

use super::task::Task;
use super::world::{Closing, World};
use crate::render::{render_external, render_in_hand, CameraConfig, Scratch};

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
            in_hand: CameraConfig::new(resolution, 90.0),
            external: Some(CameraConfig::new(resolution, 60.0)),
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

/// A held cube let go of, and where it came to rest relative to the cube the task places it on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Release {
    /// The released cube.
    pub cube: usize,
    /// Planar distance (m) from the released cube's centre to its target's centre, if the task
    /// places this cube on another one.
    pub target_offset: Option<f64>,
    /// Whether it rests on its target.
    pub on_target: bool,
    /// Planar distance (m) from where the cube was grasped.
    pub carried: f64,
    /// Steps it was held.
    pub held_steps: usize,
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
    /// Every closing on a cube between the fingers, held or not.
    pub closings: Vec<Closing>,
    /// Every cube grasped, in order (a cube let go of and grasped again counts twice).
    pub picks: Vec<usize>,
    /// Every release of a held cube, in order.
    pub releases: Vec<Release>,
    /// Where and at which step the held cube was grasped.
    picked: Option<(nalgebra::Vector2<f64>, usize)>,
    scratch: Scratch,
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
            closings: vec![],
            picks: vec![],
            releases: vec![],
            picked: None,
            scratch: Scratch::default(),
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
        let before = self.world.held();
        self.closings.extend(self.world.step(target, grip));
        self.steps += 1;
        let after = self.world.held();
        if before != after {
            if let Some(cube) = before {
                self.releases.push(self.release_of(cube));
            }
            self.picks.extend(after);
            self.picked = after.map(|c| (self.world.cubes[c].pos.xy(), self.steps));
        }
        self.grasped |= after.is_some();
        self.success = self.config.task.success(&self.world);
    }

    fn release_of(&self, cube: usize) -> Release {
        let target = self.config.task.target_of(cube);
        let here = self.world.cubes[cube].pos.xy();
        let (from, at) = self.picked.unwrap_or((here, self.steps));
        Release {
            carried: (here - from).norm(),
            held_steps: self.steps - at,
            cube,
            target_offset: target.map(|t| (here - self.world.cubes[t].pos.xy()).norm()),
            on_target: target.is_some_and(|t| self.world.rests_on(cube, t)),
        }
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

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::*;
    use crate::expert::Expert;
    use crate::sim::task::{Level, TaskKind};
    use crate::sim::world::gripper_pose;

    /// Runs the expert until it holds a cube, then carries the cube 12 cm along x and opens.
    fn carry_aside_and_open(kind: TaskKind, seed: u64) -> Env {
        let task = Task { kind, level: Level::D1 };
        let mut env = Env::new(EnvConfig::new(task, 16), seed);
        let mut expert = Expert::new(&task, &env.world, seed);
        while env.world.held().is_none() {
            let (target, grip) = expert.act(&env.world);
            env.step(&target, grip);
            assert!(!env.done(), "seed {seed}: no grasp");
        }
        let g = env.world.gripper.clone();
        let away = gripper_pose(g.pos + Vector3::new(0.12, 0.0, 0.08), g.yaw);
        for _ in 0..10 {
            env.step(&away, 1.0);
        }
        env.step(&away, -1.0);
        env
    }

    #[test]
    fn an_expert_stack_picks_the_red_cube_and_releases_it_on_the_green_one() {
        let task = Task { kind: TaskKind::Stack, level: Level::D1 };
        for seed in 0..5 {
            let mut env = Env::new(EnvConfig::new(task, 16), seed);
            let mut expert = Expert::new(&task, &env.world, seed);
            while !env.done() {
                let (target, grip) = expert.act(&env.world);
                env.step(&target, grip);
            }
            assert!(env.success, "seed {seed}");
            assert_eq!(env.picks, vec![0], "seed {seed}");
            let [r] = env.releases[..] else { panic!("seed {seed}: {:?}", env.releases) };
            assert!(r.on_target && r.cube == 0, "seed {seed}: {r:?}");
            assert!(r.target_offset.unwrap() < env.world.cubes[1].size / 2.0, "seed {seed}: {r:?}");
        }
    }

    #[test]
    fn a_release_beside_the_target_records_its_distance() {
        let env = carry_aside_and_open(TaskKind::Stack, 3);
        let [r] = env.releases[..] else { panic!("{:?}", env.releases) };
        let (red, green) = (&env.world.cubes[0], &env.world.cubes[1]);
        let d = (red.pos.xy() - green.pos.xy()).norm();
        assert!(!r.on_target && !env.success, "{r:?}");
        assert!((r.target_offset.unwrap() - d).abs() < 1e-12, "{r:?} against {d}");
        assert!((r.carried - 0.12).abs() < 0.005 && r.held_steps == 11, "{r:?}");
        // A lifted cube has no target: its release records none.
        let env = carry_aside_and_open(TaskKind::Lift, 3);
        assert_eq!(env.picks, vec![0]);
        let [r] = env.releases[..] else { panic!("{:?}", env.releases) };
        assert_eq!((r.cube, r.target_offset, r.on_target), (0, None, false));
    }
}
