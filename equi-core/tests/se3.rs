//! SE(3) poses and action / proprioception representations: round trips, the paper's
//! Propositions 1 and 2, invariance of gripper-relative proprioception, and bad input.

use std::f64::consts::PI;

use equi_core::se3::{
    rotate_action10_about_z, rotate_relative_trajectory, rotation_about_z, ActionRepresentation,
    Pose, ProprioRepresentation,
};
use equi_core::EquiError;
use proptest::prelude::*;

const TOL: f64 = 1e-9;

fn close(a: &Pose, b: &Pose) -> f64 {
    (a.matrix4() - b.matrix4()).amax()
}

/// Rotation angles with extra weight at the hard places: 0, tiny, within 1e-6 of pi.
fn angle() -> impl Strategy<Value = f64> {
    prop_oneof![0.0..PI, Just(0.0), 1e-12..1e-6f64, (1e-12..1e-6f64).prop_map(|d| PI - d),]
}

fn pose() -> impl Strategy<Value = Pose> {
    (prop::array::uniform3(-2.0..2.0f64), prop::array::uniform3(-1.0..1.0f64), angle()).prop_map(
        |(p, axis, theta)| {
            let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt().max(1e-3);
            let aa = [axis[0] / n * theta, axis[1] / n * theta, (axis[2].abs() + 1e-3) / n * theta];
            Pose::from_pos_axis_angle(p, aa).unwrap()
        },
    )
}

fn reps() -> [ActionRepresentation; 3] {
    [ActionRepresentation::Absolute, ActionRepresentation::Relative, ActionRepresentation::Delta]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn conversions_round_trip(x in pose()) {
        let p = x.position();
        prop_assert!(close(&Pose::from_pos_quat_xyzw(p, x.quat_xyzw()).unwrap(), &x) < TOL);
        prop_assert!(close(&Pose::from_pos_quat_wxyz(p, x.quat_wxyz()).unwrap(), &x) < TOL);
        prop_assert!(close(&Pose::from_pos_matrix(p, &x.matrix3()).unwrap(), &x) < TOL);
        prop_assert!(close(&Pose::from_pos_rot6d(p, x.rot6d()).unwrap(), &x) < TOL);
        prop_assert!(close(&Pose::from_pos_axis_angle(p, x.axis_angle()).unwrap(), &x) < TOL);
        prop_assert!(close(&Pose::from_matrix4(&x.matrix4()).unwrap(), &x) < TOL);
        let (y, g) = Pose::from_action10(&x.action10(0.25)).unwrap();
        prop_assert!(close(&y, &x) < TOL && g == 0.25);
        let (y, g) = Pose::from_action7(&x.action7(-1.0)).unwrap();
        prop_assert!(close(&y, &x) < TOL && g == -1.0);
    }

    #[test]
    fn axis_angle_round_trips_as_a_vector(axis in prop::array::uniform3(-1.0..1.0f64), theta in angle()) {
        let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
        prop_assume!(n > 1e-3);
        let aa = [axis[0] / n * theta, axis[1] / n * theta, axis[2] / n * theta];
        let back = Pose::from_pos_axis_angle([0.0; 3], aa).unwrap().axis_angle();
        for k in 0..3 {
            prop_assert!((back[k] - aa[k]).abs() < TOL, "{:?} vs {:?}", back, aa);
        }
    }

    #[test]
    fn encode_then_decode_is_the_identity(t in pose(), targets in prop::collection::vec(pose(), 1..17)) {
        for rep in reps() {
            let enc = rep.encode(&t, &targets).unwrap();
            let dec = rep.decode(&t, &enc).unwrap();
            for (a, b) in dec.iter().zip(&targets) {
                prop_assert!(close(a, b) < TOL, "{:?}", rep);
            }
        }
    }

    /// Proposition 1: relative and delta actions are invariant to a global g in SE(3); absolute
    /// actions transform as g A_i.
    #[test]
    fn proposition_1_invariance(g in pose(), t in pose(), targets in prop::collection::vec(pose(), 1..17)) {
        let moved: Vec<Pose> = targets.iter().map(|a| g * *a).collect();
        for rep in [ActionRepresentation::Relative, ActionRepresentation::Delta] {
            let a = rep.encode(&t, &targets).unwrap();
            let b = rep.encode(&(g * t), &moved).unwrap();
            for (x, y) in a.iter().zip(&b) {
                prop_assert!(close(x, y) < TOL, "{:?}", rep);
            }
        }
        let abs = ActionRepresentation::Absolute.encode(&(g * t), &moved).unwrap();
        for (x, a) in abs.iter().zip(&targets) {
            prop_assert!(close(x, &(g * *a)) < TOL);
        }
    }

    /// Proposition 2: the same relative / delta prediction decoded at g T is g times its
    /// decoding at T.
    #[test]
    fn proposition_2_equivariant_decoding(g in pose(), t in pose(), pred in prop::collection::vec(pose(), 1..17)) {
        for rep in [ActionRepresentation::Relative, ActionRepresentation::Delta] {
            let at_t = rep.decode(&t, &pred).unwrap();
            let at_gt = rep.decode(&(g * t), &pred).unwrap();
            for (x, y) in at_t.iter().zip(&at_gt) {
                prop_assert!(close(&(g * *x), y) < TOL, "{:?}", rep);
            }
        }
    }

    #[test]
    fn gripper_relative_proprio_is_invariant_and_world_is_not(
        g in pose(), history in prop::collection::vec(pose(), 1..4), q in prop::collection::vec(0.0..0.04f64, 6)
    ) {
        let gripper = &q[..history.len() * 2];
        let moved: Vec<Pose> = history.iter().map(|p| g * *p).collect();
        let rel = ProprioRepresentation::GripperRelative;
        let a = rel.encode(&history, gripper, 2).unwrap();
        let b = rel.encode(&moved, gripper, 2).unwrap();
        prop_assert_eq!(a.len(), history.len() * 11);
        for (x, y) in a.iter().zip(&b) {
            prop_assert!((x - y).abs() < TOL);
        }
        // The last step is the identity: zero position, rot6d rows e1 and e2.
        let last = &a[a.len() - 11..];
        let expect = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        for (x, e) in last.iter().zip(expect) {
            prop_assert!((x - e).abs() < TOL);
        }
        let w = ProprioRepresentation::World;
        let (wa, wb) = (w.encode(&history, gripper, 2).unwrap(), w.encode(&moved, gripper, 2).unwrap());
        // World proprioception moves with g unless g barely moves the last pose.
        let (dt, dr) = history.last().unwrap().distance(&moved[moved.len() - 1]);
        let diff = wa.iter().zip(&wb).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
        if dt > 1e-2 || dr > 1e-2 {
            prop_assert!(diff > 1e-3, "world proprio did not change under g: {}", diff);
        }
    }

    #[test]
    fn batched_f32_matches_the_pose_level_and_round_trips(
        currents in prop::collection::vec(pose(), 1..5),
        targets in prop::collection::vec(pose(), 16 * 4),
    ) {
        let horizon = 4;
        let batch = currents.len();
        let abs: Vec<f32> = targets[..batch * horizon]
            .iter()
            .flat_map(|p| p.action10(0.5).map(|x| x as f32))
            .collect();
        for rep in reps() {
            let mut buf = abs.clone();
            rep.encode_batch(&currents, &mut buf, horizon).unwrap();
            for (b, t) in currents.iter().enumerate() {
                let enc = rep.encode(t, &targets[b * horizon..(b + 1) * horizon]).unwrap();
                for (s, e) in enc.iter().enumerate() {
                    let want = e.action10(0.5);
                    let got = &buf[(b * horizon + s) * 10..(b * horizon + s + 1) * 10];
                    for k in 0..10 {
                        prop_assert!((got[k] as f64 - want[k]).abs() < 1e-5, "{:?} [{}, {}]", rep, b, s);
                    }
                }
            }
            rep.decode_batch(&currents, &mut buf, horizon).unwrap();
            for (x, y) in buf.iter().zip(&abs) {
                prop_assert!((x - y).abs() < 2e-5, "{:?}", rep);
            }
        }
    }
}

