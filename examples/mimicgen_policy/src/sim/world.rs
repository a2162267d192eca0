//! The tabletop world: a table plane z = 0, a parallel-jaw gripper and cubes, stepped
//! kinematically at a fixed control rate.
//!
//! The gripper has a full SE(3) pose `R = R_z(yaw) R_x(pi)`: its z (approach) axis points down
//! into the table, its x axis is the finger (closing) axis. The simulator follows the target's
//! position and yaw (the yaw of the target's x axis) and keeps the approach axis vertical.
//! Positions are the tool centre point (TCP, between the fingertips), in metres.
//!
//! Everything the step computes is expressed relative to the gripper or to a cube, so the
//! dynamics commute with any planar rigid transform of the whole world
//! ([`World::transform_planar`]): the symmetry the paper's policies exploit.

use std::f64::consts::{FRAC_PI_2, PI};

use equi_core::se3::Pose;
use nalgebra::{UnitQuaternion, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// Maximum opening of the fingers (m).
pub const MAX_WIDTH: f64 = 0.08;
/// Finger length from the TCP up to the palm (m).
pub const FINGER_LENGTH: f64 = 0.045;
/// Finger pad thickness along the closing axis (m).
pub const FINGER_THICKNESS: f64 = 0.012;
/// Finger pad depth along the gripper y axis (m).
pub const FINGER_DEPTH: f64 = 0.02;

/// Wraps an angle to `(-pi, pi]`.
pub fn wrap_angle(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w <= -PI {
        w + 2.0 * PI
    } else {
        w
    }
}

/// The angle in `{a + k pi/2}` closest to zero: how far a cube of yaw `a` is from being aligned.
pub fn wrap_quarter(a: f64) -> f64 {
    let q = FRAC_PI_2;
    a - (a / q).round() * q
}

/// Rotates a planar vector by `theta`.
pub fn rot2(theta: f64, v: Vector2<f64>) -> Vector2<f64> {
    let (s, c) = theta.sin_cos();
    Vector2::new(c * v.x - s * v.y, s * v.x + c * v.y)
}

/// A cube resting on the table, on another cube, or held.
#[derive(Clone, Debug, PartialEq)]
pub struct Cube {
    /// Centre in the world frame.
    pub pos: Vector3<f64>,
    /// Rotation about the world z axis.
    pub yaw: f64,
    /// Edge length (m).
    pub size: f64,
    /// RGB colour.
    pub color: [u8; 3],
}

impl Cube {
    /// Height of the top face.
    pub fn top(&self) -> f64 {
        self.pos.z + self.size / 2.0
    }

    /// Whether the planar point `p` lies over this cube's footprint grown by `margin`.
    pub fn covers(&self, p: Vector2<f64>, margin: f64) -> bool {
        let l = rot2(-self.yaw, p - self.pos.xy());
        let h = self.size / 2.0 + margin;
        l.x.abs() <= h && l.y.abs() <= h
    }
}

/// The gripper: TCP position, yaw of the finger axis, opening width.
#[derive(Clone, Debug, PartialEq)]
pub struct Gripper {
    /// Tool centre point in the world frame.
    pub pos: Vector3<f64>,
    /// Yaw of the finger (x) axis about the world z axis.
    pub yaw: f64,
    /// Distance between the finger pads, `0..=MAX_WIDTH`.
    pub width: f64,
}

impl Gripper {
    /// The SE(3) pose `[R_z(yaw) R_x(pi) | pos]`.
    pub fn pose(&self) -> Pose {
        gripper_pose(self.pos, self.yaw)
    }

    /// A world point in the gripper's planar frame (x: finger axis, y: the world-up image axis).
    fn local_xy(&self, p: Vector2<f64>) -> Vector2<f64> {
        rot2(-self.yaw, p - self.pos.xy())
    }

    /// Whether `cube`'s centre lies between the fingers at their current opening (within the
    /// pads' depth): the palm stops on such a cube, and a closing on it is a grasp attempt.
    fn between_fingers(&self, cube: &Cube) -> bool {
        let l = self.local_xy(cube.pos.xy());
        l.x.abs() < self.width / 2.0 && l.y.abs() < cube.size / 2.0 + FINGER_DEPTH / 2.0
    }
}

/// The gripper pose for a TCP position and yaw: approach axis straight down.
pub fn gripper_pose(pos: Vector3<f64>, yaw: f64) -> Pose {
    let r = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI);
    Pose::new(pos, r)
}

