//! The simulator's symmetries (the paper's Proposition 1 and the in-hand rotation).
//!
//! 1. A planar rigid transform of the whole world (cubes, gripper, table texture frame) leaves
//!    the eye-in-hand image unchanged pixel for pixel, and the expert's relative actions
//!    `T_gripper^-1 T_target` unchanged to 1e-9, over whole episodes.
//! 2. Rotating the world by +90 degrees about the gripper's approach axis (counter-clockwise
//!    seen from above), with the gripper kept fixed, rotates the eye-in-hand image by 90
//!    degrees counter-clockwise: `new[r][c] = old[c][n - 1 - r]` (a pixel permutation; the
//!    fingers, which stay on the image's left and right edges, are excluded). The expert's
//!    relative positions rotate by -90 degrees about the gripper's z axis (it points down, so a
//!    counter-clockwise turn seen from above is a negative one about it). Its relative
//!    orientations agree modulo a quarter turn about that axis: a cube looks the same after a
//!    quarter turn, and the expert grasps with the face pair closest to its current yaw. The
//!    trajectories are compared up to the first grasp: closing centres the cube along the
//!    finger axis, which stays put while the world turns.

use std::f64::consts::FRAC_PI_2;

use equi_core::se3::Pose;
use mimicgen_policy::expert::Expert;
use mimicgen_policy::render::scene::{finger_band, finger_rows};
use mimicgen_policy::render::{eye_in_hand_pose, render, CameraConfig, Overlay, Scratch};
use mimicgen_policy::sim::{Env, EnvConfig, Level, Task, TaskKind, World};
use nalgebra::{Vector2, Vector3};

const RES: usize = 48;

fn config(kind: TaskKind) -> EnvConfig {
    EnvConfig::new(Task { kind, level: Level::D1 }, RES)
}

fn relative(env: &Env, target: &Pose) -> Pose {
    env.world.gripper.pose().inverse() * *target
}

fn in_hand(env: &mut Env) -> Vec<u8> {
    env.observe().in_hand
}

/// Runs the expert (`perturbed` as in the demos, or not) in `a` and in `b` side by side, calling
/// `check` with both envs and both recorded actions before every step while it returns true; a
/// full run must end the same way in both.
/// Returns the number of steps checked.
fn run_pair(
    kind: TaskKind,
    seed: u64,
    perturbed: bool,
    mut a: Env,
    mut b: Env,
    mut check: impl FnMut(usize, &mut Env, &mut Env, &Pose, &Pose) -> bool,
) -> usize {
    let task = Task { kind, level: Level::D1 };
    let expert = |world| {
        let e = Expert::new(&task, world, seed);
        if perturbed {
            e.perturbed(seed)
        } else {
            e
        }
    };
    let (mut ea, mut eb) = (expert(&a.world), expert(&b.world));
    let mut t = 0;
    while !a.done() {
        assert!(!b.done(), "seed {seed}: the transformed episode ended first at step {t}");
        let (ta, ga) = ea.act(&a.world);
        let (tb, gb) = eb.act(&b.world);
        assert_eq!(ga, gb, "seed {seed} step {t}: gripper commands differ");
        if !check(t, &mut a, &mut b, &ta, &tb) {
            return t;
        }
        a.step(&ea.executed(), ga);
        b.step(&eb.executed(), gb);
        t += 1;
    }
    assert!(b.done(), "seed {seed}: the original episode ended first at step {t}");
    assert_eq!(a.success, b.success, "seed {seed}: outcomes differ");
    t
}

fn max_abs(m: nalgebra::Matrix4<f64>) -> f64 {
    m.iter().fold(0.0f64, |acc, v| acc.max(v.abs()))
}

#[test]
fn planar_transforms_leave_the_eye_in_hand_view_and_relative_actions_unchanged() {
    let transforms = [
        (0.7, Vector2::new(0.05, -0.03)),
        (-2.9, Vector2::new(-0.1, 0.2)),
        (3.1, Vector2::zeros()),
    ];
    for (i, kind) in [TaskKind::Lift, TaskKind::Stack, TaskKind::StackThree].into_iter().enumerate()
    {
        for (j, &(theta, t)) in transforms.iter().enumerate() {
            let seed = (10 * i + j) as u64;
            let a = Env::new(config(kind), seed);
            let mut b = a.clone();
            b.world.transform_planar(theta, t);
            let mut worst = 0.0f64;
            let steps = run_pair(kind, seed, true, a, b, |step, a, b, ta, tb| {
                let (ia, ib) = (in_hand(a), in_hand(b));
                let differ = ia.iter().zip(&ib).filter(|(x, y)| x != y).count();
                assert_eq!(
                    differ, 0,
                    "{kind:?} seed {seed} step {step}: {differ} pixel values differ"
                );
                let d = max_abs(relative(a, ta).matrix4() - relative(b, tb).matrix4());
                worst = worst.max(d);
                assert!(
                    d < 1e-9,
                    "{kind:?} seed {seed} step {step}: relative actions differ by {d:e}"
                );
                true
            });
            assert!(steps > 12, "{kind:?} seed {seed}: only {steps} steps");
            assert!(worst < 1e-9);
        }
    }
}

