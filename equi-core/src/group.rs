//! The planar symmetry groups: cyclic C_N and dihedral D_N, acting on R^2.
//!
//! Conventions (docs/conventions.md): the C_N element `r^k` is the rotation by `2 pi k / N`
//! counter-clockwise (image seen with y up); the D_N element `(f, k)` is `r^k f^f` with `f` the
//! reflection `x -> -x` about the vertical axis (escnn's `flipRot2dOnR2` default axis), and its
//! index is `f * N + k`. Composition: `(f1, k1)(f2, k2) = (f1 + f2, k1 + (-1)^f1 k2)`.

use std::f64::consts::PI;
use std::fmt;

use nalgebra::Matrix2;

use crate::error::{EquiError, Result};

/// One element `r^rotation f^reflection` of C_N or D_N.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct GroupElement {
    /// Whether the element contains the reflection `f` (always false in C_N).
    pub reflection: bool,
    /// The rotation index `k` in `0..N`.
    pub rotation: usize,
}

impl GroupElement {
    /// The rotation `r^k`.
    pub fn rotation(k: usize) -> Self {
        Self { reflection: false, rotation: k }
    }

    /// The element `r^k f`.
    pub fn reflection(k: usize) -> Self {
        Self { reflection: true, rotation: k }
    }
}

/// The cyclic group C_N of `N` planar rotations.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct CyclicGroup {
    n: usize,
}

impl CyclicGroup {
    /// C_N; errors if `n == 0`.
    pub fn new(n: usize) -> Result<Self> {
        check_order(n)?;
        Ok(Self { n })
    }
}

/// The dihedral group D_N of `N` planar rotations and `N` reflections.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct DihedralGroup {
    n: usize,
}

impl DihedralGroup {
    /// D_N; errors if `n == 0`.
    pub fn new(n: usize) -> Result<Self> {
        check_order(n)?;
        Ok(Self { n })
    }
}

fn check_order(n: usize) -> Result<()> {
    if n == 0 {
        return Err(EquiError::InvalidGroupOrder { order: n });
    }
    Ok(())
}

/// A finite subgroup of O(2): C_N or D_N.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Group {
    /// Rotations only.
    Cyclic(CyclicGroup),
    /// Rotations and reflections.
    Dihedral(DihedralGroup),
}

impl From<CyclicGroup> for Group {
    fn from(g: CyclicGroup) -> Self {
        Group::Cyclic(g)
    }
}

impl From<DihedralGroup> for Group {
    fn from(g: DihedralGroup) -> Self {
        Group::Dihedral(g)
    }
}

impl fmt::Display for Group {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Group::Cyclic(g) => write!(f, "C{}", g.n),
            Group::Dihedral(g) => write!(f, "D{}", g.n),
        }
    }
}

impl Group {
    /// C_N; errors if `n == 0`.
    pub fn cyclic(n: usize) -> Result<Self> {
        Ok(CyclicGroup::new(n)?.into())
    }

    /// D_N; errors if `n == 0`.
    pub fn dihedral(n: usize) -> Result<Self> {
        Ok(DihedralGroup::new(n)?.into())
    }

    /// The number of rotations N.
    pub fn rotation_order(&self) -> usize {
        match self {
            Group::Cyclic(g) => g.n,
            Group::Dihedral(g) => g.n,
        }
    }

    /// Whether the group contains reflections (D_N).
    pub fn has_reflections(&self) -> bool {
        matches!(self, Group::Dihedral(_))
    }

    /// |G|: N for C_N, 2N for D_N.
    pub fn order(&self) -> usize {
        self.rotation_order() * if self.has_reflections() { 2 } else { 1 }
    }

    /// The identity element.
    pub fn identity(&self) -> GroupElement {
        GroupElement::rotation(0)
    }

    /// All elements, ordered by [`Group::index`].
    pub fn elements(&self) -> Vec<GroupElement> {
        (0..self.order()).map(|i| self.element_unchecked(i)).collect()
    }

    /// The element with the given index `f * N + k`.
    pub fn element(&self, index: usize) -> Result<GroupElement> {
        if index >= self.order() {
            return Err(EquiError::LengthMismatch {
                what: format!("element index of {self} (index {index} out of range)"),
                expected: self.order(),
                actual: index,
            });
        }
        Ok(self.element_unchecked(index))
    }

    fn element_unchecked(&self, index: usize) -> GroupElement {
        let n = self.rotation_order();
        GroupElement { reflection: index >= n, rotation: index % n }
    }

    /// Whether `g` is an element of this group.
    pub fn contains(&self, g: GroupElement) -> bool {
        g.rotation < self.rotation_order() && (!g.reflection || self.has_reflections())
    }

    /// The index `f * N + k` of `g` (the channel of a regular field that belongs to `g`).
    pub fn index(&self, g: GroupElement) -> usize {
        debug_assert!(self.contains(g), "{g:?} is not in {self}");
        usize::from(g.reflection) * self.rotation_order() + g.rotation
    }

    /// The product `a b`.
    pub fn compose(&self, a: GroupElement, b: GroupElement) -> GroupElement {
        let n = self.rotation_order();
        let k2 = if a.reflection { (n - b.rotation) % n } else { b.rotation };
        GroupElement { reflection: a.reflection ^ b.reflection, rotation: (a.rotation + k2) % n }
    }

