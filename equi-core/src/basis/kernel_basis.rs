//! Steerable kernel bases on R^2: `k(g x) = rho_out(g) k(x) rho_in(g)^-1` for all `g`.
//!
//! Built as escnn builds them: decompose both representations into irreps, solve each irrep
//! pair at each angular frequency allowed on each ring ([`super::harmonic`]), multiply by the
//! ring's Gaussian radial profile, change basis back, sample on the pixel grid, normalise
//! (`sum_p ||B_p||_F^2 / d_out_irrep = 1`) and drop elements that vanish on the grid.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use nalgebra::DMatrix;

use super::config::{BasisConfig, FrequencyCutoff};
use super::harmonic::{self, AngularSolution};
use crate::error::{EquiError, Result};
use crate::group::GroupElement;
use crate::irrep::IrrepId;
use crate::repr::Representation;

/// One element of a kernel basis and where it comes from.
#[derive(Clone, Debug)]
pub struct BasisElement {
    /// The input irrep.
    pub in_irrep: IrrepId,
    /// Its position in `rep_in.irreps()`.
    pub in_irrep_index: usize,
    /// The output irrep.
    pub out_irrep: IrrepId,
    /// Its position in `rep_out.irreps()`.
    pub out_irrep_index: usize,
    /// Index of the ring in the resolved [`BasisConfig::rings`].
    pub ring: usize,
    /// Ring radius.
    pub radius: f64,
    /// Angular frequency |m|.
    pub frequency: usize,
    /// `cos(m phi)` coefficient in the representation basis (out x in), normalised.
    cos: DMatrix<f64>,
    /// `sin(m phi)` coefficient (out x in), normalised.
    sin: DMatrix<f64>,
    sigma: f64,
}

impl BasisElement {
    /// The element at a point `(x, y)`: `exp(-(r - r_ring)^2 / 2 sigma^2) (C_c cos m phi +
    /// C_s sin m phi)`, with non-zero frequencies set to 0 at the origin (out x in).
    pub fn eval(&self, p: [f64; 2]) -> DMatrix<f64> {
        let r = p[0].hypot(p[1]);
        let radial = (-0.5 * (r - self.radius).powi(2) / self.sigma.powi(2)).exp();
        if r < 1e-9 {
            return if self.frequency == 0 { &self.cos * radial } else { &self.cos * 0.0 };
        }
        let (s, c) = (self.frequency as f64 * p[1].atan2(p[0])).sin_cos();
        (&self.cos * c + &self.sin * s) * radial
    }
}

/// A sampled steerable kernel basis between two representations.
#[derive(Debug)]
pub struct KernelBasis {
    rep_in: Representation,
    rep_out: Representation,
    kernel_size: usize,
    config: BasisConfig,
    elements: Vec<BasisElement>,
    data: Vec<f64>,
}

impl KernelBasis {
    /// The basis for `rep_in -> rep_out` on a `kernel_size x kernel_size` grid; identical
    /// requests share one cached basis.
    pub fn r2(
        rep_in: &Representation,
        rep_out: &Representation,
        kernel_size: usize,
        config: &BasisConfig,
    ) -> Result<Arc<KernelBasis>> {
        static CACHE: OnceLock<Mutex<HashMap<CacheKey, Arc<KernelBasis>>>> = OnceLock::new();
        let key = CacheKey::new(rep_in, rep_out, kernel_size, config);
        let cache = CACHE.get_or_init(Default::default);
        if let Some(b) = cache.lock().expect("basis cache poisoned").get(&key) {
            return Ok(b.clone());
        }
        let basis = Arc::new(Self::build(rep_in, rep_out, kernel_size, config)?);
        cache.lock().expect("basis cache poisoned").insert(key, basis.clone());
        Ok(basis)
    }