#[test]
fn the_negative_control_a_world_fixed_view_changes_under_planar_transforms() {
    // Absolute actions and the external camera are not invariant: the test above can fail.
    let mut a = Env::new(config(TaskKind::Stack), 3);
    let mut b = a.clone();
    b.world.transform_planar(0.7, Vector2::new(0.05, -0.03));
    let (oa, ob) = (a.observe(), b.observe());
    assert_eq!(oa.in_hand, ob.in_hand);
    let differ =
        oa.external.unwrap().iter().zip(ob.external.unwrap()).filter(|(x, y)| *x != y).count();
    assert!(differ > 100, "only {differ} external pixel values differ");
    assert!((oa.eef_pos[0] - ob.eef_pos[0]).abs() > 1e-3);
}

/// The world turned by +90 degrees about the gripper's vertical axis, the gripper kept fixed.
fn turn_about_gripper(world: &World) -> World {
    let mut w = world.clone();
    let (g, yaw) = (w.gripper.pos.xy(), w.gripper.yaw);
    let rotated = Vector2::new(-g.y, g.x);
    w.transform_planar(FRAC_PI_2, g - rotated);
    w.gripper.pos = Vector3::new(g.x, g.y, world.gripper.pos.z);
    w.gripper.yaw = yaw;
    w
}

fn rotated_ccw(img: &[u8], n: usize) -> Vec<u8> {
    let mut out = vec![0; img.len()];
    for r in 0..n {
        for c in 0..n {
            let (src, dst) = (3 * (c * n + (n - 1 - r)), 3 * (r * n + c));
            out[dst..dst + 3].copy_from_slice(&img[src..src + 3]);
        }
    }
    out
}

fn view(world: &World, overlay: Overlay, samples: usize) -> Vec<u8> {
    let cam = CameraConfig { samples, ..CameraConfig::new(RES, 130.0) };
    let mut rgb = vec![0; RES * RES * 3];
    render(world, &eye_in_hand_pose(world), &cam, overlay, &mut rgb, &mut Scratch::default());
    rgb
}

fn in_finger_band(r: usize, c: usize, band: usize) -> bool {
    finger_rows(RES).contains(&r) && (c < band || c >= RES - band)
}

/// Checks that turning `world` about the gripper axis rotates its eye-in-hand view (`samples`
/// rays per pixel side) by a quarter turn; returns whether the view changed.
fn check_quarter_turn(world: &World, what: &str, samples: usize) -> bool {
    let turned = turn_about_gripper(world);
    let (old, new) = (view(world, Overlay::None, samples), view(&turned, Overlay::None, samples));
    assert_eq!(new, rotated_ccw(&old, RES), "{what} samples {samples}: not a quarter turn");
    // With the fingers: equal outside the bands (where they sit before and after).
    let (old_f, new_f) =
        (view(world, Overlay::Fingers, samples), view(&turned, Overlay::Fingers, samples));
    let band = finger_band(RES, world.gripper.width);
    let expect = rotated_ccw(&old_f, RES);
    for r in 0..RES {
        for c in 0..RES {
            let i = 3 * (r * RES + c);
            let excluded = in_finger_band(r, c, band) || in_finger_band(c, RES - 1 - r, band);
            if !excluded {
                assert_eq!(
                    new_f[i..i + 3],
                    expect[i..i + 3],
                    "{what} samples {samples} ({r}, {c})"
                );
            }
        }
    }
    new != old
}

#[test]
fn turning_the_world_about_the_gripper_axis_rotates_the_image_by_90_degrees() {
    for seed in 0..6u64 {
        // States along an expert episode: the start, mid-approach, and holding a cube.
        let kind = TaskKind::Stack;
        let mut env = Env::new(config(kind), seed);
        let mut expert = Expert::new(&env.config.task, &env.world, seed);
        let mut checked = 0;
        let mut saw_image_change = false;
        while !env.done() {
            if env.steps.is_multiple_of(5) {
                // One ray per pixel, and 4 x 4: a supersampled pixel is the mean over a sub-pixel
                // grid symmetric about the optical axis, so the turn still permutes pixels.
                let what = format!("seed {seed} step {}", env.steps);
                for samples in [1, 4] {
                    saw_image_change |= check_quarter_turn(&env.world, &what, samples);
                }
                checked += 1;
            }
            let (target, grip) = expert.act(&env.world);
            env.step(&target, grip);
        }
        assert!(checked >= 5 && saw_image_change, "seed {seed}: {checked} states checked");
    }
}

