//! Scripted experts: waypoint scripts (approach, align yaw, descend, close, lift, move, place,
//! release) that move a target pose, the "carrot", at bounded speed; the carrot is the
//! absolute action. Each demonstration draws its own speeds and offsets.
//!
//! The yaw is aligned close above the cube, where the eye-in-hand camera sees it large: from
//! the start height a cube spans about 3 pixels of a 44-pixel image, too few to see its yaw, so
//! a policy could not learn a turn made there.
//!
//! Every waypoint is computed in the frame of a cube or of the gripper, and the per-demo
//! offsets are drawn in those frames, so the expert commutes with planar rigid transforms of the
//! world. The grasp yaw is the cube face pair closest to the gripper's current yaw.
//!
//! A [`perturbed`](Expert::perturbed) expert executes its action plus a small random planar
//! offset, while the clean action is what a demonstration records (DART, Laskey et al. 2017):
//! the demonstrations then show the gripper slightly off the expert's path and the action that
//! brings it back, the states a learned policy drifts into. In some episodes it also fumbles
//! its first grasp (the executed descent is off centre or misaligned, so the closing holds
//! nothing); every expert retries a closing that held nothing (rise closed, as a lift starts,
//! then open, align, descend, close), so those demonstrations show the recovery.

use std::f64::consts::PI;