/// The yaw the simulator follows for a target orientation: that of its x (finger) axis.
pub fn yaw_of(pose: &Pose) -> f64 {
    let x = pose.iso.rotation * Vector3::x();
    x.y.atan2(x.x)
}

/// The frame of the table texture (origin and yaw in the world).
#[derive(Clone, Debug, PartialEq)]
pub struct TableFrame {
    /// Origin of the texture frame.
    pub origin: Vector2<f64>,
    /// Yaw of the texture frame.
    pub yaw: f64,
}

/// A cube held rigidly between the fingers: its index, its centre in the gripper's planar
/// frame plus height below the TCP, and its yaw relative to the gripper.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grasp {
    /// Index into [`World::cubes`].
    pub cube: usize,
    /// Centre offset `(x, y)` in the gripper's planar frame.
    pub offset: Vector2<f64>,
    /// TCP height minus cube centre height.
    pub drop: f64,
    /// Cube yaw minus gripper yaw.
    pub yaw: f64,
}

/// A closing of the fingers past a cube between them that did not hold it: which of the grasp
/// tests failed (one or more).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct GraspMiss {
    /// The cube's centre was more than the tolerance from the pads' centre.
    pub off_centre: bool,
    /// The finger axis was more than the tolerance from the cube's faces.
    pub misaligned: bool,
    /// The TCP was below the cube's bottom or at or above its top.
    pub wrong_height: bool,
}

/// A closing of the fingers past a cube between them: where the cube was in the gripper frame,
/// how far the TCP had just moved, and whether it held the cube.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Closing {
    /// The cube's centre in the gripper frame before the fingers centre it (m):
    /// `[along the finger axis, across it]`.
    pub offset: [f64; 2],
    /// Planar TCP displacement in the step of the closing (m).
    pub moved: f64,
    /// The grasp tests it failed; `None` when it holds the cube.
    pub miss: Option<GraspMiss>,
}

/// Speed limits and tolerances of the controller and the grasp test.
#[derive(Clone, Debug, PartialEq)]
pub struct Dynamics {
    /// Largest TCP displacement per step (m), as robosuite's OSC output limit.
    pub max_translation: f64,
    /// Largest yaw change per step (rad).
    pub max_rotation: f64,
    /// Finger speed (m per step).
    pub finger_speed: f64,
    /// Largest offset of the cube centre from the fingers' midpoint (m), along either axis.
    pub grasp_center_tolerance: f64,
    /// Largest misalignment of the finger axis with a cube face, modulo 90 degrees (rad).
    pub grasp_yaw_tolerance: f64,
}

impl Default for Dynamics {
    fn default() -> Self {
        Self {
            max_translation: 0.05,
            max_rotation: 0.5,
            finger_speed: 0.02,
            grasp_center_tolerance: 0.015,
            grasp_yaw_tolerance: 20f64.to_radians(),
        }
    }
}

/// The whole simulated state.
#[derive(Clone, Debug, PartialEq)]
pub struct World {
    /// The gripper.
    pub gripper: Gripper,
    /// The cubes (index 0 red, 1 green, 2 blue in the built-in tasks).
    pub cubes: Vec<Cube>,
    /// The cube held, if any.
    pub grasp: Option<Grasp>,
    /// The table texture frame.
    pub table: TableFrame,
    /// Controller limits.
    pub dynamics: Dynamics,
}

impl World {
    /// Applies the planar rigid transform `x -> R_z(theta) x + t` to everything in the world
    /// (cubes, gripper, table texture frame).
    pub fn transform_planar(&mut self, theta: f64, t: Vector2<f64>) {
        let map = |p: Vector3<f64>| {
            let q = rot2(theta, p.xy()) + t;
            Vector3::new(q.x, q.y, p.z)
        };
        self.gripper.pos = map(self.gripper.pos);
        self.gripper.yaw = wrap_angle(self.gripper.yaw + theta);
        for c in &mut self.cubes {
            c.pos = map(c.pos);
            c.yaw = wrap_angle(c.yaw + theta);
        }
        self.table.origin = rot2(theta, self.table.origin) + t;
        self.table.yaw = wrap_angle(self.table.yaw + theta);
    }

    /// Index of the held cube.
    pub fn held(&self) -> Option<usize> {
        self.grasp.map(|g| g.cube)
    }