#[test]
fn turning_the_world_about_the_gripper_axis_rotates_the_relative_trajectory() {
    // About the gripper z axis (pointing down) a +90 degree world turn is -90 degrees.
    let about_z = |angle: f64| {
        Pose::new(
            Vector3::zeros(),
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), angle),
        )
    };
    let turn = about_z(-FRAC_PI_2);
    for kind in [TaskKind::Lift, TaskKind::Stack, TaskKind::StackThree] {
        for seed in 0..4u64 {
            let a = Env::new(config(kind), seed);
            let mut b = a.clone();
            b.world = turn_about_gripper(&a.world);
            // Unperturbed: the turn is no symmetry of the fingers, which a fumbled descent
            // can land on the cube in one world and not in the other.
            let steps = run_pair(kind, seed, false, a, b, |step, a, b, ta, tb| {
                if a.world.grasp.is_some() || b.world.grasp.is_some() {
                    // Closing centres the cube along the finger axis, which the turn does not
                    // carry along: the comparison stops at the first grasp.
                    return false;
                }
                let (ra, rb) = (relative(a, ta), relative(b, tb));
                let expect = turn * ra * turn.inverse();
                let (p, q) = (expect.position(), rb.position());
                let dp = (0..3).map(|k| (p[k] - q[k]).abs()).fold(0.0, f64::max);
                assert!(dp < 1e-9, "{kind:?} seed {seed} step {step}: positions differ by {dp:e}");
                // Orientations: equal up to a quarter turn about z.
                let best = (0..4)
                    .map(|k| {
                        let r = expect.rotation()
                            * nalgebra::UnitQuaternion::from_axis_angle(
                                &Vector3::z_axis(),
                                k as f64 * FRAC_PI_2,
                            );
                        r.angle_to(&rb.rotation())
                    })
                    .fold(f64::INFINITY, f64::min);
                assert!(
                    best < 1e-9,
                    "{kind:?} seed {seed} step {step}: orientations differ by {best:e} rad"
                );
                true
            });
            assert!(steps > 10, "{kind:?} seed {seed}: only {steps} steps before the grasp");
        }
    }
}

#[test]
fn rotation_augmentation_at_a_quarter_turn_is_the_world_turned_about_the_gripper() {
    use burn::tensor::{Device, Tensor, TensorData};
    use diffusion::policy::ObservationBatch;
    use mimicgen_policy::dataset::augment::rotate_windows;
    use mimicgen_policy::dataset::sampler::push_chw;

    let device = Device::default();
    let planes = |img: &[u8]| {
        let mut v = Vec::with_capacity(img.len());
        push_chw(&mut v, img);
        Tensor::<5>::from_data(TensorData::new(v, [1, 1, 3, RES, RES]), &device)
    };
    let action = |p: &Pose| {
        let v: Vec<f32> = p.action10(1.0).iter().map(|&x| x as f32).collect();
        Tensor::<3>::from_data(TensorData::new(v, [1, 1, 10]), &device)
    };
    for seed in 0..3u64 {
        let kind = TaskKind::Stack;
        let a = Env::new(config(kind), seed);
        let mut b = a.clone();
        b.world = turn_about_gripper(&a.world);
        let mut checked = 0;
        run_pair(kind, seed, false, a, b, |step, a, b, ta, tb| {
            if a.world.grasp.is_some() || b.world.grasp.is_some() {
                return false;
            }
            if !step.is_multiple_of(4) {
                return true;
            }
            let obs = ObservationBatch {
                images: planes(&in_hand(a)),
                proprio: Tensor::zeros([1, 1, 12], &device),
            };
            let (obs, act) = rotate_windows(obs, action(&relative(a, ta)), &[FRAC_PI_2]).unwrap();
            // The image: the turned world's view, outside the finger bands (before and after).
            let got: Vec<f32> = obs.images.into_data().try_to_vec().unwrap();
            let want: Vec<f32> = planes(&in_hand(b)).into_data().try_to_vec().unwrap();
            let band = finger_band(RES, a.world.gripper.width);
            for (i, (x, y)) in got.iter().zip(&want).enumerate() {
                let (r, c) = ((i / RES) % RES, i % RES);
                let excluded = in_finger_band(r, c, band) || in_finger_band(c, RES - 1 - r, band);
                assert!(
                    excluded || (x - y).abs() < 1e-4,
                    "seed {seed} step {step} value {i}: {x} against the turned world's {y}"
                );
            }
            // The relative position: the turned world's expert's.
            let got: Vec<f32> = act.into_data().try_to_vec().unwrap();
            let want = relative(b, tb).position();
            for k in 0..3 {
                assert!(
                    (got[k] as f64 - want[k]).abs() < 1e-5,
                    "seed {seed} step {step}: position {:?} against {want:?}",
                    &got[..3]
                );
            }
            checked += 1;
            true
        });
        assert!(checked >= 3, "seed {seed}: {checked} states before the grasp");
    }
}