#[test]
fn eye_in_hand_rotation_pairs_with_rotating_the_relative_action() {
    let t = Pose::from_pos_quat_xyzw([0.1, -0.2, 0.3], [0.1, 0.2, -0.3, 0.9]).unwrap();
    let targets: Vec<Pose> = (0..4)
        .map(|i| {
            Pose::from_pos_axis_angle([0.1 * i as f64, 0.05, 0.2], [0.0, 0.3, 0.1 * i as f64])
                .unwrap()
        })
        .collect();
    let theta = PI / 4.0;
    let rel = ActionRepresentation::Relative.encode(&t, &targets).unwrap();
    // The gripper (and its camera) turned by -theta about its own approach axis.
    let turned = t * rotation_about_z(-theta);
    let rel_turned = ActionRepresentation::Relative.encode(&turned, &targets).unwrap();
    let rotated = rotate_relative_trajectory(theta, &rel);
    for (a, b) in rel_turned.iter().zip(&rotated) {
        assert!(close(a, b) < TOL);
    }
    // The vector form agrees with the pose form.
    let mut v: Vec<f32> = rel.iter().flat_map(|p| p.action10(1.0).map(|x| x as f32)).collect();
    rotate_action10_about_z(theta, &mut v);
    for (chunk, p) in v.chunks_exact(10).zip(&rotated) {
        let want = p.action10(1.0);
        for k in 0..10 {
            assert!((chunk[k] as f64 - want[k]).abs() < 1e-6);
        }
    }
}