    /// The inverse `a^-1`.
    pub fn inverse(&self, a: GroupElement) -> GroupElement {
        let n = self.rotation_order();
        if a.reflection {
            // (r^k f)^-1 = f r^-k = r^k f.
            a
        } else {
            GroupElement::rotation((n - a.rotation) % n)
        }
    }

    /// The rotation angle `2 pi k / N` of `g` (its rotation part).
    pub fn angle(&self, g: GroupElement) -> f64 {
        2.0 * PI * g.rotation as f64 / self.rotation_order() as f64
    }

    /// The action of `g` on R^2: `R(2 pi k / N) F^f` with `F = diag(-1, 1)`.
    pub fn action_matrix(&self, g: GroupElement) -> Matrix2<f64> {
        let r = rotation_2d(self.angle(g));
        if g.reflection {
            r * Matrix2::new(-1.0, 0.0, 0.0, 1.0)
        } else {
            r
        }
    }

    /// The subgroup C_M (M divides N) or D_M, embedded by `r_M -> r_N^(N/M)`; errors if M does
    /// not divide N.
    pub fn subgroup(&self, m: usize) -> Result<Group> {
        let n = self.rotation_order();
        if m == 0 || !n.is_multiple_of(m) {
            return Err(EquiError::InvalidGroupOrder { order: m });
        }
        Ok(match self {
            Group::Cyclic(_) => Group::cyclic(m)?,
            Group::Dihedral(_) => Group::dihedral(m)?,
        })
    }

    /// The element of this group that the subgroup element `h` of [`Group::subgroup`]`(m)` is.
    pub fn embed(&self, m: usize, h: GroupElement) -> GroupElement {
        GroupElement {
            reflection: h.reflection,
            rotation: h.rotation * (self.rotation_order() / m),
        }
    }
}

/// The SO(2) rotation matrix by `theta` (counter-clockwise), the frequency-1 irrep of SO(2).
pub fn rotation_2d(theta: f64) -> Matrix2<f64> {
    let (s, c) = theta.sin_cos();
    Matrix2::new(c, -s, s, c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn groups() -> Vec<Group> {
        let mut gs = vec![];
        for n in [1, 2, 3, 4, 5, 8, 16] {
            gs.push(Group::cyclic(n).unwrap());
            gs.push(Group::dihedral(n).unwrap());
        }
        gs
    }

    #[test]
    fn order_zero_is_an_error() {
        assert_eq!(Group::cyclic(0), Err(EquiError::InvalidGroupOrder { order: 0 }));
        let msg = Group::dihedral(0).unwrap_err().to_string();
        assert!(msg.contains("invalid group order 0"), "{msg}");
    }

    #[test]
    fn group_axioms_and_faithful_action() {
        for g in groups() {
            let els = g.elements();
            assert_eq!(els.len(), g.order());
            for (i, &a) in els.iter().enumerate() {
                assert_eq!(g.index(a), i);
                assert_eq!(g.compose(a, g.inverse(a)), g.identity());
                assert_eq!(g.compose(g.identity(), a), a);
                for &b in &els {
                    let ab = g.compose(a, b);
                    assert!(g.contains(ab));
                    // The action on R^2 is a homomorphism.
                    let lhs = g.action_matrix(ab);
                    let rhs = g.action_matrix(a) * g.action_matrix(b);
                    assert_relative_eq!(lhs, rhs, epsilon = 1e-12);
                    for &c in &els {
                        assert_eq!(g.compose(g.compose(a, b), c), g.compose(a, g.compose(b, c)));
                    }
                }
            }
            // Faithful: distinct elements act differently.
            for (i, &a) in els.iter().enumerate() {
                for &b in &els[i + 1..] {
                    assert!((g.action_matrix(a) - g.action_matrix(b)).norm() > 1e-6);
                }
            }
        }
    }

    #[test]
    fn rotation_is_counter_clockwise_and_flip_mirrors_x() {
        let c4 = Group::cyclic(4).unwrap();
        let v = c4.action_matrix(GroupElement::rotation(1)) * nalgebra::Vector2::new(1.0, 0.0);
        assert_relative_eq!(v, nalgebra::Vector2::new(0.0, 1.0), epsilon = 1e-12);
        let d4 = Group::dihedral(4).unwrap();
        let w = d4.action_matrix(GroupElement::reflection(0)) * nalgebra::Vector2::new(1.0, 2.0);
        assert_relative_eq!(w, nalgebra::Vector2::new(-1.0, 2.0), epsilon = 1e-12);
        assert_eq!(d4.index(GroupElement::reflection(3)), 7);
    }

    #[test]
    fn subgroup_embedding_is_a_homomorphism() {
        let c8 = Group::cyclic(8).unwrap();
        let c4 = c8.subgroup(4).unwrap();
        assert_eq!(c4, Group::cyclic(4).unwrap());
        assert!(c8.subgroup(3).is_err());
        for a in c4.elements() {
            for b in c4.elements() {
                assert_eq!(
                    c8.embed(4, c4.compose(a, b)),
                    c8.compose(c8.embed(4, a), c8.embed(4, b))
                );
            }
        }
    }
}
