//! What a request holds: the observation keys a policy needs (robomimic's names), their shapes
//! and dtypes, the in-band flags, and the checks that turn a request into simulator
//! [`Observation`]s or an error that names the key at fault.

use rmpv::Value;

use super::protocol::{self, Element};
use crate::config::{ObservationKind, RunConfig};
use crate::dataset::keys;
use crate::sim::Observation;

/// The key of the optional in-band flag that starts a new episode (openpi-client's `reset()`
/// sends nothing, so a client can set it on an episode's first observation instead).
pub const EPISODE_START_KEY: &str = "__episode_start__";
/// The key of an optional integer that seeds the request's diffusion noise (the same
/// observation and seed give the same actions).
pub const NOISE_SEED_KEY: &str = "__noise_seed__";
/// The key of openpi's control messages.
pub const CONTROL_KEY: &str = "__ctrl__";

/// One observation key.
#[derive(Clone, Debug, PartialEq)]
pub struct KeySpec {
    /// robomimic's key.
    pub name: &'static str,
    /// Shape of one step.
    pub shape: Vec<usize>,
    /// Whether the key holds an image (`uint8`) or floats (`float32` or `float64`).
    pub image: bool,
}

impl KeySpec {
    fn dtype(&self) -> &'static str {
        if self.image {
            "uint8"
        } else {
            "float32 or float64"
        }
    }
}

/// openpi's control messages.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Control {
    /// A new episode: the connection's observation history starts afresh.
    EpisodeStart,
    /// The episode ended.
    EpisodeEnd,
    /// Any other control word (acknowledged as ignored, as openpi's server does).
    Other(String),
}

/// A parsed request.
#[derive(Clone, Debug, PartialEq)]
pub enum Request {
    /// A control message.
    Control(Control),
    /// Observations (one step, or the whole `n_obs_steps` history oldest first).
    Infer {
        /// The steps sent.
        steps: Vec<Observation>,
        /// The in-band episode-start flag.
        new_episode: bool,
        /// The noise seed, if given.
        noise_seed: Option<u64>,
    },
}

/// The observations a policy reads (see the module docs).
#[derive(Clone, Debug, PartialEq)]
pub struct ObservationSpec {
    /// Required keys.
    pub keys: Vec<KeySpec>,
    /// Observation steps the policy sees.
    pub n_obs_steps: usize,
}

impl ObservationSpec {
    /// The keys of `config`'s policy: the eye-in-hand image (and the external one when the
    /// policy sees it) at the training resolution, the gripper pose and finger positions.
    pub fn new(config: &RunConfig) -> Self {
        let n = config.resolution;
        let image = |name| KeySpec { name, shape: vec![n, n, 3], image: true };
        let floats = |name, d| KeySpec { name, shape: vec![d], image: false };
        let mut keys = vec![image(keys::IN_HAND)];
        if config.observation == ObservationKind::InHandExternal {
            keys.push(image(keys::EXTERNAL));
        }
        keys.extend([
            floats(keys::EEF_POS, 3),
            floats(keys::EEF_QUAT, 4),
            floats(keys::GRIPPER_QPOS, 2),
        ]);
        Self { keys, n_obs_steps: config.n_obs_steps }
    }

    /// `{key: {"shape": [...], "dtype": ...}}` for the metadata.
    pub fn describe(&self) -> serde_json::Value {
        self.keys
            .iter()
            .map(|k| {
                (k.name.to_string(), serde_json::json!({ "shape": k.shape, "dtype": k.dtype() }))
            })
            .collect::<serde_json::Map<_, _>>()
            .into()
    }

