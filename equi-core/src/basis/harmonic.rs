//! Equivariant angular functions between two irreps at one angular frequency.
//!
//! For irreps `psi_in` (d_i) and `psi_out` (d_o) and a frequency `m >= 0`, we look for
//! `kappa(phi) = C_c cos(m phi) + C_s sin(m phi)` (`C_s = 0` at m = 0), `C` in R^{d_o x d_i},
//! with `kappa(g . phi) = psi_out(g) kappa(phi) psi_in(g)^T` for all `g`. The solutions are
//! the fixed points of `T_g kappa = psi_out(g)^T kappa(g .) psi_in(g)`; we project the
//! canonical coefficient vectors with the group average of `T_g` (an orthogonal projector)
//! and orthonormalise, which spans the same space as escnn's analytical harmonic basis
//! (Weiler & Cesa 2019, tables 11-12) at that frequency.

use nalgebra::{DMatrix, DVector};

use crate::group::{Group, GroupElement};
use crate::irrep::IrrepId;
use crate::repr::gram_schmidt;

/// One angular solution: the coefficient matrices of `cos(m phi)` and `sin(m phi)`.
#[derive(Clone, Debug, PartialEq)]
pub struct AngularSolution {
    /// Angular frequency m.
    pub frequency: usize,
    /// Coefficient of `cos(m phi)`, d_o x d_i.
    pub cos: DMatrix<f64>,
    /// Coefficient of `sin(m phi)`, d_o x d_i (zero at m = 0).
    pub sin: DMatrix<f64>,
}

impl AngularSolution {
    /// `kappa(phi)` (d_o x d_i).
    pub fn eval(&self, phi: f64) -> DMatrix<f64> {
        let (s, c) = (self.frequency as f64 * phi).sin_cos();
        &self.cos * c + &self.sin * s
    }
}

/// The coefficients of `h(g . phi)` in the `(cos m phi, sin m phi)` basis, for `h = cos` (first
/// column) and `h = sin` (second column): `g . phi = phi + a` for a rotation by `a`, and
/// `pi - phi + a` for `r^k f` (the reflection `x -> -x`, then the rotation).
fn harmonic_action(group: Group, g: GroupElement, m: usize) -> [[f64; 2]; 2] {
    let a = group.angle(g);
    let mf = m as f64;
    if g.reflection {
        let (sb, cb) = (mf * (std::f64::consts::PI + a)).sin_cos();
        // cos(b - m phi) = cb cos + sb sin; sin(b - m phi) = sb cos - cb sin.
        [[cb, sb], [sb, -cb]]
    } else {
        let (sa, ca) = (mf * a).sin_cos();
        // cos(m phi + ma) = ca cos - sa sin; sin(m phi + ma) = sa cos + ca sin.
        [[ca, -sa], [sa, ca]]
    }
}

/// All orthonormal (in coefficient space) solutions for the pair at frequency `m`.
pub fn solve(
    group: Group,
    irrep_in: IrrepId,
    irrep_out: IrrepId,
    m: usize,
) -> Vec<AngularSolution> {
    let di = group.irrep_dim(irrep_in);
    let d_o = group.irrep_dim(irrep_out);
    let nh = if m == 0 { 1 } else { 2 };
    let block = d_o * di;
    let n = nh * block;
    // Projector P = 1/|G| sum_g T_g on vec(C_c, C_s) (column-major blocks).
    let mut p = DMatrix::<f64>::zeros(n, n);
    let els = group.elements();
    for &g in &els {
        let po = group.irrep_matrix(irrep_out, g);
        let pi = group.irrep_matrix(irrep_in, g);
        let h = harmonic_action(group, g, m);
        for j in 0..n {
            let (hj, e) = (j / block, j % block);
            let mut c = DMatrix::<f64>::zeros(d_o, di);
            c[(e % d_o, e / d_o)] = 1.0;
            // kappa = c h_j(phi); kappa(g.phi) = c h_j(g.phi) = c sum_l h[j][l] h_l(phi).
            let t = po.transpose() * &c * &pi;
            for l in 0..nh {
                let coef = h[hj][l];
                if coef != 0.0 {
                    for (x, v) in t.iter().enumerate() {
                        p[(l * block + x, j)] += coef * v;
                    }
                }
            }
        }
    }
    p /= els.len() as f64;
    let cols: Vec<DVector<f64>> = p.column_iter().map(|c| c.into_owned()).collect();
    gram_schmidt(&cols, 1e-6)
        .into_iter()
        .map(|v| {
            let cos = DMatrix::from_column_slice(d_o, di, &v.as_slice()[..block]);
            let sin = if m == 0 {
                DMatrix::zeros(d_o, di)
            } else {
                DMatrix::from_column_slice(d_o, di, &v.as_slice()[block..])
            };
            AngularSolution { frequency: m, cos, sin }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solutions_satisfy_the_constraint_on_the_circle() {
        for group in
            [Group::cyclic(5).unwrap(), Group::dihedral(4).unwrap(), Group::cyclic(8).unwrap()]
        {
            for &i in &group.irreps() {
                for &o in &group.irreps() {
                    for m in 0..6 {
                        for sol in solve(group, i, o, m) {
                            for g in group.elements() {
                                for phi in [0.1f64, 1.3, 2.9, -2.2] {
                                    let x = nalgebra::Vector2::new(phi.cos(), phi.sin());
                                    let gx = group.action_matrix(g) * x;
                                    let lhs = sol.eval(gx.y.atan2(gx.x));
                                    let rhs = group.irrep_matrix(o, g)
                                        * sol.eval(phi)
                                        * group.irrep_matrix(i, g).transpose();
                                    assert!(
                                        (lhs - rhs).amax() < 1e-12,
                                        "{group} {i}->{o} m={m} g={g:?}"
                                    );
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn counts_match_the_harmonic_tables() {
        // C_N, trivial -> trivial: frequencies that are multiples of N, once each.
        let c8 = Group::cyclic(8).unwrap();
        let t = IrrepId::TRIVIAL;
        assert_eq!(solve(c8, t, t, 0).len(), 1);
        assert_eq!(solve(c8, t, t, 2).len(), 0);
        assert_eq!(solve(c8, t, t, 8).len(), 2);
        // C_N, psi_1 -> psi_1: m = 0 (2 solutions: identity and quarter turn) and m = 2.
        let p1 = IrrepId::cyclic(1);
        assert_eq!(solve(c8, p1, p1, 0).len(), 2);
        assert_eq!(solve(c8, p1, p1, 1).len(), 0);
        assert_eq!(solve(c8, p1, p1, 2).len(), 2);
        // D_4, (1,1) -> (1,1): m = 0 once (no quarter turn); m = 2 twice (mu = 2 and 2 - 4).
        let d4 = Group::dihedral(4).unwrap();
        let q1 = IrrepId::dihedral(1, 1);
        assert_eq!(solve(d4, q1, q1, 0).len(), 1);
        assert_eq!(solve(d4, q1, q1, 2).len(), 2);
    }
}
