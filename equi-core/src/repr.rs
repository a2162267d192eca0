//! Representations of C_N and D_N, decomposed into irreps with an orthogonal change of basis.
//!
//! A representation is stored as escnn stores it: `rho(g) = Q (psi_1(g) + ... + psi_m(g)) Q^T`
//! with `Q` orthogonal and `psi_i` the irreps of the decomposition, in order.

use std::fmt;
use std::sync::Arc;

use nalgebra::{DMatrix, DVector};

use crate::error::{EquiError, Result};
use crate::group::{Group, GroupElement};
use crate::irrep::IrrepId;

/// An orthogonal representation of a finite planar group.
#[derive(Clone, Debug)]
pub struct Representation {
    inner: Arc<ReprInner>,
}

#[derive(Debug)]
struct ReprInner {
    name: String,
    group: Group,
    irreps: Vec<IrrepId>,
    change_of_basis: DMatrix<f64>,
    permutation: bool,
}

impl PartialEq for Representation {
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.inner, &other.inner)
            || (self.inner.group == other.inner.group
                && self.inner.irreps == other.inner.irreps
                && self.inner.change_of_basis == other.inner.change_of_basis)
    }
}

impl fmt::Display for Representation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}[{}]", self.inner.name, self.inner.group)
    }
}

const TOL: f64 = 1e-9;

impl Representation {
    /// The 1-D trivial representation.
    pub fn trivial(group: Group) -> Self {
        Self::irrep(group, IrrepId::TRIVIAL).expect("the trivial irrep always exists")
    }

    /// A single irrep.
    pub fn irrep(group: Group, id: IrrepId) -> Result<Self> {
        group.check_irrep(id)?;
        let d = group.irrep_dim(id);
        let name = if id == IrrepId::TRIVIAL { "trivial".to_string() } else { id.to_string() };
        Ok(Self::from_parts(name, group, vec![id], DMatrix::identity(d, d)))
    }

    /// The regular representation: |G| channels, channel `i` belongs to element `i`, and
    /// `rho(g) e_h = e_{g h}`. For C_N the change of basis is escnn's real DFT matrix.
    pub fn regular(group: Group) -> Self {
        if let Group::Cyclic(_) = group {
            return Self::cyclic_regular(group);
        }
        let n = group.order();
        Self::from_matrices("regular", group, |g| {
            let mut m = DMatrix::zeros(n, n);
            for h in group.elements() {
                m[(group.index(group.compose(g, h)), group.index(h))] = 1.0;
            }
            m
        })
        .expect("the regular representation is an orthogonal homomorphism")
    }

    fn cyclic_regular(group: Group) -> Self {
        let n = group.order();
        let irreps = group.irreps();
        let mut q = DMatrix::zeros(n, n);
        let mut col = 0;
        for &id in &irreps {
            let k = id.frequency as f64;
            for j in 0..n {
                let t = 2.0 * std::f64::consts::PI * k * j as f64 / n as f64;
                if group.irrep_dim(id) == 2 {
                    q[(j, col)] = (2.0 / n as f64).sqrt() * t.cos();
                    q[(j, col + 1)] = (2.0 / n as f64).sqrt() * t.sin();
                } else {
                    q[(j, col)] = t.cos().round() / (n as f64).sqrt();
                }
            }
            col += group.irrep_dim(id);
        }
        Self::from_parts("regular".into(), group, irreps, q)
    }

    /// The direct sum `rho_1 + ... + rho_m` (block-diagonal), all on the same group.
    pub fn direct_sum(reps: &[Representation]) -> Result<Self> {
        let first = reps.first().ok_or_else(|| EquiError::InvalidRepresentation {
            name: "direct_sum".into(),
            reason: "a direct sum needs at least one representation".into(),
        })?;
        let group = first.group();
        for r in reps {
            if r.group() != group {
                return Err(EquiError::GroupMismatch {
                    what: "direct_sum".into(),
                    left: group.to_string(),
                    right: r.group().to_string(),
                });
            }
        }
        let size: usize = reps.iter().map(|r| r.size()).sum();
        let mut q = DMatrix::zeros(size, size);
        let mut irreps = vec![];
        let mut off = 0;
        for r in reps {
            q.view_mut((off, off), (r.size(), r.size())).copy_from(r.change_of_basis());
            irreps.extend_from_slice(r.irreps());
            off += r.size();
        }
        let name = reps.iter().map(|r| r.name().to_string()).collect::<Vec<_>>().join("+");
        Ok(Self::from_parts(name, group, irreps, q))
    }

