//! The real irreducible representations of C_N and D_N.
//!
//! C_N: `psi_k` for `k = 0 ..= N/2`: `psi_0` trivial, `psi_k(r^j) = R(k 2 pi j / N)` (2-D, of
//! complex type) for `0 < k < N/2`, and `psi_{N/2}(r^j) = (-1)^j` for even N.
//! D_N: `psi_{f,k}`: `(0,0)` trivial, `(1,0)` the sign of the reflection, `(1,k)` for
//! `0 < k < N/2` the 2-D `R(k theta) F^f` with `F = diag(-1, 1)`, and for even N `(0,N/2)`,
//! `(1,N/2)`: `(-1)^j` and `(-1)^(j+f)`. `(1,1)` is the action of D_N on R^2.

use std::fmt;

use nalgebra::DMatrix;

use crate::error::{EquiError, Result};
use crate::group::{rotation_2d, Group, GroupElement};

/// The id of a real irrep: `(reflection, frequency)` as escnn names them (`reflection` is 0 for
/// every irrep of C_N).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct IrrepId {
    /// 0 or 1: how the irrep acts on the reflection (D_N only).
    pub reflection: u8,
    /// The rotation frequency k.
    pub frequency: usize,
}

impl IrrepId {
    /// The trivial irrep.
    pub const TRIVIAL: IrrepId = IrrepId { reflection: 0, frequency: 0 };

    /// `psi_k` of C_N (or `(0, k)` of D_N).
    pub fn cyclic(frequency: usize) -> Self {
        Self { reflection: 0, frequency }
    }

    /// `psi_{f,k}` of D_N.
    pub fn dihedral(reflection: u8, frequency: usize) -> Self {
        Self { reflection, frequency }
    }
}

impl fmt::Display for IrrepId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "psi_{},{}", self.reflection, self.frequency)
    }
}

impl Group {
    /// Every irrep of the group, in a fixed order (trivial first).
    pub fn irreps(&self) -> Vec<IrrepId> {
        let n = self.rotation_order();
        let mut out = vec![IrrepId::TRIVIAL];
        match self {
            Group::Cyclic(_) => out.extend((1..=n / 2).map(IrrepId::cyclic)),
            Group::Dihedral(_) => {
                out.push(IrrepId::dihedral(1, 0));
                out.extend((1..n.div_ceil(2)).map(|k| IrrepId::dihedral(1, k)));
                if n.is_multiple_of(2) && n / 2 > 0 {
                    out.push(IrrepId::dihedral(0, n / 2));
                    out.push(IrrepId::dihedral(1, n / 2));
                }
            }
        }
        out.dedup();
        out
    }

    /// Checks that `id` is an irrep of this group.
    pub fn check_irrep(&self, id: IrrepId) -> Result<()> {
        if self.irreps().contains(&id) {
            Ok(())
        } else {
            Err(EquiError::UnknownIrrep { group: self.to_string(), irrep: id.to_string() })
        }
    }

    /// Whether `id` is 2-dimensional (else 1-dimensional).
    fn irrep_is_2d(&self, id: IrrepId) -> bool {
        let n = self.rotation_order();
        id.frequency > 0 && 2 * id.frequency != n
    }

    /// The dimension (1 or 2) of irrep `id`.
    pub fn irrep_dim(&self, id: IrrepId) -> usize {
        if self.irrep_is_2d(id) {
            2
        } else {
            1
        }
    }

    /// The dimension of the irrep's endomorphism algebra: 2 for the complex-type 2-D irreps of
    /// C_N (they commute with a quarter turn), 1 otherwise.
    pub fn irrep_endomorphism_dim(&self, id: IrrepId) -> usize {
        if !self.has_reflections() && self.irrep_is_2d(id) {
            2
        } else {
            1
        }
    }

    /// The matrix `psi(g)` of irrep `id` (assumed valid: see [`Group::check_irrep`]).
    pub fn irrep_matrix(&self, id: IrrepId, g: GroupElement) -> DMatrix<f64> {
        let theta = self.angle(g) * id.frequency as f64;
        let f = g.reflection;
        if self.irrep_is_2d(id) {
            let mut m = rotation_2d(theta);
            if f && self.has_reflections() {
                m *= nalgebra::Matrix2::new(-1.0, 0.0, 0.0, 1.0);
            }
            return DMatrix::from_column_slice(2, 2, m.as_slice());
        }
        // 1-D: the rotation part is cos(k theta) = +-1, the reflection part (-1)^reflection.
        let rot = if id.frequency == 0 { 1.0 } else { theta.cos().round() };
        let refl = if f && id.reflection == 1 { -1.0 } else { 1.0 };
        DMatrix::from_element(1, 1, rot * refl)
    }

    /// The character `tr psi(g)`.
    pub fn irrep_character(&self, id: IrrepId, g: GroupElement) -> f64 {
        self.irrep_matrix(id, g).trace()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn groups() -> Vec<Group> {
        let mut gs = vec![];
        for n in 1..=9 {
            gs.push(Group::cyclic(n).unwrap());
            gs.push(Group::dihedral(n).unwrap());
        }
        gs.push(Group::cyclic(16).unwrap());
        gs
    }

    #[test]
    fn irreps_are_homomorphisms_and_complete() {
        for g in groups() {
            let irreps = g.irreps();
            // Sum over irreps of dim^2 / endomorphism dim equals |G| (Wedderburn over R).
            let total: usize =
                irreps.iter().map(|&i| g.irrep_dim(i).pow(2) / g.irrep_endomorphism_dim(i)).sum();
            assert_eq!(total, g.order(), "{g}: irreps {irreps:?}");
            for &id in &irreps {
                for a in g.elements() {
                    let ma = g.irrep_matrix(id, a);
                    // Orthogonal.
                    let eye = DMatrix::<f64>::identity(ma.nrows(), ma.nrows());
                    assert_relative_eq!(&ma * ma.transpose(), eye, epsilon = 1e-12);
                    for b in g.elements() {
                        let lhs = g.irrep_matrix(id, g.compose(a, b));
                        let rhs = &ma * g.irrep_matrix(id, b);
                        assert_relative_eq!(lhs, rhs, epsilon = 1e-12);
                    }
                }
            }
            // Distinct irreps have orthogonal characters (Schur).
            for (x, &i) in irreps.iter().enumerate() {
                for &j in &irreps[x + 1..] {
                    let dot: f64 = g
                        .elements()
                        .iter()
                        .map(|&e| g.irrep_character(i, e) * g.irrep_character(j, e))
                        .sum();
                    assert!(dot.abs() < 1e-9, "{g}: {i} and {j} share characters");
                }
            }
        }
    }

    #[test]
    fn unknown_irrep_is_an_error() {
        let c4 = Group::cyclic(4).unwrap();
        let err = c4.check_irrep(IrrepId::cyclic(3)).unwrap_err();
        assert_eq!(err.to_string(), "group C4 has no irrep psi_0,3");
        assert!(Group::dihedral(3).unwrap().check_irrep(IrrepId::dihedral(1, 1)).is_ok());
    }

    #[test]
    fn d_n_frequency_one_is_the_plane_action() {
        let d5 = Group::dihedral(5).unwrap();
        for g in d5.elements() {
            let m = d5.irrep_matrix(IrrepId::dihedral(1, 1), g);
            let a = d5.action_matrix(g);
            assert_relative_eq!(m, DMatrix::from_column_slice(2, 2, a.as_slice()), epsilon = 1e-12);
        }
    }
}
