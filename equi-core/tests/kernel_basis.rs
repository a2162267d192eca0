//! Steerable kernel bases: the constraint on continuous points and on the grid, escnn's basis
//! dimensions, linear independence, a negative control, bad input and caching.

use std::sync::Arc;

use equi_core::basis::{constraint_error, BasisConfig, FrequencyCutoff, KernelBasis};
use equi_core::{EquiError, Group, GroupElement, IrrepId, Representation};
use nalgebra::DMatrix;
use proptest::prelude::*;

fn group(name: &str) -> Group {
    let n: usize = name[1..].parse().unwrap();
    match &name[..1] {
        "C" => Group::cyclic(n).unwrap(),
        _ => Group::dihedral(n).unwrap(),
    }
}

/// The representations the reference script names: trivial, regular, irrep_F_K, sum.
fn rep(g: Group, name: &str) -> Representation {
    match name {
        "trivial" => Representation::trivial(g),
        "regular" => Representation::regular(g),
        "sum" => {
            let last = *g.irreps().iter().max_by_key(|i| (i.frequency, i.reflection)).unwrap();
            let parts = [Representation::trivial(g), Representation::irrep(g, last).unwrap()];
            Representation::direct_sum(&parts).unwrap()
        }
        irrep => {
            let v: Vec<usize> = irrep[6..].split('_').map(|x| x.parse().unwrap()).collect();
            Representation::irrep(g, IrrepId::dihedral(v[0] as u8, v[1])).unwrap()
        }
    }
}

fn random_points(n: usize, seed: u64) -> Vec<[f64; 2]> {
    // A small LCG keeps the points fixed without a rand dependency.
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    let mut next = || {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    (0..n).map(|_| [4.0 * next() - 2.0, 4.0 * next() - 2.0]).collect()
}

#[test]
fn dimensions_equal_escnn_for_every_group_representation_and_kernel_size() {
    let table = include_str!("reference/escnn_basis_dims.csv");
    let mut checked = 0;
    for line in table.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let g = group(f[0]);
        let (ri, ro) = (rep(g, f[1]), rep(g, f[2]));
        let k: usize = f[3].parse().unwrap();
        let expected: usize = f[4].parse().unwrap();
        match KernelBasis::r2(&ri, &ro, k, &BasisConfig::default()) {
            Ok(b) => assert_eq!(b.dim(), expected, "{line}"),
            Err(EquiError::EmptyBasis { .. }) => assert_eq!(expected, 0, "{line}: empty here"),
            Err(e) => panic!("{line}: {e}"),
        }
        checked += 1;
    }
    assert_eq!(checked, 2192);
}

#[test]
fn design_table_sizes() {
    let c8 = Group::cyclic(8).unwrap();
    let (t, r) = (Representation::trivial(c8), Representation::regular(c8));
    let dim = |a: &Representation, b: &Representation, k| {
        KernelBasis::r2(a, b, k, &BasisConfig::default()).unwrap().dim()
    };
    assert_eq!([dim(&t, &t, 3), dim(&t, &r, 3), dim(&r, &r, 3)], [2, 6, 48]);
    assert_eq!([dim(&t, &t, 5), dim(&t, &r, 5), dim(&r, &r, 5)], [3, 11, 88]);
    for n in [2, 3, 4, 6, 12] {
        let g = Group::cyclic(n).unwrap();
        let (t, r) = (Representation::trivial(g), Representation::regular(g));
        assert_eq!([dim(&t, &r, 3), dim(&t, &r, 5), dim(&t, &r, 7)], [6, 11, 18], "C{n}");
        assert_eq!([dim(&r, &r, 3), dim(&r, &r, 5), dim(&r, &r, 7)], [6 * n, 11 * n, 18 * n]);
    }
}

fn constraint_groups() -> Vec<Group> {
    let mut gs: Vec<Group> =
        [1, 2, 3, 4, 8, 16].iter().map(|&n| Group::cyclic(n).unwrap()).collect();
    gs.extend([1, 2, 4, 8].iter().map(|&n| Group::dihedral(n).unwrap()));
    gs
}

fn test_reps(g: Group) -> Vec<Representation> {
    let mut reps = vec![Representation::trivial(g), Representation::regular(g), rep(g, "sum")];
    for id in g.irreps() {
        reps.push(Representation::irrep(g, id).unwrap());
    }
    reps
}

#[test]
fn constraint_holds_on_random_continuous_points() {
    let pts = random_points(64, 7);
    for g in constraint_groups() {
        for ri in test_reps(g) {
            for ro in test_reps(g) {
                let Ok(b) = KernelBasis::r2(&ri, &ro, 5, &BasisConfig::default()) else { continue };
                for e in g.elements() {
                    let err = b.constraint_error(e, &pts);
                    assert!(err < 5e-5, "{g} {ri} -> {ro}, {e:?}: {err:.2e}");
                }
            }
        }
    }
}

