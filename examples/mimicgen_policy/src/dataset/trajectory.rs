//! A demonstration as the policy sees it: images, gripper poses and openings, and absolute
//! target poses, converted from any of robomimic's action formats.
//!
//! Action formats: 10-D `[pos, rot6d, gripper]` (the paper's converted files), 7-D absolute
//! `[pos, axis-angle, gripper]` (MimicGen "_abs" files), and 7-D OSC_POSE deltas (raw MimicGen
//! files, `env_kwargs.controller_configs.control_delta = true`), converted with robosuite's
//! default scaling: `p* = p_t + 0.05 a[0..3]`, `R* = exp(0.5 a[3..6]) R_t`, where `p_t`, `R_t`
//! is the recorded gripper pose at the same step.

use std::path::Path;

use equi_core::se3::Pose;
use serde_json::Value;

use super::demo::{keys, Array, Dataset, Demo};
use crate::error::{Error, Result};

/// How a file's `actions` are to be read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ActionFormat {
    /// 10-D absolute `[pos, rot6d, gripper]`.
    Absolute10,
    /// 7-D absolute `[pos, axis-angle, gripper]`.
    Absolute7,
    /// 7-D OSC_POSE deltas, scaled as robosuite's defaults.
    OscDelta,
}

impl ActionFormat {
    /// The format of a dataset: 10-D is absolute; 7-D is OSC_POSE deltas when `env_args`
    /// says so, as robosuite <= 1.4 (`controller_configs.control_delta`) or robosuite 1.5's
    /// composite controllers (`controller_configs.body_parts.right.input_type == "delta"`,
    /// the single arm) write it, and absolute otherwise (as in the built-in files).
    pub fn detect(dataset: &Dataset) -> Self {
        let dim = dataset.demos.first().map_or(7, |d| d.actions.row());
        if dim == 10 {
            return Self::Absolute10;
        }
        let controller = &dataset.env_args["env_kwargs"]["controller_configs"];
        let legacy = controller["control_delta"].as_bool().unwrap_or(false);
        // A composite configuration lists every part robosuite knows (arms, torso, head, base,
        // legs) whether the robot has it or not; a single arm is "right".
        let parts = &controller["body_parts"];
        let arm = if parts["right"].is_object() {
            &parts["right"]
        } else {
            parts.as_object().and_then(|p| p.values().next()).unwrap_or(&Value::Null)
        };
        let composite = arm["input_type"] == "delta";
        if legacy || composite {
            Self::OscDelta
        } else {
            Self::Absolute7
        }
    }
}

/// A demonstration ready for sampling.
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory {
    /// Eye-in-hand images, `[N, n, n, 3]` HWC, flat.
    pub in_hand: Vec<u8>,
    /// External images, same layout, if requested.
    pub external: Option<Vec<u8>>,
    /// Image side length.
    pub resolution: usize,
    /// Gripper poses.
    pub poses: Vec<Pose>,
    /// Finger positions (`robot0_gripper_qpos`), `[N, 2]` flat.
    pub gripper: Vec<f64>,
    /// Absolute target poses and gripper commands.
    pub actions: Vec<(Pose, f64)>,
}