    /// Whether cube `top` rests on cube `base` (not held, centre over its footprint, bottom
    /// touching its top).
    pub fn rests_on(&self, top: usize, base: usize) -> bool {
        let (t, b) = (&self.cubes[top], &self.cubes[base]);
        self.held() != Some(top)
            && b.covers(t.pos.xy(), 0.0)
            && (t.pos.z - t.size / 2.0 - b.top()).abs() < 1e-6
    }

    /// One control step towards the absolute `target` pose with gripper command `grip`
    /// (> 0 closes, <= 0 opens, as robosuite's -1/1); returns the closing on a cube between the
    /// fingers, if the fingers passed one's width in this step.
    pub fn step(&mut self, target: &Pose, grip: f64) -> Option<Closing> {
        let d = self.dynamics.clone();
        let goal = target.iso.translation.vector;
        let mut delta = goal - self.gripper.pos;
        let n = delta.norm();
        if n > d.max_translation {
            delta *= d.max_translation / n;
        }
        let dyaw =
            wrap_angle(yaw_of(target) - self.gripper.yaw).clamp(-d.max_rotation, d.max_rotation);
        let mut pos = self.gripper.pos + delta;
        let yaw = wrap_angle(self.gripper.yaw + dyaw);
        pos.z = pos.z.max(self.floor(pos, yaw));
        let moved = (pos - self.gripper.pos).xy().norm();
        self.gripper.pos = pos;
        self.gripper.yaw = yaw;
        let closing = self.actuate_fingers(grip, moved);
        if let Some(g) = self.grasp {
            self.carry(g);
        }
        closing
    }

    /// The lowest TCP height allowed at planar position `pos` and `yaw`: fingers stop on the
    /// table and on cube tops under them (when coming from above), the palm stops on cubes between the fingers, a held
    /// cube stops on the table and on cubes under it.
    fn floor(&self, pos: Vector3<f64>, yaw: f64) -> f64 {
        let probe = Gripper { pos, yaw, width: self.gripper.width };
        let mut floor: f64 = 0.0;
        let finger_x = probe.width / 2.0 + FINGER_THICKNESS / 2.0;
        let fingers = [-finger_x, finger_x].map(|x| pos.xy() + rot2(yaw, Vector2::new(x, 0.0)));
        let margin = FINGER_DEPTH / 2.0;
        for (i, c) in self.cubes.iter().enumerate() {
            if Some(i) == self.held() {
                continue;
            }
            // A finger lands on a cube top only from above; fingers already beside a cube
            // (closing around it) are not lifted onto it.
            let above = self.gripper.pos.z >= c.top() - 1e-9;
            if above && fingers.iter().any(|f| c.covers(*f, margin)) {
                floor = floor.max(c.top());
            }
            if probe.between_fingers(c) {
                floor = floor.max(c.top() - FINGER_LENGTH);
            }
            if let Some(g) = self.grasp {
                let held = &self.cubes[g.cube];
                let centre = pos.xy() + rot2(yaw, g.offset);
                if c.covers(centre, held.size / 2.0) {
                    floor = floor.max(c.top() + held.size / 2.0 + g.drop);
                }
            }
        }
        if let Some(g) = self.grasp {
            floor = floor.max(self.cubes[g.cube].size / 2.0 + g.drop);
        }
        floor
    }

    fn actuate_fingers(&mut self, grip: f64, moved: f64) -> Option<Closing> {
        let speed = self.dynamics.finger_speed;
        if grip <= 0.0 {
            if let Some(g) = self.grasp.take() {
                self.release(g.cube);
            }
            self.gripper.width = (self.gripper.width + speed).min(MAX_WIDTH);
            return None;
        }
        if self.grasp.is_some() {
            return None;
        }
        let old = self.gripper.width;
        let new = (old - speed).max(0.0);
        let mut missed = None;
        for i in 0..self.cubes.len() {
            let s = self.cubes[i].size;
            if old >= s && new <= s {
                let l = self.gripper.local_xy(self.cubes[i].pos.xy());
                let closing = |miss| Closing { offset: [l.x, l.y], moved, miss };
                match self.grasp_of(i) {
                    Ok(g) => {
                        self.gripper.width = s;
                        self.grasp = Some(g);
                        self.carry(g);
                        return Some(closing(None));
                    }
                    Err(m) if self.gripper.between_fingers(&self.cubes[i]) => {
                        missed = Some(closing(Some(m)))
                    }
                    Err(_) => {}
                }
            }
        }
        self.gripper.width = new;
        missed
    }