    /// A representation given by its matrices, decomposed into irreps numerically (isotypic
    /// projection, then one intertwiner per copy). Checks that `matrices` is an orthogonal
    /// homomorphism and reports the first element where it is not.
    pub fn from_matrices(
        name: &str,
        group: Group,
        matrices: impl Fn(GroupElement) -> DMatrix<f64>,
    ) -> Result<Self> {
        let els = group.elements();
        let mats: Vec<DMatrix<f64>> = els.iter().map(|&g| matrices(g)).collect();
        let size = mats[0].nrows();
        let bad = |reason: String| EquiError::InvalidRepresentation { name: name.into(), reason };
        for (g, m) in els.iter().zip(&mats) {
            if m.nrows() != size || m.ncols() != size {
                return Err(bad(format!(
                    "matrix of {g:?} is {}x{}, not {size}x{size}",
                    m.nrows(),
                    m.ncols()
                )));
            }
            let err = (m * m.transpose() - DMatrix::identity(size, size)).amax();
            if err.is_nan() || err >= TOL {
                return Err(bad(format!("matrix of {g:?} is not orthogonal (error {err:.3e})")));
            }
        }
        for (a, ma) in els.iter().zip(&mats) {
            for (b, mb) in els.iter().zip(&mats) {
                let ab = group.index(group.compose(*a, *b));
                let err = (&mats[ab] - ma * mb).amax();
                if err.is_nan() || err >= TOL {
                    return Err(bad(format!(
                        "rho({a:?} {b:?}) != rho({a:?}) rho({b:?}) (error {err:.3e})"
                    )));
                }
            }
        }
        let (irreps, q) = decompose(group, &mats);
        Ok(Self::from_parts(name.into(), group, irreps, q))
    }

    fn from_parts(name: String, group: Group, irreps: Vec<IrrepId>, q: DMatrix<f64>) -> Self {
        let permutation = group
            .elements()
            .iter()
            .all(|&g| is_permutation(&(&q * block_diagonal(group, &irreps, g) * q.transpose())));
        Self { inner: Arc::new(ReprInner { name, group, irreps, change_of_basis: q, permutation }) }
    }

    /// The name, e.g. `regular` or `trivial+regular`.
    pub fn name(&self) -> &str {
        &self.inner.name
    }

    /// The group the representation is of.
    pub fn group(&self) -> Group {
        self.inner.group
    }

    /// The dimension.
    pub fn size(&self) -> usize {
        self.inner.change_of_basis.nrows()
    }

    /// The irreps of the decomposition, in the order of the blocks of `Q`.
    pub fn irreps(&self) -> &[IrrepId] {
        &self.inner.irreps
    }

    /// The orthogonal change of basis `Q` (size x size).
    pub fn change_of_basis(&self) -> &DMatrix<f64> {
        &self.inner.change_of_basis
    }

    /// Whether every `rho(g)` is a permutation matrix (pointwise nonlinearities commute with it).
    pub fn is_permutation(&self) -> bool {
        self.inner.permutation
    }

    /// Whether the representation is trivial (all irreps trivial).
    pub fn is_trivial(&self) -> bool {
        self.irreps().iter().all(|&i| i == IrrepId::TRIVIAL)
    }

    /// The offset of each irrep's block in the decomposed basis.
    pub fn irrep_offsets(&self) -> Vec<usize> {
        let mut off = 0;
        self.irreps()
            .iter()
            .map(|&i| {
                let o = off;
                off += self.group().irrep_dim(i);
                o
            })
            .collect()
    }

    /// `rho(g) = Q (sum_i psi_i(g)) Q^T`.
    pub fn matrix(&self, g: GroupElement) -> DMatrix<f64> {
        let q = self.change_of_basis();
        q * self.block_diagonal(g) * q.transpose()
    }

    /// `sum_i psi_i(g)`, the block-diagonal matrix in the irrep basis.
    pub fn block_diagonal(&self, g: GroupElement) -> DMatrix<f64> {
        block_diagonal(self.group(), self.irreps(), g)
    }

    /// The representation restricted to the subgroup C_M / D_M of [`Group::subgroup`],
    /// decomposed again into the subgroup's irreps.
    pub fn restrict(&self, m: usize) -> Result<Self> {
        let sub = self.group().subgroup(m)?;
        let group = self.group();
        Self::from_matrices(&format!("{}|{}", self.name(), sub), sub, |h| {
            self.matrix(group.embed(m, h))
        })
    }

    /// The bias expansion: one column per trivial irrep of the decomposition (the matching
    /// column of `Q`). A learnable bias `b` (one scalar per trivial irrep) becomes `E b`.
    pub fn bias_expansion(&self) -> DMatrix<f64> {
        let cols: Vec<DVector<f64>> = self
            .irreps()
            .iter()
            .zip(self.irrep_offsets())
            .filter(|(&id, _)| id == IrrepId::TRIVIAL)
            .map(|(_, off)| self.change_of_basis().column(off).into_owned())
            .collect();
        if cols.is_empty() {
            DMatrix::zeros(self.size(), 0)
        } else {
            DMatrix::from_columns(&cols)
        }
    }
}