/// The pixel that `g` moves pixel `(row, col)` to, when `g` maps the grid onto itself.
fn grid_permutation(g: Group, e: GroupElement, k: usize) -> Option<Vec<usize>> {
    let a = g.action_matrix(e);
    if a.iter().any(|x| (x - x.round()).abs() > 1e-12) {
        return None;
    }
    let c = (k as f64 - 1.0) / 2.0;
    let mut perm = vec![0; k * k];
    for row in 0..k {
        for col in 0..k {
            let p = a * nalgebra::Vector2::new(col as f64 - c, c - row as f64);
            let (col2, row2) = ((p.x + c).round() as usize, (c - p.y).round() as usize);
            perm[row * k + col] = row2 * k + col2;
        }
    }
    Some(perm)
}

#[test]
fn constraint_is_exact_on_the_grid_for_quarter_turns_and_flips() {
    let mut exact_checks = 0;
    for g in constraint_groups() {
        for ri in test_reps(g) {
            for ro in test_reps(g) {
                for k in [3, 5, 7] {
                    let Ok(b) = KernelBasis::r2(&ri, &ro, k, &BasisConfig::default()) else {
                        continue;
                    };
                    let [dim, o, i, _, _] = b.shape();
                    let data = b.data();
                    let at = |bb: usize, p: usize| {
                        DMatrix::from_fn(o, i, |a, c| data[((bb * o + a) * i + c) * k * k + p])
                    };
                    for e in g.elements() {
                        let Some(perm) = grid_permutation(g, e, k) else { continue };
                        let (mo, mi) = (ro.matrix(e), ri.matrix(e));
                        for bb in 0..dim {
                            for (p, &gp) in perm.iter().enumerate() {
                                let err = (at(bb, gp) - &mo * at(bb, p) * mi.transpose()).amax();
                                assert!(err < 1e-9, "{g} {ri}->{ro} k{k} {e:?}: {err:.2e}");
                            }
                        }
                        exact_checks += 1;
                    }
                }
            }
        }
    }
    assert!(exact_checks > 1000, "only {exact_checks} exact checks ran");
}

#[test]
fn elements_are_linearly_independent_and_normalised() {
    for g in constraint_groups() {
        for (ri, ro) in [
            (Representation::regular(g), Representation::regular(g)),
            (Representation::trivial(g), Representation::regular(g)),
            (rep(g, "sum"), Representation::regular(g)),
        ] {
            for k in [3, 5, 7] {
                let b = KernelBasis::r2(&ri, &ro, k, &BasisConfig::default()).unwrap();
                let n = b.data().len() / b.dim();
                let m = DMatrix::from_row_slice(b.dim(), n, b.data());
                let sv = m.clone().svd(false, false).singular_values;
                let min = sv.iter().cloned().fold(f64::INFINITY, f64::min);
                assert!(min > 1e-3, "{g} {ri}->{ro} k{k}: min singular value {min:.2e}");
                // escnn normalisation: sum_p ||B_p||^2 = out irrep size.
                for (row, el) in m.row_iter().zip(b.elements()) {
                    let d = g.irrep_dim(el.out_irrep) as f64;
                    assert!((row.norm_squared() - d).abs() < 1e-9);
                }
            }
        }
    }
}

#[test]
fn negative_control_a_wrongly_rotated_basis_fails_the_check() {
    let c8 = Group::cyclic(8).unwrap();
    let (t, r) = (Representation::trivial(c8), Representation::regular(c8));
    let b = KernelBasis::r2(&t, &r, 5, &BasisConfig::default()).unwrap();
    let pts = random_points(32, 3);
    let r1 = GroupElement::rotation(1);
    assert!(b.constraint_error(r1, &pts) < 5e-5);
    // The same basis sampled in the mirrored frame (y -> -y): it rotates the wrong way.
    let wrong = |p: &[[f64; 2]]| {
        let mirrored: Vec<[f64; 2]> = p.iter().map(|q| [q[0], -q[1]]).collect();
        b.sample(&mirrored)
    };
    let err = constraint_error(&t, &r, r1, &pts, b.dim(), wrong);
    assert!(err > 0.1, "the wrong basis passed: {err:.2e}");
    // A plain (unconstrained) kernel fails too: one random 8x1 kernel.
    let plain = |p: &[[f64; 2]]| -> Vec<f64> {
        (0..8).flat_map(|o| p.iter().map(move |q| (q[0] + o as f64 * q[1]).sin())).collect()
    };
    assert!(constraint_error(&t, &r, r1, &pts, 1, plain) > 0.1);
}