    /// The grasp of cube `i` if the closing fingers hold it: centre between the pads, a face
    /// aligned with the pads, the TCP from the cube's bottom (fingertips on the table) up to
    /// below its top. The fingers centre and square the cube (its offset along the finger axis
    /// and its misalignment become zero). Otherwise, which of these tests failed.
    fn grasp_of(&self, i: usize) -> Result<Grasp, GraspMiss> {
        let (c, gr, d) = (&self.cubes[i], &self.gripper, &self.dynamics);
        let l = gr.local_xy(c.pos.xy());
        let drop = gr.pos.z - c.pos.z;
        let misalignment = wrap_quarter(c.yaw - gr.yaw);
        let miss = GraspMiss {
            off_centre: l.x.abs() > d.grasp_center_tolerance
                || l.y.abs() > d.grasp_center_tolerance,
            misaligned: misalignment.abs() > d.grasp_yaw_tolerance,
            wrong_height: drop < -c.size / 2.0 - 1e-9 || drop >= c.size / 2.0,
        };
        if miss != GraspMiss::default() {
            return Err(miss);
        }
        Ok(Grasp {
            cube: i,
            offset: Vector2::new(0.0, l.y),
            drop,
            yaw: wrap_angle(c.yaw - gr.yaw - misalignment),
        })
    }

    fn carry(&mut self, g: Grasp) {
        let gr = &self.gripper;
        let xy = gr.pos.xy() + rot2(gr.yaw, g.offset);
        let c = &mut self.cubes[g.cube];
        c.pos = Vector3::new(xy.x, xy.y, gr.pos.z - g.drop);
        c.yaw = wrap_angle(gr.yaw + g.yaw);
    }