    /// Parses a decoded request. Unknown keys are ignored; a missing key, a wrong dtype or
    /// shape, a non-finite value or a quaternion of zero norm is an error naming the key and
    /// what was expected.
    pub fn parse(&self, entries: &[(String, Value)]) -> Result<Request, String> {
        let find = |k: &str| entries.iter().find(|(n, _)| n == k).map(|(_, v)| v);
        if let Some(c) = find(CONTROL_KEY) {
            return match c.as_str() {
                Some("episode_start") => Ok(Request::Control(Control::EpisodeStart)),
                Some("episode_end") => Ok(Request::Control(Control::EpisodeEnd)),
                Some(other) => Ok(Request::Control(Control::Other(other.to_string()))),
                None => Err(format!("{CONTROL_KEY}: expected a string, got {}", protocol::kind(c))),
            };
        }
        let new_episode = match find(EPISODE_START_KEY) {
            None => false,
            Some(v) => match protocol::scalar(v) {
                Some(Value::Boolean(b)) => *b,
                Some(Value::Integer(i)) => i.as_i64() != Some(0),
                _ => {
                    return Err(format!(
                        "{EPISODE_START_KEY}: expected a bool, got {}",
                        protocol::kind(v)
                    ))
                }
            },
        };
        let noise_seed = match find(NOISE_SEED_KEY) {
            None => None,
            Some(v) => Some(protocol::scalar(v).and_then(Value::as_u64).ok_or_else(|| {
                format!("{NOISE_SEED_KEY}: expected an integer >= 0, got {}", protocol::kind(v))
            })?),
        };
        let mut values: Vec<(usize, Vec<f64>)> = Vec::with_capacity(self.keys.len());
        let mut steps: Option<usize> = None;
        for k in &self.keys {
            let expected = self.expected(k);
            let v = find(k.name).ok_or_else(|| {
                let mut sent: Vec<&str> = entries.iter().map(|(n, _)| n.as_str()).collect();
                sent.sort_unstable();
                format!(
                    "missing observation key '{}' ({expected}); the request has: {}",
                    k.name,
                    sent.join(", ")
                )
            })?;
            let a = protocol::ndarray(v)
                .map_err(|e| format!("'{}': {e}; expected {expected}", k.name))?;
            let dtype_ok = match a.element() {
                Some(Element::U8) => k.image,
                Some(Element::Float { .. }) => !k.image,
                None => false,
            };
            if !dtype_ok {
                return Err(format!("'{}': dtype {}, expected {expected}", k.name, a.dtype));
            }
            let t = if a.shape == k.shape {
                1
            } else if a.shape.len() == k.shape.len() + 1
                && a.shape[1..] == k.shape[..]
                && a.shape[0] == self.n_obs_steps
            {
                self.n_obs_steps
            } else {
                return Err(format!("'{}': shape {:?}, expected {expected}", k.name, a.shape));
            };
            match steps {
                Some(s) if s != t => {
                    return Err(format!(
                        "'{}' has {t} step(s) while the keys before it have {s}; send one step or all {} for every key",
                        k.name, self.n_obs_steps
                    ))
                }
                _ => steps = Some(t),
            }
            let x = a.to_f64().expect("a checked dtype");
            if let Some(i) = x.iter().position(|v| !v.is_finite()) {
                return Err(format!(
                    "'{}': value {} at flat index {i} is not finite",
                    k.name, x[i]
                ));
            }
            values.push((t, x));
        }
        let t = steps.unwrap_or(1);
        let steps =
            (0..t).map(|s| self.observation(&values, s, t)).collect::<Result<Vec<_>, String>>()?;
        Ok(Request::Infer { steps, new_episode, noise_seed })
    }

    fn expected(&self, k: &KeySpec) -> String {
        let mut stacked = vec![self.n_obs_steps];
        stacked.extend(&k.shape);
        if self.n_obs_steps > 1 {
            format!("{} of shape {:?} (or {:?} for the whole history)", k.dtype(), k.shape, stacked)
        } else {
            format!("{} of shape {:?}", k.dtype(), k.shape)
        }
    }

