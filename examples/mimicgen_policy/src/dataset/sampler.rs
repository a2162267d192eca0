//! Diffusion Policy's sequence sampling: every window of `horizon` steps of every trajectory,
//! starting from `-pad_before` up to `len - horizon + pad_after`, with out-of-range steps
//! padded by repeating the first or last frame; and the windows turned into policy inputs.

use equi_core::se3::{ActionRepresentation, Pose, ProprioRepresentation, ACTION_DIM};

use super::trajectory::Trajectory;
use crate::error::{Error, Result};

/// All windows over a set of trajectories.
#[derive(Clone, Debug)]
pub struct SequenceSampler {
    windows: Vec<(usize, isize)>,
    lengths: Vec<usize>,
    horizon: usize,
}

impl SequenceSampler {
    /// Windows over trajectories of `lengths`; Diffusion Policy uses `pad_before = n_obs - 1`
    /// and `pad_after = n_action - 1`.
    pub fn new(lengths: &[usize], horizon: usize, pad_before: usize, pad_after: usize) -> Self {
        let mut windows = Vec::new();
        for (k, &len) in lengths.iter().enumerate() {
            let last = len as isize - horizon as isize + pad_after as isize;
            for start in -(pad_before as isize)..=last {
                windows.push((k, start));
            }
        }
        Self { windows, lengths: lengths.to_vec(), horizon }
    }

    /// Number of windows.
    pub fn len(&self) -> usize {
        self.windows.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.windows.is_empty()
    }

    /// Window `i`: its trajectory and its `horizon` time indices (padded by clamping).
    pub fn window(&self, i: usize) -> (usize, Vec<usize>) {
        let (k, start) = self.windows[i];
        let last = self.lengths[k] as isize - 1;
        (k, (0..self.horizon as isize).map(|j| (start + j).clamp(0, last) as usize).collect())
    }
}

/// How windows become policy inputs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WindowSpec {
    /// Observation steps (the first ones of the window).
    pub n_obs_steps: usize,
    /// Action representation (relative and delta are taken at the last observation step).
    pub actions: ActionRepresentation,
    /// Proprioception representation.
    pub proprio: ProprioRepresentation,
    /// Stack the external camera's channels after the eye-in-hand ones.
    pub external: bool,
}

/// One window ready for the policy.
#[derive(Clone, Debug, PartialEq)]
pub struct Window {
    /// `[n_obs, C, H, W]` in `[-1, 1]` (C = 3, or 6 with the external camera).
    pub images: Vec<f32>,
    /// `[n_obs, P]`.
    pub proprio: Vec<f32>,
    /// `[horizon, 10]` in the action representation.
    pub actions: Vec<f32>,
    /// The gripper pose at the last observation step.
    pub current: Pose,
}

/// Values of the gripper state per observation step: the two finger positions and the TCP's
/// height (world z).
///
/// The height is invariant under the planar symmetry (rotations about the vertical and
/// translations on the table), and it is what tells a cube just grasped on the table from a
/// cube held over the green one: with one observation step the gripper-relative pose is the
/// identity, and in the eye-in-hand image both look alike (a held cube over a hidden one).
pub const GRIPPER_STATE: usize = 3;

/// Proprioception width per observation step of representation `p`.
pub fn proprio_dim(p: ProprioRepresentation) -> usize {
    p.dim_per_step(GRIPPER_STATE)
}

/// The gripper state of one step (see [`GRIPPER_STATE`]).
pub fn gripper_state(finger_qpos: [f64; 2], pose: &Pose) -> [f64; GRIPPER_STATE] {
    [finger_qpos[0], finger_qpos[1], pose.position()[2]]
}

impl WindowSpec {
    /// Proprioception width per step.
    pub fn proprio_dim(&self) -> usize {
        proprio_dim(self.proprio)
    }

    /// Image channels.
    pub fn channels(&self) -> usize {
        if self.external {
            6
        } else {
            3
        }
    }