impl Trajectory {
    /// Time steps.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    /// Whether there are no steps.
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Converts a demo of `path`, checking that the keys exist and that images are
    /// `resolution x resolution x 3`.
    pub fn from_demo(
        path: &Path,
        demo: &Demo,
        format: ActionFormat,
        resolution: usize,
        external: bool,
    ) -> Result<Self> {
        let bad = |reason: String| Error::Dataset { path: path.into(), reason };
        let key = |k: &str| -> Result<&Array> {
            demo.obs.get(k).ok_or_else(|| {
                bad(format!(
                    "data/{}: missing observation key obs/{k} (has: {})",
                    demo.name,
                    demo.obs.keys().cloned().collect::<Vec<_>>().join(", ")
                ))
            })
        };
        let image = |k: &str| -> Result<Vec<u8>> {
            let a = key(k)?;
            if a.shape[1..] != [resolution, resolution, 3] {
                return Err(bad(format!(
                    "data/{}/obs/{k}: images of shape {:?}, the configuration expects [N, {resolution}, {resolution}, 3]",
                    demo.name, a.shape
                )));
            }
            a.as_u8()
                .map(<[u8]>::to_vec)
                .ok_or_else(|| bad(format!("data/{}/obs/{k}: images must be uint8", demo.name)))
        };
        let floats = |k: &str, width: usize| -> Result<&[f64]> {
            let a = key(k)?;
            if a.row() != width {
                return Err(bad(format!(
                    "data/{}/obs/{k}: shape {:?}, expected [N, {width}]",
                    demo.name, a.shape
                )));
            }
            a.as_f64().ok_or_else(|| bad(format!("data/{}/obs/{k}: must be floats", demo.name)))
        };
        let pos = floats(keys::EEF_POS, 3)?;
        let quat = floats(keys::EEF_QUAT, 4)?;
        let gripper = floats(keys::GRIPPER_QPOS, 2)?.to_vec();
        let poses = pos
            .chunks_exact(3)
            .zip(quat.chunks_exact(4))
            .enumerate()
            .map(|(t, (p, q))| {
                Pose::from_pos_quat_xyzw([p[0], p[1], p[2]], [q[0], q[1], q[2], q[3]]).map_err(
                    |e| bad(format!("data/{}/obs/{}: step {t}: {e}", demo.name, keys::EEF_QUAT)),
                )
            })
            .collect::<Result<Vec<_>>>()?;
        let width = match format {
            ActionFormat::Absolute10 => 10,
            _ => 7,
        };
        let a = demo.actions.as_f64().filter(|_| demo.actions.row() == width).ok_or_else(|| {
            bad(format!(
                "data/{}/actions: shape {:?}, expected [N, {width}] floats for {format:?}",
                demo.name, demo.actions.shape
            ))
        })?;
        let actions = a
            .chunks_exact(width)
            .zip(&poses)
            .enumerate()
            .map(|(t, (v, current))| {
                let r = match format {
                    ActionFormat::Absolute10 => Pose::from_action10(v),
                    ActionFormat::Absolute7 => Pose::from_action7(v),
                    ActionFormat::OscDelta => osc_delta_target(current, v),
                };
                r.map_err(|e| bad(format!("data/{}/actions: step {t}: {e}", demo.name)))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            in_hand: image(keys::IN_HAND)?,
            external: if external { Some(image(keys::EXTERNAL)?) } else { None },
            resolution,
            poses,
            gripper,
            actions,
        })
    }
}

/// The absolute target of an OSC_POSE delta action `v` (7-D) taken at pose `current`.
pub fn osc_delta_target(current: &Pose, v: &[f64]) -> equi_core::Result<(Pose, f64)> {
    let p = current.position();
    let target = [p[0] + 0.05 * v[0], p[1] + 0.05 * v[1], p[2] + 0.05 * v[2]];
    let delta = Pose::from_pos_axis_angle([0.0; 3], [0.5 * v[3], 0.5 * v[4], 0.5 * v[5]])?;
    let r = delta.iso.rotation * current.iso.rotation;
    Ok((Pose::new(target.into(), r), v[6]))
}

/// The `env_args` of the built-in simulator's files.
pub fn builtin_env_args(env: &crate::sim::EnvConfig) -> Value {
    serde_json::json!({
        "env_name": format!("equi_sim/{}", env.task.kind),
        "type": "equi_builtin",
        "env_kwargs": {
            "task": env.task,
            "cameras": env,
            "controller_configs": { "type": "OSC_POSE", "control_delta": false },
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::Array;

    fn dataset(env_args: Value) -> Dataset {
        let demo = Demo {
            name: "demo_0".into(),
            actions: Array::f64(vec![1, 7], vec![0.0; 7]),
            obs: Default::default(),
            states: None,
        };
        Dataset { env_args, demos: vec![demo], masks: Default::default() }
    }

    #[test]
    fn robosuite_composite_controllers_give_the_format() {
        // robosuite's BASIC composite configuration: every part but the arm keeps "delta".
        let composite = |input: &str| {
            serde_json::json!({ "env_kwargs": { "controller_configs": {
                "type": "BASIC",
                "body_parts": {
                    "left": { "type": "OSC_POSE", "input_type": "delta" },
                    "right": { "type": "OSC_POSE", "input_type": input },
                    "torso": { "type": "JOINT_POSITION", "input_type": "delta" },
                },
            } } })
        };
        assert_eq!(ActionFormat::detect(&dataset(composite("delta"))), ActionFormat::OscDelta);
        assert_eq!(ActionFormat::detect(&dataset(composite("absolute"))), ActionFormat::Absolute7);
        let legacy = serde_json::json!({ "env_kwargs": { "controller_configs": {
            "type": "OSC_POSE", "control_delta": true } } });
        assert_eq!(ActionFormat::detect(&dataset(legacy)), ActionFormat::OscDelta);
        assert_eq!(ActionFormat::detect(&dataset(Value::Null)), ActionFormat::Absolute7);
    }
}