    /// Step `s` of `t` from the checked values (in the order of `self.keys`).
    fn observation(
        &self,
        values: &[(usize, Vec<f64>)],
        s: usize,
        t: usize,
    ) -> Result<Observation, String> {
        let part = |i: usize| {
            let x = &values[i].1;
            let n = x.len() / t;
            &x[s * n..(s + 1) * n]
        };
        let external = self.keys.iter().any(|k| k.name == keys::EXTERNAL);
        let bytes = |i: usize| part(i).iter().map(|&v| v as u8).collect::<Vec<u8>>();
        let f = usize::from(external) + 1;
        let (pos, quat, fingers) = (part(f), part(f + 1), part(f + 2));
        let o = Observation {
            in_hand: bytes(0),
            external: external.then(|| bytes(1)),
            eef_pos: [pos[0], pos[1], pos[2]],
            eef_quat: [quat[0], quat[1], quat[2], quat[3]],
            gripper_qpos: [fingers[0], fingers[1]],
        };
        equi_core::se3::Pose::from_pos_quat_xyzw(o.eef_pos, o.eef_quat)
            .map_err(|e| format!("'{}' (xyzw) at step {s}: {e}", keys::EEF_QUAT))?;
        Ok(o)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Preset;
    use crate::serve::protocol::{map, ndarray_f32};

    fn u8_array(shape: &[usize], fill: u8) -> Value {
        protocol::pack_ndarray("|u1", shape, vec![fill; shape.iter().product()])
    }

    fn request(n: usize, quat: [f32; 4]) -> Vec<(String, Value)> {
        let m = map(vec![
            (keys::IN_HAND, u8_array(&[n, n, 3], 7)),
            (keys::EEF_POS, ndarray_f32(&[3], &[0.1, 0.2, 0.3])),
            (keys::EEF_QUAT, ndarray_f32(&[4], &quat)),
            (keys::GRIPPER_QPOS, ndarray_f32(&[2], &[0.02, -0.02])),
            ("prompt", Value::from("ignored")),
        ]);
        protocol::decode_map(&protocol::encode(&m)).unwrap()
    }

    fn replace(mut r: Vec<(String, Value)>, key: &str, v: Option<Value>) -> Vec<(String, Value)> {
        r.retain(|(k, _)| k != key);
        if let Some(v) = v {
            r.push((key.into(), v));
        }
        r
    }

    #[test]
    fn a_good_request_gives_the_observation() {
        let config = RunConfig::preset(Preset::Cpu);
        let spec = ObservationSpec::new(&config);
        let Request::Infer { steps, new_episode, noise_seed } =
            spec.parse(&request(config.resolution, [0.0, 0.0, 0.0, 1.0])).unwrap()
        else {
            panic!("an observation")
        };
        assert_eq!((steps.len(), new_episode, noise_seed), (1, false, None));
        let o = &steps[0];
        assert_eq!(o.in_hand, vec![7; config.resolution * config.resolution * 3]);
        assert_eq!(o.eef_pos, [0.1f32 as f64, 0.2f32 as f64, 0.3f32 as f64]);
        assert_eq!(o.gripper_qpos, [0.02f32 as f64, -0.02f32 as f64]);
        assert!(o.external.is_none());
        let flagged = replace(
            request(config.resolution, [0.0, 0.0, 0.0, 1.0]),
            EPISODE_START_KEY,
            Some(Value::Boolean(true)),
        );
        let flagged = replace(flagged, NOISE_SEED_KEY, Some(Value::from(9u64)));
        assert!(matches!(
            spec.parse(&flagged).unwrap(),
            Request::Infer { new_episode: true, noise_seed: Some(9), .. }
        ));
    }

    #[test]
    fn a_stacked_history_gives_every_step() {
        let mut config = RunConfig::preset(Preset::Cpu);
        config.n_obs_steps = 2;
        let spec = ObservationSpec::new(&config);
        let n = config.resolution;
        let m = map(vec![
            (keys::IN_HAND, u8_array(&[2, n, n, 3], 1)),
            (keys::EEF_POS, ndarray_f32(&[2, 3], &[0.0, 0.0, 0.0, 1.0, 2.0, 3.0])),
            (keys::EEF_QUAT, ndarray_f32(&[2, 4], &[0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0])),
            (keys::GRIPPER_QPOS, ndarray_f32(&[2, 2], &[0.0; 4])),
        ]);
        let r = spec.parse(&protocol::decode_map(&protocol::encode(&m)).unwrap()).unwrap();
        let Request::Infer { steps, .. } = r else { panic!("an observation") };
        assert_eq!(steps.len(), 2);
        assert_eq!((steps[1].eef_pos, steps[1].eef_quat), ([1.0, 2.0, 3.0], [1.0, 0.0, 0.0, 0.0]));
        let mixed = replace(
            protocol::decode_map(&protocol::encode(&m)).unwrap(),
            keys::GRIPPER_QPOS,
            Some(ndarray_f32(&[2], &[0.0; 2])),
        );
        let e = spec.parse(&mixed).unwrap_err();
        assert!(e.contains("'robot0_gripper_qpos' has 1 step(s)"), "{e}");
    }

    #[test]
    fn bad_requests_name_the_key_and_what_was_expected() {
        let config = RunConfig::preset(Preset::Cpu);
        let spec = ObservationSpec::new(&config);
        let n = config.resolution;
        let good = || request(n, [0.0, 0.0, 0.0, 1.0]);
        let cases: Vec<(Vec<(String, Value)>, String)> = vec![
            (replace(good(), keys::EEF_POS, None), "missing observation key 'robot0_eef_pos' (float32 or float64 of shape [3])".into()),
            (replace(good(), keys::IN_HAND, Some(u8_array(&[n + 1, n, 3], 0))), format!("'robot0_eye_in_hand_image': shape [{}, {n}, 3], expected uint8 of shape [{n}, {n}, 3]", n + 1)),
            (replace(good(), keys::IN_HAND, Some(ndarray_f32(&[n, n, 3], &vec![0.0; n * n * 3]))), "'robot0_eye_in_hand_image': dtype <f4, expected uint8".into()),
            (replace(good(), keys::EEF_POS, Some(ndarray_f32(&[3], &[0.0, f32::NAN, 0.0]))), "'robot0_eef_pos': value NaN at flat index 1 is not finite".into()),
            (replace(good(), keys::GRIPPER_QPOS, Some(ndarray_f32(&[2], &[f32::INFINITY, 0.0]))), "'robot0_gripper_qpos': value inf at flat index 0".into()),
            (replace(good(), keys::EEF_QUAT, Some(Value::from(1))), "'robot0_eef_quat': expected a numpy array".into()),
            (request(n, [0.0; 4]), "'robot0_eef_quat' (xyzw) at step 0".into()),
            (replace(good(), NOISE_SEED_KEY, Some(Value::from(-1))), "__noise_seed__: expected an integer".into()),
            (replace(good(), EPISODE_START_KEY, Some(Value::from("yes"))), "__episode_start__: expected a bool".into()),
        ];
        for (r, message) in cases {
            let e = spec.parse(&r).unwrap_err();
            assert!(e.contains(&message), "{e}\n  should contain: {message}");
        }
    }

    #[test]
    fn control_messages_parse() {
        let spec = ObservationSpec::new(&RunConfig::preset(Preset::Cpu));
        let ctrl = |w: &str| spec.parse(&[(CONTROL_KEY.to_string(), Value::from(w))]).unwrap();
        assert_eq!(ctrl("episode_start"), Request::Control(Control::EpisodeStart));
        assert_eq!(ctrl("episode_end"), Request::Control(Control::EpisodeEnd));
        assert_eq!(ctrl("pause"), Request::Control(Control::Other("pause".into())));
    }

    #[test]
    fn the_external_camera_is_required_when_the_policy_sees_it() {
        let mut config = RunConfig::preset(Preset::Cpu);
        config.observation = ObservationKind::InHandExternal;
        let spec = ObservationSpec::new(&config);
        let e = spec.parse(&request(config.resolution, [0.0, 0.0, 0.0, 1.0])).unwrap_err();
        assert!(e.contains("missing observation key 'agentview_image'"), "{e}");
    }
}
