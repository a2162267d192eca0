//! FieldType: a group and a list of representations (the fields), laid out one after the
//! other along the channel axis (escnn's `FieldType`).

use std::fmt;
use std::sync::Arc;

use equi_core::{Group, GroupElement, Representation};
use nalgebra::DMatrix;

use crate::error::{NnError, Result};

/// The type of a feature map: which representation each block of channels transforms by.
#[derive(Clone, Debug)]
pub struct FieldType {
    inner: Arc<Inner>,
}

#[derive(Debug)]
struct Inner {
    group: Group,
    reps: Vec<Representation>,
}

/// A run of consecutive fields with the same representation.
#[derive(Clone, Debug)]
pub struct FieldRun {
    /// The representation of every field in the run.
    pub rep: Representation,
    /// Index of the first field.
    pub first_field: usize,
    /// Number of fields.
    pub fields: usize,
    /// Index of the first channel.
    pub first_channel: usize,
}

impl PartialEq for FieldType {
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.inner, &other.inner)
            || (self.inner.group == other.inner.group && self.inner.reps == other.inner.reps)
    }
}

impl fmt::Display for FieldType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let runs: Vec<String> =
            self.runs().iter().map(|r| format!("{} x {}", r.fields, r.rep.name())).collect();
        write!(f, "[{}] on {} ({} channels)", runs.join(", "), self.group(), self.size())
    }
}

impl FieldType {
    /// A field type of `reps`, all of `group`.
    pub fn new(group: Group, reps: Vec<Representation>) -> Result<Self> {
        if let Some(r) = reps.iter().find(|r| r.group() != group) {
            return Err(equi_core::EquiError::GroupMismatch {
                what: "FieldType".into(),
                left: group.to_string(),
                right: r.group().to_string(),
            }
            .into());
        }
        Ok(Self { inner: Arc::new(Inner { group, reps }) })
    }

    /// `n` regular fields (`n |G|` channels).
    pub fn regular(group: Group, n: usize) -> Self {
        Self::new(group, vec![Representation::regular(group); n]).expect("same group")
    }

    /// `n` trivial fields (e.g. the RGB channels of an image).
    pub fn trivial(group: Group, n: usize) -> Self {
        Self::new(group, vec![Representation::trivial(group); n]).expect("same group")
    }

    /// The group.
    pub fn group(&self) -> Group {
        self.inner.group
    }

    /// The fields' representations.
    pub fn representations(&self) -> &[Representation] {
        &self.inner.reps
    }

    /// The number of channels.
    pub fn size(&self) -> usize {
        self.inner.reps.iter().map(|r| r.size()).sum()
    }

    /// The number of fields.
    pub fn len(&self) -> usize {
        self.inner.reps.len()
    }

    /// Whether there are no fields.
    pub fn is_empty(&self) -> bool {
        self.inner.reps.is_empty()
    }

    /// Maximal runs of consecutive fields that share a representation.
    pub fn runs(&self) -> Vec<FieldRun> {
        let mut runs: Vec<FieldRun> = vec![];
        let mut channel = 0;
        for (i, rep) in self.inner.reps.iter().enumerate() {
            match runs.last_mut() {
                Some(run) if run.rep == *rep => run.fields += 1,
                _ => runs.push(FieldRun {
                    rep: rep.clone(),
                    first_field: i,
                    fields: 1,
                    first_channel: channel,
                }),
            }
            channel += rep.size();
        }
        runs
    }

    /// The matrix `rho(g)` acting on all channels (block diagonal over the fields).
    pub fn matrix(&self, g: GroupElement) -> DMatrix<f64> {
        let n = self.size();
        let mut m = DMatrix::zeros(n, n);
        let mut off = 0;
        for r in &self.inner.reps {
            m.view_mut((off, off), (r.size(), r.size())).copy_from(&r.matrix(g));
            off += r.size();
        }
        m
    }

    /// The same fields seen by the subgroup C_M / D_M (each representation restricted).
    pub fn restrict(&self, m: usize) -> Result<Self> {
        let sub = self.group().subgroup(m)?;
        let reps =
            self.inner.reps.iter().map(|r| r.restrict(m)).collect::<equi_core::Result<Vec<_>>>()?;
        Self::new(sub, reps)
    }

    /// Errors unless every field is a permutation representation (pointwise maps commute).
    pub fn check_pointwise(&self, layer: &str, op: &str) -> Result<()> {
        match self.inner.reps.iter().find(|r| !r.is_permutation()) {
            Some(r) => Err(NnError::NotPointwise {
                layer: layer.into(),
                rep: r.name().into(),
                op: op.into(),
            }),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use equi_core::IrrepId;

    #[test]
    fn runs_layout_and_display() {
        let c4 = Group::cyclic(4).unwrap();
        let (t, r) = (Representation::trivial(c4), Representation::regular(c4));
        let ft = FieldType::new(c4, vec![t.clone(), t, r.clone(), r]).unwrap();
        assert_eq!(ft.size(), 10);
        let runs = ft.runs();
        assert_eq!(runs.len(), 2);
        assert_eq!((runs[1].first_field, runs[1].fields, runs[1].first_channel), (2, 2, 2));
        assert_eq!(ft.to_string(), "[2 x trivial, 2 x regular] on C4 (10 channels)");
        assert_eq!(FieldType::regular(c4, 3), FieldType::regular(c4, 3));
        assert_ne!(FieldType::regular(c4, 3), FieldType::regular(c4, 2));
    }

    #[test]
    fn pointwise_check_and_group_mismatch() {
        let c4 = Group::cyclic(4).unwrap();
        let p1 = Representation::irrep(c4, IrrepId::cyclic(1)).unwrap();
        let ft = FieldType::new(c4, vec![p1]).unwrap();
        let e = ft.check_pointwise("ReLU", "ReLU").unwrap_err();
        assert!(e.to_string().contains("'psi_0,1' is not a permutation"), "{e}");
        assert!(FieldType::regular(c4, 2).check_pointwise("ReLU", "ReLU").is_ok());
        let d4 = Group::dihedral(4).unwrap();
        assert!(FieldType::new(c4, vec![Representation::regular(d4)]).is_err());
    }

    #[test]
    fn restriction_to_a_subgroup() {
        let c8 = Group::cyclic(8).unwrap();
        let ft = FieldType::regular(c8, 2).restrict(4).unwrap();
        assert_eq!(ft.group(), Group::cyclic(4).unwrap());
        assert_eq!(ft.size(), 16);
        assert!(ft.check_pointwise("x", "ReLU").is_ok());
    }
}