fn block_diagonal(group: Group, irreps: &[IrrepId], g: GroupElement) -> DMatrix<f64> {
    let size: usize = irreps.iter().map(|&i| group.irrep_dim(i)).sum();
    let mut d = DMatrix::zeros(size, size);
    let mut off = 0;
    for &id in irreps {
        let m = group.irrep_matrix(id, g);
        d.view_mut((off, off), (m.nrows(), m.ncols())).copy_from(&m);
        off += m.nrows();
    }
    d
}

fn is_permutation(m: &DMatrix<f64>) -> bool {
    let ok_entries = m.iter().all(|&x| x.abs() < 1e-9 || (x - 1.0).abs() < 1e-9);
    ok_entries && m.row_iter().all(|r| (r.sum() - 1.0).abs() < 1e-9)
}

/// Decomposes an orthogonal representation (its matrices in element order) into irreps.
fn decompose(group: Group, mats: &[DMatrix<f64>]) -> (Vec<IrrepId>, DMatrix<f64>) {
    let size = mats[0].nrows();
    let els = group.elements();
    let order = els.len() as f64;
    let mut irreps = vec![];
    let mut columns: Vec<DVector<f64>> = vec![];
    for id in group.irreps() {
        let d = group.irrep_dim(id);
        let e = group.irrep_endomorphism_dim(id) as f64;
        // Isotypic projector P = d / (|G| e) sum_g tr(psi(g)) rho(g).
        let mut p = DMatrix::zeros(size, size);
        for (g, m) in els.iter().zip(mats) {
            p += m * group.irrep_character(id, *g);
        }
        p *= d as f64 / (order * e);
        let psi: Vec<DMatrix<f64>> = els.iter().map(|&g| group.irrep_matrix(id, g)).collect();
        // Vectors of the isotypic component, peeled one irrep copy at a time.
        let mut space = orthonormal_columns(&p, 1e-8);
        while !space.is_empty() {
            // A_v = 1/|G| sum_g rho(g) v (psi(g) e_0)^T intertwines psi -> rho; it vanishes for
            // some v of the component (Schur orthogonality), so take the largest one.
            let intertwiner = |v: &DVector<f64>| {
                let mut a = DMatrix::zeros(size, d);
                for (m, ps) in mats.iter().zip(&psi) {
                    a += (m * v) * ps.column(0).transpose();
                }
                a / order
            };
            let (mut a, c) = space
                .iter()
                .map(|v| {
                    let a = intertwiner(v);
                    let c = (a.transpose() * &a)[(0, 0)];
                    (a, c)
                })
                .max_by(|x, y| x.1.total_cmp(&y.1))
                .expect("space is not empty");
            assert!(c > 1e-6, "isotypic component without a copy of {id}: decomposition failed");
            a /= c.sqrt();
            for j in 0..d {
                columns.push(a.column(j).into_owned());
            }
            irreps.push(id);
            // Remove span(A) from the remaining isotypic vectors.
            let rest: Vec<DVector<f64>> =
                space.iter().map(|w| w - &a * (a.transpose() * w)).collect();
            space = gram_schmidt(&rest, 1e-8);
        }
    }
    debug_assert_eq!(columns.len(), size);
    (irreps, DMatrix::from_columns(&columns))
}

/// An orthonormal basis of the column space of `m` (columns with norm > tol after projection).
fn orthonormal_columns(m: &DMatrix<f64>, tol: f64) -> Vec<DVector<f64>> {
    let cols: Vec<DVector<f64>> = m.column_iter().map(|c| c.into_owned()).collect();
    gram_schmidt(&cols, tol)
}