    /// Builds the basis without the cache.
    pub fn build(
        rep_in: &Representation,
        rep_out: &Representation,
        kernel_size: usize,
        config: &BasisConfig,
    ) -> Result<KernelBasis> {
        let group = rep_in.group();
        if rep_out.group() != group {
            return Err(EquiError::GroupMismatch {
                what: format!("kernel basis {rep_in} -> {rep_out}"),
                left: group.to_string(),
                right: rep_out.group().to_string(),
            });
        }
        let rings = config.rings(kernel_size)?;
        let grid = config.grid(kernel_size);
        let (qi, qo) = (rep_in.change_of_basis(), rep_out.change_of_basis());
        let (off_in, off_out) = (rep_in.irrep_offsets(), rep_out.irrep_offsets());
        let mut solutions: HashMap<(IrrepId, IrrepId, usize), Vec<AngularSolution>> =
            HashMap::new();
        let mut elements = vec![];
        for (oi, (&out_irrep, &oo)) in rep_out.irreps().iter().zip(&off_out).enumerate() {
            let d_o = group.irrep_dim(out_irrep);
            let qo_blk = qo.columns(oo, d_o);
            for (ii, (&in_irrep, &io)) in rep_in.irreps().iter().zip(&off_in).enumerate() {
                let qi_blk = qi.columns(io, group.irrep_dim(in_irrep));
                for (ri, ring) in rings.iter().enumerate() {
                    let max_m = (ring.max_frequency + 1e-9).floor() as usize;
                    for m in 0..=max_m {
                        let sols = solutions
                            .entry((in_irrep, out_irrep, m))
                            .or_insert_with(|| harmonic::solve(group, in_irrep, out_irrep, m));
                        for sol in sols.iter() {
                            let el = BasisElement {
                                in_irrep,
                                in_irrep_index: ii,
                                out_irrep,
                                out_irrep_index: oi,
                                ring: ri,
                                radius: ring.radius,
                                frequency: m,
                                cos: qo_blk * &sol.cos * qi_blk.transpose(),
                                sin: qo_blk * &sol.sin * qi_blk.transpose(),
                                sigma: ring.sigma,
                            };
                            if let Some(el) = normalise(el, &grid, d_o) {
                                elements.push(el);
                            }
                        }
                    }
                }
            }
        }
        if elements.is_empty() {
            let hint = if kernel_size.is_multiple_of(2) && config.rings.is_none() {
                "an even kernel size has no centre pixel, so the default ring at r = 0 samples \
                 nothing (escnn raises EmptyBasisException here too, e.g. for kernel size 2); \
                 use an odd kernel size or explicit rings"
            } else {
                "no equivariant kernel survives this bandlimit on the grid; raise the kernel \
                 size or the frequency cutoff"
            };
            return Err(EquiError::EmptyBasis {
                rep_in: rep_in.to_string(),
                rep_out: rep_out.to_string(),
                kernel_size,
                hint: hint.into(),
            });
        }
        let (out, inp) = (rep_out.size(), rep_in.size());
        let mut data = Vec::with_capacity(elements.len() * out * inp * grid.len());
        for el in &elements {
            let samples: Vec<DMatrix<f64>> = grid.iter().map(|&p| el.eval(p)).collect();
            for o in 0..out {
                for i in 0..inp {
                    data.extend(samples.iter().map(|s| s[(o, i)]));
                }
            }
        }
        Ok(KernelBasis {
            rep_in: rep_in.clone(),
            rep_out: rep_out.clone(),
            kernel_size,
            config: config.clone(),
            elements,
            data,
        })
    }

    /// The number of basis elements (learnable weights per input/output field pair).
    pub fn dim(&self) -> usize {
        self.elements.len()
    }

    /// `[dim, out, in, k, k]`.
    pub fn shape(&self) -> [usize; 5] {
        let k = self.kernel_size;
        [self.dim(), self.rep_out.size(), self.rep_in.size(), k, k]
    }

    /// The sampled basis, row-major in [`KernelBasis::shape`].
    pub fn data(&self) -> &[f64] {
        &self.data
    }

    /// The elements, in the order of `data`.
    pub fn elements(&self) -> &[BasisElement] {
        &self.elements
    }

    /// The input representation.
    pub fn rep_in(&self) -> &Representation {
        &self.rep_in
    }

    /// The output representation.
    pub fn rep_out(&self) -> &Representation {
        &self.rep_out
    }

    /// The kernel size.
    pub fn kernel_size(&self) -> usize {
        self.kernel_size
    }

    /// The sampling parameters.
    pub fn config(&self) -> &BasisConfig {
        &self.config
    }