    /// The window of trajectory `t` at time indices `steps`.
    pub fn window(&self, t: &Trajectory, steps: &[usize]) -> Result<Window> {
        if steps.len() < self.n_obs_steps {
            return Err(Error::Invalid(format!(
                "a window of {} steps is shorter than n_obs_steps {}",
                steps.len(),
                self.n_obs_steps
            )));
        }
        let obs = &steps[..self.n_obs_steps];
        let n = t.resolution;
        let mut images = Vec::with_capacity(obs.len() * self.channels() * n * n);
        for &s in obs {
            push_chw(&mut images, &t.in_hand[s * n * n * 3..(s + 1) * n * n * 3]);
            if self.external {
                let ext = t.external.as_ref().ok_or_else(|| {
                    Error::Invalid("the external camera was requested but not loaded".into())
                })?;
                push_chw(&mut images, &ext[s * n * n * 3..(s + 1) * n * n * 3]);
            }
        }
        let poses: Vec<Pose> = obs.iter().map(|&s| t.poses[s]).collect();
        let gripper: Vec<f64> = obs
            .iter()
            .zip(&poses)
            .flat_map(|(&s, pose)| gripper_state([t.gripper[2 * s], t.gripper[2 * s + 1]], pose))
            .collect();
        let current = *poses.last().expect("n_obs_steps >= 1");
        let proprio = self
            .proprio
            .encode(&poses, &gripper, GRIPPER_STATE)
            .map_err(|e| Error::Invalid(format!("proprioception: {e}")))?;
        let mut actions = Vec::with_capacity(steps.len() * ACTION_DIM);
        for &s in steps {
            let (pose, grip) = t.actions[s];
            actions.extend(pose.action10(grip).map(|v| v as f32));
        }
        self.actions
            .encode_batch(&[current], &mut actions, steps.len())
            .map_err(|e| Error::Invalid(format!("actions: {e}")))?;
        Ok(Window {
            images,
            proprio: proprio.into_iter().map(|v| v as f32).collect(),
            actions,
            current,
        })
    }
}

/// Appends an HWC RGB8 image as CHW floats in `[-1, 1]`.
pub fn push_chw(out: &mut Vec<f32>, hwc: &[u8]) {
    let hw = hwc.len() / 3;
    for c in 0..3 {
        out.extend((0..hw).map(|i| hwc[3 * i + c] as f32 / 127.5 - 1.0));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_pad_by_repeating_the_first_and_last_frames() {
        // Diffusion Policy: horizon 4, pad_before 1, pad_after 2 over a 5-step episode gives
        // starts -1..=3.
        let s = SequenceSampler::new(&[5, 2], 4, 1, 2);
        assert_eq!(s.window(0), (0, vec![0, 0, 1, 2]));
        assert_eq!(s.window(4), (0, vec![3, 4, 4, 4]));
        let first_of_second = (0..s.len()).find(|&i| s.window(i).0 == 1).unwrap();
        assert_eq!(first_of_second, 5);
        assert_eq!(s.window(first_of_second), (1, vec![0, 0, 1, 1]));
        assert_eq!(s.len(), 5 + 2);
    }

    proptest::proptest! {
        #[test]
        fn every_window_is_a_clamped_run_of_horizon_steps(
            lengths in proptest::collection::vec(1usize..30, 1..5),
            horizon in 1usize..16,
            pad_before in 0usize..3,
            pad_after in 0usize..8,
        ) {
            let s = SequenceSampler::new(&lengths, horizon, pad_before, pad_after);
            let expect: usize = lengths
                .iter()
                .map(|&l| (l as isize - horizon as isize + (pad_before + pad_after) as isize + 1).max(0) as usize)
                .sum();
            proptest::prop_assert_eq!(s.len(), expect);
            for i in 0..s.len() {
                let (k, steps) = s.window(i);
                proptest::prop_assert_eq!(steps.len(), horizon);
                proptest::prop_assert!(steps.iter().all(|&t| t < lengths[k]));
                proptest::prop_assert!(steps.windows(2).all(|w| w[1] == w[0] || w[1] == w[0] + 1));
            }
        }
    }
}
