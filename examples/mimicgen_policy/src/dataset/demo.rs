//! In-memory demonstrations in robomimic's layout: per demo, `actions` and `obs/<key>` arrays
//! with the time axis first, optional `states`; per file, `env_args` and train/valid masks.

use std::collections::BTreeMap;

use serde_json::Value;

/// The values of one array.
#[derive(Clone, Debug, PartialEq)]
pub enum ArrayData {
    /// Bytes (images).
    U8(Vec<u8>),
    /// Floats (poses, actions, states).
    F64(Vec<f64>),
}

/// A dense array, row-major, time axis first.
#[derive(Clone, Debug, PartialEq)]
pub struct Array {
    /// Dimensions.
    pub shape: Vec<usize>,
    /// Values (`shape.iter().product()` of them).
    pub data: ArrayData,
}

impl Array {
    /// A float array.
    pub fn f64(shape: Vec<usize>, data: Vec<f64>) -> Self {
        debug_assert_eq!(shape.iter().product::<usize>(), data.len());
        Self { shape, data: ArrayData::F64(data) }
    }

    /// A byte array.
    pub fn u8(shape: Vec<usize>, data: Vec<u8>) -> Self {
        debug_assert_eq!(shape.iter().product::<usize>(), data.len());
        Self { shape, data: ArrayData::U8(data) }
    }

    /// Time steps (the first dimension).
    pub fn len(&self) -> usize {
        self.shape.first().copied().unwrap_or(0)
    }

    /// Whether there are no time steps.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Values per time step.
    pub fn row(&self) -> usize {
        self.shape.iter().skip(1).product()
    }

    /// The floats, if this is a float array.
    pub fn as_f64(&self) -> Option<&[f64]> {
        match &self.data {
            ArrayData::F64(v) => Some(v),
            ArrayData::U8(_) => None,
        }
    }

    /// The bytes, if this is a byte array.
    pub fn as_u8(&self) -> Option<&[u8]> {
        match &self.data {
            ArrayData::U8(v) => Some(v),
            ArrayData::F64(_) => None,
        }
    }

    /// The type name for summaries.
    pub fn dtype(&self) -> &'static str {
        match self.data {
            ArrayData::U8(_) => "uint8",
            ArrayData::F64(_) => "float64",
        }
    }
}

/// One demonstration.
#[derive(Clone, Debug, PartialEq)]
pub struct Demo {
    /// Its group name, e.g. `demo_0`.
    pub name: String,
    /// `actions`, `[N, A]`.
    pub actions: Array,
    /// `obs/<key>`, each `[N, ...]`.
    pub obs: BTreeMap<String, Array>,
    /// `states`, `[N, S]`, if recorded.
    pub states: Option<Array>,
}

impl Demo {
    /// Time steps.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// Whether the demo is empty.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }
}

/// A whole dataset file.
#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    /// `data.attrs["env_args"]`: environment name and parameters.
    pub env_args: Value,
    /// The demonstrations in file order (`demo_0`, `demo_1`, ... sorted by index).
    pub demos: Vec<Demo>,
    /// `mask/<name>`: demo names per split (e.g. `train`, `valid`).
    pub masks: BTreeMap<String, Vec<String>>,
}

impl Dataset {
    /// Total time steps.
    pub fn total(&self) -> usize {
        self.demos.iter().map(Demo::len).sum()
    }

    /// Indices of the demos in mask `name` (all demos if the file has no such mask).
    pub fn split(&self, name: &str) -> Vec<usize> {
        match self.masks.get(name) {
            None => (0..self.demos.len()).collect(),
            Some(names) => self
                .demos
                .iter()
                .enumerate()
                .filter(|(_, d)| names.contains(&d.name))
                .map(|(i, _)| i)
                .collect(),
        }
    }
}

/// The robomimic observation keys the policy reads.
pub mod keys {
    /// Eye-in-hand image.
    pub const IN_HAND: &str = "robot0_eye_in_hand_image";
    /// External image.
    pub const EXTERNAL: &str = "agentview_image";
    /// Gripper position.
    pub const EEF_POS: &str = "robot0_eef_pos";
    /// Gripper quaternion (xyzw).
    pub const EEF_QUAT: &str = "robot0_eef_quat";
    /// Finger positions.
    pub const GRIPPER_QPOS: &str = "robot0_gripper_qpos";
}