#[test]
fn bad_input_returns_clear_errors() {
    let c4 = Group::cyclic(4).unwrap();
    let d4 = Group::dihedral(4).unwrap();
    let (t, r) = (Representation::trivial(c4), Representation::regular(c4));
    let cfg = BasisConfig::default();
    let e = KernelBasis::r2(&t, &r, 0, &cfg).unwrap_err();
    assert!(e.to_string().contains("kernel size 0"), "{e}");
    let e = KernelBasis::r2(&t, &Representation::regular(d4), 3, &cfg).unwrap_err();
    assert!(matches!(e, EquiError::GroupMismatch { .. }), "{e}");
    assert!(e.to_string().contains("C4 and D4"), "{e}");
    let e = KernelBasis::r2(&r, &r, 2, &cfg).unwrap_err();
    assert!(matches!(e, EquiError::EmptyBasis { .. }), "{e}");
    assert!(e.to_string().contains("escnn raises EmptyBasisException"), "{e}");
    // A bandlimit that admits nothing for trivial -> psi_2 of C4 at k = 3.
    let p2 = Representation::irrep(c4, IrrepId::cyclic(2)).unwrap();
    let strict = cfg.clone().with_cutoff(FrequencyCutoff::Constant(1.0));
    let e = KernelBasis::r2(&t, &p2, 3, &strict).unwrap_err();
    assert!(e.to_string().contains("raise the kernel size or the frequency cutoff"), "{e}");
    assert_eq!(Group::cyclic(0).unwrap_err(), EquiError::InvalidGroupOrder { order: 0 });
}

#[test]
fn identical_requests_share_one_cached_basis() {
    let c8 = Group::cyclic(8).unwrap();
    let a = KernelBasis::r2(
        &Representation::regular(c8),
        &Representation::regular(c8),
        3,
        &BasisConfig::default(),
    )
    .unwrap();
    let b = KernelBasis::r2(
        &Representation::regular(c8),
        &Representation::regular(c8),
        3,
        &BasisConfig::default(),
    )
    .unwrap();
    assert!(Arc::ptr_eq(&a, &b));
    let c = KernelBasis::r2(
        &Representation::regular(c8),
        &Representation::regular(c8),
        3,
        &BasisConfig::default().with_dilation(2),
    )
    .unwrap();
    assert!(!Arc::ptr_eq(&a, &c));
}

#[test]
fn configurable_parameters_change_the_basis() {
    let c4 = Group::cyclic(4).unwrap();
    let (t, r) = (Representation::trivial(c4), Representation::regular(c4));
    let dim = |c: BasisConfig| KernelBasis::r2(&t, &r, 5, &c).unwrap().dim();
    assert_eq!(dim(BasisConfig::default()), 11);
    // Two rings only, each with cutoff 2: 1 + 5.
    assert_eq!(
        dim(BasisConfig::default().with_rings(vec![0.0, 1.5]).with_sigma(vec![0.005, 0.6])),
        6
    );
    assert_eq!(
        dim(BasisConfig::default().with_cutoff(FrequencyCutoff::PerRing(vec![0.0, 1.0, 3.0]))),
        1 + 3 + 7
    );
    assert_eq!(dim(BasisConfig::default().with_cutoff(FrequencyCutoff::Linear(1.0))), 1 + 3 + 5);
    let dilated = KernelBasis::r2(&t, &r, 3, &BasisConfig::default().with_dilation(2)).unwrap();
    // Rings at 0 and 2 (cutoff min(4, 3) = 3): 1 + 7.
    assert_eq!(dilated.dim(), 8);
    let pts = random_points(16, 11);
    assert!(dilated.constraint_error(GroupElement::rotation(1), &pts) < 5e-5);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    #[test]
    fn random_groups_representations_and_sizes_satisfy_the_constraint(
        dihedral in any::<bool>(),
        n in 1usize..10,
        k in prop::sample::select(vec![1usize, 3, 4, 5, 7]),
        pick_in in prop::collection::vec(0usize..16, 1..3),
        pick_out in prop::collection::vec(0usize..16, 1..3),
        seed in 0u64..1000,
    ) {
        let g = if dihedral { Group::dihedral(n).unwrap() } else { Group::cyclic(n).unwrap() };
        let pool = test_reps(g);
        let make = |pick: &[usize]| {
            let parts: Vec<Representation> = pick.iter().map(|&i| pool[i % pool.len()].clone()).collect();
            Representation::direct_sum(&parts).unwrap()
        };
        let (ri, ro) = (make(&pick_in), make(&pick_out));
        let pts = random_points(24, seed);
        match KernelBasis::r2(&ri, &ro, k, &BasisConfig::default()) {
            Ok(b) => {
                for e in g.elements() {
                    let err = b.constraint_error(e, &pts);
                    prop_assert!(err < 5e-5, "{} {} -> {} k{}: {:.2e}", g, ri, ro, k, err);
                }
            }
            Err(EquiError::EmptyBasis { .. }) => {}
            Err(e) => prop_assert!(false, "{}", e),
        }
    }
}
