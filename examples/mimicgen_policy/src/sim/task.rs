//! The built-in tasks and their MimicGen-style difficulty levels: how a world is spawned, when
//! an episode succeeds, and its step limit.

use std::f64::consts::PI;
use std::fmt;
use std::str::FromStr;

use nalgebra::{Vector2, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use super::world::{Cube, Dynamics, Gripper, TableFrame, World, MAX_WIDTH};
use crate::error::{Error, Result};

/// Red, green, blue.
pub const COLORS: [[u8; 3]; 3] = [[210, 40, 40], [40, 170, 60], [50, 80, 215]];

/// A built-in task.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskKind {
    /// Raise the red cube 10 cm.
    Lift,
    /// Red on green (the Stack analogue).
    Stack,
    /// Red on green, then blue on red.
    StackThree,
}

/// Randomisation of the initial state, as MimicGen's levels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Level {
    /// Small perturbations of nominal positions (+-2 cm) and yaws (+-15 degrees).
    D0,
    /// Positions anywhere in the workspace, yaw over the full circle.
    D1,
}

/// A task at a level.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Task {
    /// Which task.
    pub kind: TaskKind,
    /// Which level.
    pub level: Level,
}

/// Half-width of the square region cubes spawn in at level D1 (m).
pub const WORKSPACE: f64 = 0.18;
/// Height of the gripper at the start of an episode (m).
pub const START_HEIGHT: f64 = 0.25;

impl Task {
    /// Cubes in the task.
    pub fn num_cubes(&self) -> usize {
        match self.kind {
            TaskKind::Lift => 1,
            TaskKind::Stack => 2,
            TaskKind::StackThree => 3,
        }
    }

    /// Step limit of an episode.
    pub fn max_steps(&self) -> usize {
        match self.kind {
            TaskKind::Lift => 100,
            TaskKind::Stack => 180,
            TaskKind::StackThree => 320,
        }
    }

    /// The initial world of episode `seed`.
    pub fn spawn(&self, seed: u64) -> World {
        let mut rng = StdRng::seed_from_u64(seed ^ 0x005e_ed0f_e91d);
        let nominal = [Vector2::new(0.0, -0.08), Vector2::new(0.0, 0.08), Vector2::new(0.1, 0.0)];
        let n = self.num_cubes();
        let mut cubes: Vec<Cube> = Vec::with_capacity(n);
        while cubes.len() < n {
            let i = cubes.len();
            let size = rng.random_range(0.04..=0.05);
            let (xy, yaw) = match self.level {
                Level::D0 => (
                    nominal[i]
                        + Vector2::new(
                            rng.random_range(-0.02..0.02),
                            rng.random_range(-0.02..0.02),
                        ),
                    rng.random_range(-15f64..15.0).to_radians(),
                ),
                Level::D1 => (
                    Vector2::new(
                        rng.random_range(-WORKSPACE..WORKSPACE),
                        rng.random_range(-WORKSPACE..WORKSPACE),
                    ),
                    rng.random_range(-PI..PI),
                ),
            };
            if cubes.iter().all(|c| (c.pos.xy() - xy).norm() > 0.1) {
                cubes.push(Cube {
                    pos: Vector3::new(xy.x, xy.y, size / 2.0),
                    yaw,
                    size,
                    color: COLORS[i],
                });
            }
        }
        let gripper = Gripper {
            pos: Vector3::new(
                rng.random_range(-0.01..0.01),
                rng.random_range(-0.01..0.01),
                START_HEIGHT,
            ),
            yaw: rng.random_range(-0.05..0.05),
            width: MAX_WIDTH,
        };
        World {
            gripper,
            cubes,
            grasp: None,
            table: TableFrame { origin: Vector2::zeros(), yaw: 0.0 },
            dynamics: Dynamics::default(),
        }
    }

    /// The cube that cube `cube` must be placed on, if the task moves it onto one.
    pub fn target_of(&self, cube: usize) -> Option<usize> {
        match (self.kind, cube) {
            (TaskKind::Stack | TaskKind::StackThree, 0) => Some(1),
            (TaskKind::StackThree, 2) => Some(0),
            _ => None,
        }
    }

    /// Whether the task picks cube `cube` up (every other cube stays where it spawned).
    pub fn moves(&self, cube: usize) -> bool {
        cube == 0 || self.target_of(cube).is_some()
    }

    /// Whether `world` is a success state of this task.
    pub fn success(&self, world: &World) -> bool {
        match self.kind {
            TaskKind::Lift => world.cubes[0].pos.z - world.cubes[0].size / 2.0 >= 0.10,
            TaskKind::Stack => world.rests_on(0, 1),
            TaskKind::StackThree => world.rests_on(0, 1) && world.rests_on(2, 0),
        }
    }
}

impl fmt::Display for TaskKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            TaskKind::Lift => "lift",
            TaskKind::Stack => "stack",
            TaskKind::StackThree => "stack_three",
        })
    }
}

impl FromStr for TaskKind {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        match s {
            "lift" => Ok(Self::Lift),
            "stack" => Ok(Self::Stack),
            "stack_three" => Ok(Self::StackThree),
            _ => Err(Error::Invalid(format!(
                "unknown task '{s}' (expected lift, stack or stack_three)"
            ))),
        }
    }
}

impl fmt::Display for Level {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Level::D0 => "D0",
            Level::D1 => "D1",
        })
    }
}

impl FromStr for Level {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_uppercase().as_str() {
            "D0" => Ok(Self::D0),
            "D1" => Ok(Self::D1),
            _ => Err(Error::Invalid(format!("unknown level '{s}' (expected D0 or D1)"))),
        }
    }
}

impl fmt::Display for Task {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {}", self.kind, self.level)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spawns_are_seeded_separated_and_inside_the_workspace() {
        let task = Task { kind: TaskKind::StackThree, level: Level::D1 };
        assert_eq!(task.spawn(3), task.spawn(3));
        assert_ne!(task.spawn(3), task.spawn(4));
        for seed in 0..50 {
            let w = task.spawn(seed);
            for (i, c) in w.cubes.iter().enumerate() {
                assert!(c.pos.x.abs() <= WORKSPACE && c.pos.y.abs() <= WORKSPACE);
                assert!((c.pos.z - c.size / 2.0).abs() < 1e-12);
                for d in &w.cubes[i + 1..] {
                    assert!((c.pos.xy() - d.pos.xy()).norm() > 0.1);
                }
            }
            assert!(!task.success(&w));
        }
    }

    #[test]
    fn names_parse_back() {
        for k in [TaskKind::Lift, TaskKind::Stack, TaskKind::StackThree] {
            assert_eq!(k.to_string().parse::<TaskKind>().unwrap(), k);
        }
        assert!("stak".parse::<TaskKind>().unwrap_err().to_string().contains("stak"));
        assert_eq!("d1".parse::<Level>().unwrap(), Level::D1);
    }
}