    /// The basis evaluated at arbitrary points, `[dim, out, in, points]` row-major.
    pub fn sample(&self, points: &[[f64; 2]]) -> Vec<f64> {
        let (out, inp) = (self.rep_out.size(), self.rep_in.size());
        let mut v = Vec::with_capacity(self.dim() * out * inp * points.len());
        for el in &self.elements {
            let s: Vec<DMatrix<f64>> = points.iter().map(|&p| el.eval(p)).collect();
            for o in 0..out {
                for i in 0..inp {
                    v.extend(s.iter().map(|m| m[(o, i)]));
                }
            }
        }
        v
    }

    /// The largest absolute violation of `k(g x) = rho_out(g) k(x) rho_in(g)^T` over the
    /// elements (normalised as escnn does) and `points`.
    pub fn constraint_error(&self, g: GroupElement, points: &[[f64; 2]]) -> f64 {
        constraint_error(&self.rep_in, &self.rep_out, g, points, self.dim(), |p| self.sample(p))
    }
}

/// The largest absolute violation of the kernel constraint by any sampler returning
/// `[dim, out, in, points]` (e.g. a deliberately wrong basis, to show the check can fail).
pub fn constraint_error(
    rep_in: &Representation,
    rep_out: &Representation,
    g: GroupElement,
    points: &[[f64; 2]],
    dim: usize,
    sampler: impl Fn(&[[f64; 2]]) -> Vec<f64>,
) -> f64 {
    let group = rep_in.group();
    let a = group.action_matrix(g);
    let moved: Vec<[f64; 2]> = points
        .iter()
        .map(|p| {
            let q = a * nalgebra::Vector2::new(p[0], p[1]);
            [q.x, q.y]
        })
        .collect();
    let (at_x, at_gx) = (sampler(points), sampler(&moved));
    let (out, inp, n) = (rep_out.size(), rep_in.size(), points.len());
    let (ro, ri) = (rep_out.matrix(g), rep_in.matrix(g));
    let mut err = 0.0f64;
    for b in 0..dim {
        for p in 0..n {
            let get = |v: &[f64], o: usize, i: usize| v[((b * out + o) * inp + i) * n + p];
            let kx = DMatrix::from_fn(out, inp, |o, i| get(&at_x, o, i));
            let kgx = DMatrix::from_fn(out, inp, |o, i| get(&at_gx, o, i));
            err = err.max((kgx - &ro * &kx * ri.transpose()).amax());
        }
    }
    err
}

/// escnn's `normalize_basis` followed by its drop of elements that vanish on the grid.
fn normalise(
    mut el: BasisElement,
    grid: &[[f64; 2]],
    out_irrep_dim: usize,
) -> Option<BasisElement> {
    let ss: f64 = grid.iter().map(|&p| el.eval(p).norm_squared()).sum();
    let mut n = ss / out_irrep_dim as f64;
    if n < 1e-15 {
        n = 0.0;
    }
    let mut norm = n.sqrt();
    if norm < 1e-6 {
        norm = 1.0;
    }
    el.cos /= norm;
    el.sin /= norm;
    (ss / (norm * norm) > 1e-2).then_some(el)
}

#[derive(Clone, PartialEq, Eq, Hash)]
struct CacheKey {
    group: crate::group::Group,
    irreps: (Vec<IrrepId>, Vec<IrrepId>),
    q: (Vec<u64>, Vec<u64>),
    kernel_size: usize,
    dilation: usize,
    rings: Option<Vec<u64>>,
    sigma: Option<Vec<u64>>,
    cutoff: (u8, Vec<u64>),
}

impl CacheKey {
    fn new(ri: &Representation, ro: &Representation, kernel_size: usize, c: &BasisConfig) -> Self {
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<u64>>();
        let cutoff = match &c.cutoff {
            FrequencyCutoff::Escnn => (0, vec![]),
            FrequencyCutoff::Linear(f) => (1, bits(&[*f])),
            FrequencyCutoff::Constant(f) => (2, bits(&[*f])),
            FrequencyCutoff::PerRing(v) => (3, bits(v)),
        };
        CacheKey {
            group: ri.group(),
            irreps: (ri.irreps().to_vec(), ro.irreps().to_vec()),
            q: (bits(ri.change_of_basis().as_slice()), bits(ro.change_of_basis().as_slice())),
            kernel_size,
            dilation: c.dilation,
            rings: c.rings.as_deref().map(bits),
            sigma: c.sigma.as_deref().map(bits),
            cutoff,
        }
    }
}