#[test]
fn bad_input_returns_errors() {
    let nan = f64::NAN;
    let e = Pose::from_pos_quat_xyzw([nan, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]).unwrap_err();
    assert!(matches!(e, EquiError::NonFinite { .. }), "{e}");
    assert!(e.to_string().contains("position"), "{e}");
    let e = Pose::from_pos_quat_xyzw([0.0; 3], [0.0; 4]).unwrap_err();
    assert!(e.to_string().contains("non-zero quaternion"), "{e}");
    let e = Pose::from_pos_rot6d([0.0; 3], [1.0, 1.0, 0.0, 2.0, 2.0, 0.0]).unwrap_err();
    assert!(e.to_string().contains("parallel"), "{e}");
    assert!(Pose::from_action10(&[0.0; 9]).unwrap_err().to_string().contains("expected length 10"));
    let e = Pose::from_action7(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, f64::INFINITY]).unwrap_err();
    assert!(e.to_string().contains("gripper"), "{e}");
    let mut m = Pose::identity().matrix4();
    m[(3, 0)] = 1.0;
    assert!(Pose::from_matrix4(&m).unwrap_err().to_string().contains("bottom row"));

    let t = Pose::identity();
    for rep in [
        ActionRepresentation::Absolute,
        ActionRepresentation::Relative,
        ActionRepresentation::Delta,
    ] {
        assert!(rep.encode(&t, &[]).unwrap_err().to_string().contains("at least one step"));
        assert!(rep.decode(&t, &[]).is_err());
        let mut short = vec![0.0f32; 15];
        let e = rep.encode_batch(&[t], &mut short, 2).unwrap_err();
        assert!(e.to_string().contains("expected length 20, got 15"), "{e}");
        assert!(rep.encode_batch(&[t], &mut [], 0).is_err());
        // A degenerate rot6d at [0, 1] is reported with its index and leaves the buffer as it was.
        let mut buf: Vec<f32> =
            [t.action10(0.0), t.action10(0.0)].concat().iter().map(|&x| x as f32).collect();
        buf[13..19].copy_from_slice(&[1.0, 0.0, 0.0, 3.0, 0.0, 0.0]);
        let before = buf.clone();
        let e = rep.decode_batch(&[t], &mut buf, 2).unwrap_err();
        assert!(
            e.to_string().contains("action [0, 1]") && e.to_string().contains("parallel"),
            "{e}"
        );
        assert_eq!(buf, before);
        buf[2] = f32::NAN;
        let e = rep.encode_batch(&[t], &mut buf, 2).unwrap_err();
        assert!(
            matches!(e, EquiError::NonFinite { .. }) && e.to_string().contains("action [0, 0]"),
            "{e}"
        );
    }
    let e = ProprioRepresentation::GripperRelative.encode(&[], &[], 2).unwrap_err();
    assert!(e.to_string().contains("at least one pose"), "{e}");
    let e = ProprioRepresentation::World.encode(&[t, t], &[0.0; 3], 2).unwrap_err();
    assert!(e.to_string().contains("expected length 4, got 3"), "{e}");
    let e = ProprioRepresentation::World.encode(&[t], &[nan, 0.0], 2).unwrap_err();
    assert!(matches!(e, EquiError::NonFinite { .. }), "{e}");
}

#[test]
fn repair_rot6d_replaces_only_undecodable_rotations_by_no_turn() {
    let t = Pose::from_pos_axis_angle([0.3, -0.1, 0.2], [0.0, 0.4, 1.2]).unwrap();
    let turn = Pose::from_pos_axis_angle([0.0, 0.1, 0.0], [0.5, 0.0, 0.0]).unwrap();
    for rep in reps() {
        // Step 0 decodable, step 1 parallel rows, step 2 a zero first row, step 3 NaN (an error
        // for decode_batch, not a repair).
        let mut buf: Vec<f32> =
            [turn.action10(1.0); 4].concat().iter().map(|&x| x as f32).collect();
        buf[13..19].copy_from_slice(&[1.0, 0.0, 0.0, 3.0, 0.0, 0.0]);
        buf[23..26].copy_from_slice(&[0.0; 3]);
        buf[33] = f32::NAN;
        let before = buf.clone();
        assert_eq!(rep.repair_rot6d(&[t], &mut buf, 4), 2, "{rep:?}");
        assert_eq!(buf[..10], before[..10]);
        assert!(buf[33].is_nan());
        // The repaired steps decode to the representation's "no turn".
        let no_turn = match rep {
            ActionRepresentation::Absolute => t.rotation(),
            _ => Pose::identity().rotation(),
        };
        for step in 1..3 {
            let v: Vec<f64> = buf[step * 10..(step + 1) * 10].iter().map(|&x| x as f64).collect();
            let (pose, grip) = Pose::from_action10(&v).unwrap();
            assert!(pose.rotation().angle_to(&no_turn) < 1e-6, "{rep:?} step {step}");
            assert_eq!(pose.position(), [0.0, 0.1, 0.0].map(|x: f64| x as f32 as f64));
            assert_eq!(grip, 1.0);
        }
    }
}