    /// Drops a released cube onto the highest support under its centre (table or a cube top).
    fn release(&mut self, i: usize) {
        let centre = self.cubes[i].pos.xy();
        let support = self
            .cubes
            .iter()
            .enumerate()
            .filter(|&(j, c)| j != i && c.covers(centre, 0.0) && c.top() <= self.cubes[i].pos.z)
            .map(|(_, c)| c.top())
            .fold(0.0, f64::max);
        let c = &mut self.cubes[i];
        c.pos.z = support + c.size / 2.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn world() -> World {
        World {
            gripper: Gripper { pos: Vector3::new(0.0, 0.0, 0.2), yaw: 0.0, width: MAX_WIDTH },
            cubes: vec![Cube {
                pos: Vector3::new(0.0, 0.0, 0.025),
                yaw: 0.1,
                size: 0.05,
                color: [200, 30, 30],
            }],
            grasp: None,
            table: TableFrame { origin: Vector2::zeros(), yaw: 0.0 },
            dynamics: Dynamics::default(),
        }
    }

    #[test]
    fn speed_limits_bound_each_step() {
        let mut w = world();
        w.cubes.clear();
        w.step(&gripper_pose(Vector3::new(1.0, 0.0, 0.2), 2.0), -1.0);
        assert!((w.gripper.pos.x - 0.05).abs() < 1e-12);
        assert!((w.gripper.yaw - 0.5).abs() < 1e-12);
    }

    #[test]
    fn fingers_stop_on_the_table_and_on_a_cube_top() {
        let mut w = world();
        for _ in 0..10 {
            w.step(&gripper_pose(Vector3::new(0.0, 0.0, -0.5), 0.0), -1.0);
        }
        // The cube sits between the open fingers: the palm stops on its top.
        assert!((w.gripper.pos.z - (0.05 - FINGER_LENGTH)).abs() < 1e-12);
        w.cubes[0].pos.x = 0.04;
        w.gripper.pos.z = 0.2;
        for _ in 0..10 {
            w.step(&gripper_pose(Vector3::new(0.0, 0.0, -0.5), 0.0), -1.0);
        }
        assert!((w.gripper.pos.z - 0.05).abs() < 1e-12, "a finger lands on the cube");
        w.cubes.clear();
        w.step(&gripper_pose(Vector3::new(0.0, 0.0, -0.5), 0.0), -1.0);
        assert!(w.gripper.pos.z.abs() < 1e-12, "the table stops the fingers");
    }

    #[test]
    fn grasp_carry_and_release_onto_the_table() {
        let mut w = world();
        // Closing while moving 1 cm along the finger axis, to 4 mm past the cube's centre.
        w.gripper.pos = Vector3::new(-0.006, 0.0, 0.025);
        w.gripper.width = 0.06;
        let c = w.step(&gripper_pose(Vector3::new(0.004, 0.0, 0.025), 0.0), 1.0).unwrap();
        assert_eq!(c.miss, None);
        assert!((c.offset[0] + 0.004).abs() < 1e-12 && c.offset[1].abs() < 1e-12, "{c:?}");
        assert!((c.moved - 0.01).abs() < 1e-12, "{c:?}");
        for _ in 0..2 {
            assert_eq!(w.step(&gripper_pose(Vector3::new(0.0, 0.0, 0.025), 0.0), 1.0), None);
        }
        assert_eq!(w.held(), Some(0));
        assert!((w.gripper.width - 0.05).abs() < 1e-12);
        assert!(w.cubes[0].yaw.abs() < 1e-12, "the fingers square the cube");
        for _ in 0..6 {
            w.step(&gripper_pose(Vector3::new(0.1, 0.0, 0.2), 0.3), 1.0);
        }
        assert!((w.cubes[0].pos - Vector3::new(0.1, 0.0, 0.2 - 0.0)).norm() < 1e-12);
        w.step(&gripper_pose(Vector3::new(0.1, 0.0, 0.2), 0.3), -1.0);
        assert_eq!(w.held(), None);
        assert!((w.cubes[0].pos.z - 0.025).abs() < 1e-12);
    }

    #[test]
    fn a_small_cube_is_grasped_with_the_fingertips_on_the_table() {
        let mut w = world();
        w.cubes[0].size = 0.04;
        w.cubes[0].pos.z = 0.02;
        for _ in 0..10 {
            w.step(&gripper_pose(Vector3::new(0.0, 0.0, -0.5), 0.0), -1.0);
        }
        assert!(w.gripper.pos.z.abs() < 1e-12, "the palm clears a 4 cm cube");
        for _ in 0..4 {
            w.step(&gripper_pose(Vector3::new(0.0, 0.0, 0.0), 0.0), 1.0);
        }
        assert_eq!(w.held(), Some(0));
        w.cubes[0].size = 0.05;
        w.grasp = None;
        w.gripper.width = MAX_WIDTH;
        w.gripper.pos.z = 0.05;
        for _ in 0..4 {
            w.step(&gripper_pose(Vector3::new(0.0, 0.0, 0.05), 0.0), 1.0);
        }
        assert_eq!(w.held(), None, "a TCP level with the top holds nothing");
    }

    #[test]
    fn misaligned_or_off_centre_cubes_are_not_grasped_and_say_why() {
        let miss = |off_centre, misaligned, wrong_height| GraspMiss {
            off_centre,
            misaligned,
            wrong_height,
        };
        for (yaw, x, z, why) in [
            (0.6, 0.0, 0.025, miss(false, true, false)),
            (0.0, 0.02, 0.025, miss(true, false, false)),
            (0.6, 0.02, 0.06, miss(true, true, true)),
        ] {
            let mut w = world();
            w.cubes[0].yaw = yaw;
            w.cubes[0].pos.x = x;
            w.gripper.pos.z = z;
            let closings: Vec<Closing> = (0..5)
                .filter_map(|_| w.step(&gripper_pose(Vector3::new(0.0, 0.0, z), 0.0), 1.0))
                .collect();
            assert_eq!(w.held(), None, "yaw {yaw}, x {x}");
            assert_eq!(w.gripper.width, 0.0);
            let want = Closing { offset: [x, 0.0], moved: 0.0, miss: Some(why) };
            assert_eq!(closings, [want], "yaw {yaw}, x {x}, z {z}");
        }
        // A closing with no cube between the fingers is no attempt.
        let mut w = world();
        w.cubes[0].pos.x = 0.1;
        w.gripper.pos.z = 0.025;
        assert!((0..5)
            .all(|_| w.step(&gripper_pose(Vector3::new(0.0, 0.0, 0.025), 0.0), 1.0).is_none()));
    }

    #[test]
    fn angles_wrap() {
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
        assert!((wrap_quarter(1.7) - (1.7 - FRAC_PI_2)).abs() < 1e-12);
    }
}