/// Modified Gram-Schmidt (twice, for accuracy); drops vectors that become shorter than `tol`.
pub(crate) fn gram_schmidt(vs: &[DVector<f64>], tol: f64) -> Vec<DVector<f64>> {
    let mut out: Vec<DVector<f64>> = vec![];
    for v in vs {
        let mut w = v.clone();
        for _ in 0..2 {
            for u in &out {
                let proj = u.dot(&w);
                w.axpy(-proj, u, 1.0);
            }
        }
        let n = w.norm();
        if n > tol {
            out.push(w / n);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn groups() -> Vec<Group> {
        let mut gs = vec![];
        for n in [1, 2, 3, 4, 5, 6, 8, 16] {
            gs.push(Group::cyclic(n).unwrap());
        }
        for n in [1, 2, 3, 4, 6, 8] {
            gs.push(Group::dihedral(n).unwrap());
        }
        gs
    }

    fn all_reps(g: Group) -> Vec<Representation> {
        let mut reps = vec![Representation::trivial(g), Representation::regular(g)];
        for id in g.irreps() {
            reps.push(Representation::irrep(g, id).unwrap());
        }
        let sum = Representation::direct_sum(&reps).unwrap();
        reps.push(sum);
        reps
    }

    #[test]
    fn decomposition_reconstructs_rho_and_is_a_homomorphism() {
        for g in groups() {
            for rep in all_reps(g) {
                let q = rep.change_of_basis();
                let eye = DMatrix::<f64>::identity(rep.size(), rep.size());
                assert_relative_eq!(q.transpose() * q, eye, epsilon = 1e-12);
                for a in g.elements() {
                    for b in g.elements() {
                        let lhs = rep.matrix(g.compose(a, b));
                        let rhs = rep.matrix(a) * rep.matrix(b);
                        assert!((lhs - rhs).amax() < 1e-12, "{rep}: rho(ab) != rho(a)rho(b)");
                    }
                }
            }
        }
    }

    #[test]
    fn regular_shifts_fields_cyclically_and_decomposes_like_escnn() {
        for g in groups() {
            let reg = Representation::regular(g);
            assert!(reg.is_permutation());
            assert_eq!(reg.size(), g.order());
            for a in g.elements() {
                let m = reg.matrix(a);
                for h in g.elements() {
                    // rho(a) e_h = e_{a h}, to 1e-12 after Q (sum psi) Q^T.
                    assert!((m[(g.index(g.compose(a, h)), g.index(h))] - 1.0).abs() < 1e-12);
                }
            }
            // Each irrep appears dim/endomorphism-dim times.
            for id in g.irreps() {
                let count = reg.irreps().iter().filter(|&&i| i == id).count();
                assert_eq!(count, g.irrep_dim(id) / g.irrep_endomorphism_dim(id), "{g} {id}");
            }
        }
        // r shifts a regular field by +1: (rho(r) v)[j + 1] = v[j].
        let c8 = Group::cyclic(8).unwrap();
        let m = Representation::regular(c8).matrix(GroupElement::rotation(1));
        let v = DVector::from_fn(8, |i, _| i as f64);
        let w = m * &v;
        for j in 0..8 {
            assert_relative_eq!(w[(j + 1) % 8], v[j], epsilon = 1e-12);
        }
        // The trivial column of the DFT is 1/sqrt(N).
        let e = Representation::regular(c8).bias_expansion();
        assert_eq!(e.ncols(), 1);
        assert!(e.iter().all(|&x| (x - 8f64.sqrt().recip()).abs() < 1e-12));
    }

    #[test]
    fn numeric_decomposition_matches_the_explicit_dft() {
        let c6 = Group::cyclic(6).unwrap();
        let explicit = Representation::regular(c6);
        let numeric = Representation::from_matrices("reg", c6, |g| explicit.matrix(g)).unwrap();
        assert_eq!(numeric.irreps(), explicit.irreps());
        for g in c6.elements() {
            assert!((numeric.matrix(g) - explicit.matrix(g)).amax() < 1e-12);
        }
    }

    #[test]
    fn bad_inputs_are_errors() {
        let c4 = Group::cyclic(4).unwrap();
        let d4 = Group::dihedral(4).unwrap();
        let err =
            Representation::direct_sum(&[Representation::trivial(c4), Representation::trivial(d4)])
                .unwrap_err();
        assert!(err.to_string().contains("different groups (C4 and D4)"), "{err}");
        assert!(Representation::direct_sum(&[]).is_err());
        // Not a homomorphism: every rotation acts as the same swap.
        let err = Representation::from_matrices("bad", c4, |g| {
            if g.rotation == 0 {
                DMatrix::identity(2, 2)
            } else {
                DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 1.0, 0.0])
            }
        })
        .unwrap_err();
        assert!(err.to_string().contains("representation 'bad' is not valid"), "{err}");
        let err = Representation::from_matrices("scaled", c4, |_| DMatrix::identity(2, 2) * 2.0)
            .unwrap_err();
        assert!(err.to_string().contains("not orthogonal"), "{err}");
    }

    #[test]
    fn restriction_c8_to_c4_keeps_the_matrices() {
        let c8 = Group::cyclic(8).unwrap();
        let reg = Representation::regular(c8);
        let res = reg.restrict(4).unwrap();
        assert_eq!(res.group(), Group::cyclic(4).unwrap());
        assert_eq!(res.size(), 8);
        assert!(res.is_permutation());
        for h in res.group().elements() {
            assert!((res.matrix(h) - reg.matrix(c8.embed(4, h))).amax() < 1e-12);
        }
        // Regular of C8 restricted to C4 is two regular fields of C4: 2 trivial irreps.
        assert_eq!(res.bias_expansion().ncols(), 2);
    }
}