use nalgebra::{Vector2, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::sim::world::{gripper_pose, rot2, wrap_angle, wrap_quarter, World, MAX_WIDTH};
use crate::sim::{Task, TaskKind};
use equi_core::se3::Pose;

/// Height above the cube top at which the yaw alignment ends (m).
const PREGRASP: f64 = 0.025;

/// Radius of the disc a perturbed expert draws each executed position's planar offset from,
/// uniformly (m; standard deviation 5 mm along any axis).
pub const PERTURB_XY: f64 = 0.01;
/// Half-width of the uniform yaw offset a perturbed expert adds to each executed yaw (rad;
/// 5 degrees, standard deviation 2.9).
pub const PERTURB_YAW: f64 = 5.0 * PI / 180.0;
/// Probability that a perturbed expert fumbles its first grasp.
pub const FUMBLE_PROBABILITY: f64 = 0.3;

/// How a fumbled grasp's descent and closing are executed: off by `offset` (in cube 0's frame)
/// and `yaw`.
#[derive(Clone, Copy, Debug)]
struct Fumble {
    offset: Vector2<f64>,
    yaw: f64,
}

/// Per-demonstration randomisation.
#[derive(Clone, Debug)]
struct Style {
    fast: f64,
    slow: f64,
    turn: f64,
    hover: f64,
    carry: f64,
    grasp_offset: Vector2<f64>,
    grasp_height: f64,
    place_offset: Vector2<f64>,
    close_steps: usize,
    release_steps: usize,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Stage {
    Approach(usize),
    Align(usize),
    Descend(usize),
    Close,
    Recover(usize),
    Reopen,
    Lift,
    Raise,
    MoveOver(usize),
    Lower(usize),
    Release,
    Retreat,
    Done,
}

/// A scripted expert for one episode.
#[derive(Clone, Debug)]
pub struct Expert {
    style: Style,
    plan: Vec<Stage>,
    stage: usize,
    carrot: Vector3<f64>,
    yaw: f64,
    grip: f64,
    waypoint: Option<(Vector3<f64>, f64)>,
    waited: usize,
    noise: Option<StdRng>,
    fumble: Option<Fumble>,
    offset: Vector3<f64>,
    yaw_offset: f64,
}

impl Expert {
    /// The expert for `task` starting at `world`, with its style drawn from `seed`.
    pub fn new(task: &Task, world: &World, seed: u64) -> Self {
        let mut rng = StdRng::seed_from_u64(seed ^ 0xe4_9e_27);
        let speed = rng.random_range(0.75..1.0);
        let mut jitter = |m: f64| Vector2::new(rng.random_range(-m..m), rng.random_range(-m..m));
        let grasp_offset = jitter(0.004);
        let place_offset = jitter(0.004);
        let style = Style {
            fast: 0.032 * speed,
            slow: 0.014 * speed,
            turn: 0.2 * speed,
            hover: rng.random_range(0.06..0.09),
            carry: rng.random_range(0.15..0.17),
            grasp_offset,
            grasp_height: rng.random_range(-0.004..0.004),
            place_offset,
            close_steps: rng.random_range(3..=5),
            release_steps: rng.random_range(2..=3),
        };
        use Stage::*;
        let pick = |c| [Approach(c), Align(c), Descend(c), Close, Lift];
        let place = |b| [MoveOver(b), Lower(b), Release, Retreat];
        let mut plan: Vec<Stage> = match task.kind {
            TaskKind::Lift => vec![Approach(0), Align(0), Descend(0), Close, Raise],
            TaskKind::Stack => [&pick(0)[..], &place(1)].concat(),
            TaskKind::StackThree => [&pick(0)[..], &place(1), &pick(2), &place(0)].concat(),
        };
        plan.push(Done);
        Self {
            style,
            plan,
            stage: 0,
            carrot: world.gripper.pos,
            yaw: world.gripper.yaw,
            grip: -1.0,
            waypoint: None,
            waited: 0,
            noise: None,
            fumble: None,
            offset: Vector3::zeros(),
            yaw_offset: 0.0,
        }
    }

    /// This expert with its executed poses perturbed by up to [`PERTURB_XY`] and
    /// [`PERTURB_YAW`] (uniform, drawn from `seed`), and with probability
    /// [`FUMBLE_PROBABILITY`] its first grasp fumbled: the descent and the closing executed
    /// 2-3 cm off centre or 25-35 degrees off the cube's faces.
    pub fn perturbed(mut self, seed: u64) -> Self {
        let mut rng = StdRng::seed_from_u64(seed ^ 0xda27);
        if rng.random_bool(FUMBLE_PROBABILITY) {
            let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let angle = rng.random_range(-PI..PI);
            let size = rng.random_range(0.0..1.0);
            self.fumble = Some(if rng.random_bool(0.5) {
                let r = 0.02 + 0.01 * size;
                Fumble { offset: rot2(angle, Vector2::new(r, 0.0)), yaw: 0.0 }
            } else {
                Fumble { offset: Vector2::zeros(), yaw: sign * (25.0 + 10.0 * size).to_radians() }
            });
        }
        self.noise = Some(rng);
        self
    }

    /// The pose to execute for the last [`act`](Self::act): its target plus the perturbation
    /// (the target itself for an unperturbed expert).
    pub fn executed(&self) -> Pose {
        gripper_pose(self.carrot + self.offset, wrap_angle(self.yaw + self.yaw_offset))
    }

    /// Whether the script has finished.
    pub fn done(&self) -> bool {
        self.plan[self.stage] == Stage::Done
    }

    /// The next absolute action: target pose and gripper command (-1 open, 1 close).
    pub fn act(&mut self, world: &World) -> (Pose, f64) {
        loop {
            let stage = self.plan[self.stage];
            if self.waypoint.is_none() {
                self.waypoint = Some(self.waypoint_of(stage, world));
                self.waited = 0;
            }
            let (goal, goal_yaw) = self.waypoint.expect("set above");
            let speed = match stage {
                Stage::Align(_) | Stage::Descend(_) | Stage::Lower(_) => self.style.slow,
                _ => self.style.fast,
            };
            let reached = self.advance(goal, goal_yaw, speed);
            match stage {
                Stage::Close => self.grip = 1.0,
                Stage::Release | Stage::Reopen => self.grip = -1.0,
                _ => {}
            }
            let settled = match stage {
                Stage::Close => self.waited >= self.style.close_steps,
                Stage::Release => self.waited >= self.style.release_steps,
                Stage::Reopen => world.gripper.width >= MAX_WIDTH - 1e-9 || self.waited >= 6,
                Stage::Done => false,
                _ => {
                    // The gripper has caught up with the last executed pose.
                    let yaw = self.yaw + self.yaw_offset;
                    reached
                        && ((world.gripper.pos - self.carrot - self.offset).norm() < 0.002
                            && wrap_angle(world.gripper.yaw - yaw).abs() < 0.01
                            || self.waited >= 6)
                }
            };
            if settled {
                self.stage += 1;
                if stage == Stage::Close {
                    self.fumble = None;
                    if world.grasp.is_none() {
                        // Held nothing: rise closed as a lift would, then open and try again
                        // from the alignment above the cube. The chunk a policy plans at a
                        // closing is the same whether it holds; the choice to open comes where
                        // the closed, empty fingers show.
                        let c = self.plan[..self.stage]
                            .iter()
                            .rev()
                            .find_map(|s| match s {
                                Stage::Descend(c) => Some(*c),
                                _ => None,
                            })
                            .expect("a closing follows a descent");
                        use Stage::*;
                        self.plan.splice(
                            self.stage..self.stage,
                            [Recover(c), Reopen, Align(c), Descend(c), Close],
                        );
                    }
                }
                self.waypoint = None;
                continue;
            }
            if reached {
                self.waited += 1;
            }
            if let Some(rng) = &mut self.noise {
                // Directions are drawn from cube 0's yaw, so that the perturbed expert
                // commutes with turns of the scene about the world and about the gripper.
                let frame = world.cubes[0].yaw;
                let (xy, yaw) = match self.fumble {
                    Some(f) if matches!(stage, Stage::Descend(_) | Stage::Close) => {
                        (rot2(frame, f.offset), f.yaw)
                    }
                    _ => {
                        let r = PERTURB_XY * rng.random::<f64>().sqrt();
                        let xy = rot2(frame + rng.random_range(-PI..PI), Vector2::new(r, 0.0));
                        (xy, rng.random_range(-PERTURB_YAW..=PERTURB_YAW))
                    }
                };
                self.offset = Vector3::new(xy.x, xy.y, 0.0);
                self.yaw_offset = yaw;
            }
            return (gripper_pose(self.carrot, self.yaw), self.grip);
        }
    }

    /// Moves the carrot towards the waypoint by at most `speed`; true once there.
    fn advance(&mut self, goal: Vector3<f64>, goal_yaw: f64, speed: f64) -> bool {
        let d = goal - self.carrot;
        let n = d.norm();
        self.carrot = if n > speed { self.carrot + d * (speed / n) } else { goal };
        let dy = wrap_angle(goal_yaw - self.yaw);
        self.yaw = wrap_angle(self.yaw + dy.clamp(-self.style.turn, self.style.turn));
        n <= speed && dy.abs() <= self.style.turn
    }

    /// The direction from the carrot to `goal` (the gripper's yaw when they coincide): the
    /// frame the per-demo offsets are drawn in, so that they turn with the scene both under
    /// planar transforms of the world and under rotations about the gripper.
    fn heading(&self, goal: Vector2<f64>) -> f64 {
        let d = goal - self.carrot.xy();
        if d.norm() < 1e-6 {
            self.yaw
        } else {
            d.y.atan2(d.x)
        }
    }

    fn waypoint_of(&self, stage: Stage, world: &World) -> (Vector3<f64>, f64) {
        let s = &self.style;
        let here = (self.carrot, self.yaw);
        let lifted = |xy: Vector2<f64>, z: f64| Vector3::new(xy.x, xy.y, z);
        match stage {
            Stage::Approach(c) => {
                let cube = &world.cubes[c];
                let xy = cube.pos.xy() + rot2(self.heading(cube.pos.xy()), s.grasp_offset);
                (lifted(xy, cube.top() + s.hover), self.yaw)
            }
            Stage::Align(c) => {
                let cube = &world.cubes[c];
                let yaw = wrap_angle(self.yaw + wrap_quarter(cube.yaw - self.yaw));
                (lifted(self.carrot.xy(), cube.top() + PREGRASP), yaw)
            }
            Stage::Descend(c) => {
                let cube = &world.cubes[c];
                (lifted(self.carrot.xy(), cube.pos.z + s.grasp_height), self.yaw)
            }
            Stage::Recover(c) => {
                (lifted(self.carrot.xy(), world.cubes[c].top() + PREGRASP), self.yaw)
            }
            Stage::Lift => (lifted(self.carrot.xy(), s.carry), self.yaw),
            Stage::Raise => {
                let z = world.grasp.map_or(s.carry, |g| world.cubes[g.cube].pos.z + g.drop + 0.14);
                (lifted(self.carrot.xy(), z), self.yaw)
            }
            Stage::MoveOver(b) => {
                let base = &world.cubes[b];
                let offset = world.grasp.map_or(Vector2::zeros(), |g| g.offset);
                let xy = base.pos.xy() + rot2(self.heading(base.pos.xy()), s.place_offset)
                    - rot2(self.yaw, offset);
                (lifted(xy, self.carrot.z), self.yaw)
            }
            Stage::Lower(b) => {
                let base = &world.cubes[b];
                let (half, drop) =
                    world.grasp.map_or((0.025, 0.0), |g| (world.cubes[g.cube].size / 2.0, g.drop));
                (lifted(self.carrot.xy(), base.top() + half + drop + 0.006), self.yaw)
            }
            Stage::Retreat => (self.carrot + Vector3::new(0.0, 0.0, 0.06), self.yaw),
            Stage::Close | Stage::Reopen | Stage::Release | Stage::Done => here,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::world::yaw_of;
    use crate::sim::{Env, EnvConfig, Level};

    #[test]
    fn a_perturbed_expert_executes_bounded_offsets_and_still_succeeds() {
        let task = Task { kind: TaskKind::Stack, level: Level::D1 };
        for seed in 0..12 {
            let mut env = Env::new(EnvConfig::new(task, 16), seed);
            let mut expert = Expert::new(&task, &env.world, seed).perturbed(seed);
            if expert.fumble.is_some() {
                continue; // larger offsets while it fumbles: the next test
            }
            let mut largest = 0.0f64;
            while !env.done() {
                let (target, grip) = expert.act(&env.world);
                let executed = expert.executed();
                let d = executed.iso.translation.vector - target.iso.translation.vector;
                let dyaw = wrap_angle(yaw_of(&executed) - yaw_of(&target));
                assert!(d.z.abs() < 1e-12, "seed {seed}: vertical offset {}", d.z);
                assert!(d.xy().norm() <= PERTURB_XY + 1e-12);
                assert!(dyaw.abs() <= PERTURB_YAW + 1e-9);
                largest = largest.max(d.xy().norm());
                env.step(&executed, grip);
            }
            assert!(env.success, "seed {seed}: the perturbed expert failed");
            assert!(largest > PERTURB_XY / 2.0, "seed {seed}: offsets up to {largest} m only");
        }
    }

    #[test]
    fn a_fumbled_grasp_holds_nothing_and_the_retry_succeeds() {
        for kind in [TaskKind::Lift, TaskKind::Stack] {
            let task = Task { kind, level: Level::D1 };
            let (mut fumbled, mut missed, n) = (0, 0, 60);
            for seed in 0..n {
                let mut env = Env::new(EnvConfig::new(task, 16), seed);
                let mut expert = Expert::new(&task, &env.world, seed).perturbed(seed);
                fumbled += usize::from(expert.fumble.is_some());
                let mut closings = 0;
                let mut was_closing = false;
                let mut openings_while_empty = vec![];
                while !env.done() {
                    let (_, grip) = expert.act(&env.world);
                    closings += usize::from(grip > 0.0 && !was_closing);
                    if was_closing && grip <= 0.0 && env.world.held().is_none() {
                        let g = &env.world.gripper;
                        openings_while_empty.push((g.pos.z - env.world.cubes[0].top(), g.width));
                    }
                    was_closing = grip > 0.0;
                    env.step(&expert.executed(), grip);
                }
                assert!(env.success, "{kind} seed {seed}: failed");
                if env.closings.iter().any(|c| c.miss.is_some()) {
                    missed += 1;
                    // One closing that held nothing, then the retry's closing.
                    assert_eq!(closings, 2, "{kind} seed {seed}: {:?}", env.closings);
                    // It opens only once risen, closed, to the alignment height: the empty
                    // fingers show before the demonstration departs from a lift.
                    let [(dz, width)] = openings_while_empty[..] else {
                        panic!("{kind} seed {seed}: {openings_while_empty:?}")
                    };
                    assert!(
                        dz > PREGRASP - 0.004 && width < 1e-9,
                        "{kind} seed {seed}: {dz} {width}"
                    );
                }
            }
            assert!(missed > 0 && missed <= fumbled, "{kind}: {missed} missed, {fumbled} fumbled");
            assert!(fumbled >= n as usize / 6 && fumbled <= n as usize / 2, "{kind}: {fumbled}");
        }
    }
}
