//! Sampling parameters of steerable kernel bases, with escnn's defaults
//! (`compute_basis_params`): ring radii, Gaussian widths and the per-ring frequency cutoff.

use crate::error::{EquiError, Result};

/// The maximum angular frequency allowed on a ring, as a function of its radius.
#[derive(Clone, Debug, PartialEq)]
pub enum FrequencyCutoff {
    /// escnn's default (`_manual_fco1` with `max_radius = k // 2`): 0 at r = 0, otherwise
    /// `min(2r, 2 if r == max_radius else 2r - ((r + 1) mod 2))`.
    Escnn,
    /// `factor * r` (escnn's `frequencies_cutoff=<float>`).
    Linear(f64),
    /// The same maximum frequency on every ring (still 0 at r = 0).
    Constant(f64),
    /// One cutoff per ring, in ring order.
    PerRing(Vec<f64>),
}

/// How to sample a steerable kernel basis on the pixel grid.
#[derive(Clone, Debug, PartialEq)]
pub struct BasisConfig {
    /// Dilation of the grid (and of the default ring radii).
    pub dilation: usize,
    /// Ring radii; `None`: `linspace(0, (k-1)//2, ceil(k/2)) * dilation`.
    pub rings: Option<Vec<f64>>,
    /// Gaussian width per ring; `None`: 0.6, 0.4 on the last ring, 0.005 on a ring at r = 0.
    pub sigma: Option<Vec<f64>>,
    /// The frequency cutoff policy.
    pub cutoff: FrequencyCutoff,
}

impl Default for BasisConfig {
    fn default() -> Self {
        Self { dilation: 1, rings: None, sigma: None, cutoff: FrequencyCutoff::Escnn }
    }
}

/// One resolved ring: radius, Gaussian width and maximum frequency.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ring {
    /// Radius in pixels (dilated).
    pub radius: f64,
    /// Gaussian width of the radial profile `exp(-(|x| - radius)^2 / (2 sigma^2))`.
    pub sigma: f64,
    /// The largest angular frequency kept on this ring.
    pub max_frequency: f64,
}

impl BasisConfig {
    /// With a dilation.
    pub fn with_dilation(mut self, dilation: usize) -> Self {
        self.dilation = dilation;
        self
    }

    /// With explicit ring radii.
    pub fn with_rings(mut self, rings: Vec<f64>) -> Self {
        self.rings = Some(rings);
        self
    }

    /// With explicit Gaussian widths (one per ring).
    pub fn with_sigma(mut self, sigma: Vec<f64>) -> Self {
        self.sigma = Some(sigma);
        self
    }

    /// With a frequency cutoff policy.
    pub fn with_cutoff(mut self, cutoff: FrequencyCutoff) -> Self {
        self.cutoff = cutoff;
        self
    }

    /// The grid coordinates `(x, y)` of the `k x k` kernel, row-major (x = col - c, y = c - row,
    /// in dilated pixels, c the centre).
    pub fn grid(&self, kernel_size: usize) -> Vec<[f64; 2]> {
        let d = self.dilation as f64;
        let c = d * (kernel_size as f64 - 1.0) / 2.0;
        let mut pts = Vec::with_capacity(kernel_size * kernel_size);
        for row in 0..kernel_size {
            for col in 0..kernel_size {
                pts.push([col as f64 * d - c, c - row as f64 * d]);
            }
        }
        pts
    }

    /// Validates the parameters and resolves the rings for a kernel size.
    pub fn rings(&self, kernel_size: usize) -> Result<Vec<Ring>> {
        let bad = |m: String| Err(EquiError::InvalidBasisConfig(m));
        if kernel_size == 0 {
            return bad("kernel size 0: the kernel needs at least one pixel".into());
        }
        if self.dilation == 0 {
            return bad("dilation 0: the dilation must be >= 1".into());
        }
        let d = self.dilation as f64;
        let radii = match &self.rings {
            Some(r) => r.clone(),
            None => {
                let n = kernel_size.div_ceil(2);
                let last = ((kernel_size - 1) / 2) as f64;
                (0..n)
                    .map(|i| if n == 1 { 0.0 } else { last * i as f64 / (n - 1) as f64 } * d)
                    .collect()
            }
        };
        if radii.is_empty() {
            return bad("no rings: at least one ring radius is needed".into());
        }
        let max_radius =
            self.grid(kernel_size).iter().map(|p| p[0].hypot(p[1])).fold(0.0, f64::max);
        for (i, &r) in radii.iter().enumerate() {
            if !r.is_finite() || r < 0.0 || r > max_radius + 1e-12 {
                return bad(format!(
                    "ring {i} has radius {r}, outside [0, {max_radius:.3}] for kernel size {kernel_size}"
                ));
            }
        }
        let sigma = match &self.sigma {
            Some(s) if s.len() == 1 => vec![s[0]; radii.len()],
            Some(s) if s.len() == radii.len() => s.clone(),
            Some(s) => {
                return bad(format!(
                    "{} sigmas for {} rings: give one, or one per ring",
                    s.len(),
                    radii.len()
                ))
            }
            None => {
                let mut s = vec![0.6; radii.len()];
                *s.last_mut().expect("at least one ring") = 0.4;
                for (si, &r) in s.iter_mut().zip(&radii) {
                    if r == 0.0 {
                        *si = 0.005;
                    }
                }
                s
            }
        };
        for (i, &s) in sigma.iter().enumerate() {
            if !(s.is_finite() && s > 0.0) {
                return bad(format!("ring {i} has sigma {s}: it must be finite and > 0"));
            }
        }
        let max_r = (kernel_size / 2) as f64;
        let cutoffs: Vec<f64> = match &self.cutoff {
            FrequencyCutoff::Escnn => radii
                .iter()
                .map(|&r| {
                    if r == 0.0 {
                        0.0
                    } else {
                        let other =
                            if r == max_r { 2.0 } else { 2.0 * r - (r + 1.0).rem_euclid(2.0) };
                        (2.0 * r).min(other)
                    }
                })
                .collect(),
            FrequencyCutoff::Linear(f) => radii.iter().map(|&r| f * r).collect(),
            FrequencyCutoff::Constant(c) => {
                radii.iter().map(|&r| if r == 0.0 { 0.0 } else { *c }).collect()
            }
            FrequencyCutoff::PerRing(c) if c.len() == radii.len() => c.clone(),
            FrequencyCutoff::PerRing(c) => {
                return bad(format!("{} frequency cutoffs for {} rings", c.len(), radii.len()))
            }
        };
        for (i, &c) in cutoffs.iter().enumerate() {
            if !c.is_finite() || c < 0.0 {
                return bad(format!(
                    "ring {i} has frequency cutoff {c}: it must be finite and >= 0"
                ));
            }
        }
        Ok(radii
            .iter()
            .zip(&sigma)
            .zip(&cutoffs)
            .map(|((&radius, &sigma), &max_frequency)| Ring { radius, sigma, max_frequency })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cutoffs(k: usize) -> Vec<f64> {
        BasisConfig::default().rings(k).unwrap().iter().map(|r| r.max_frequency).collect()
    }

    #[test]
    fn escnn_defaults() {
        assert_eq!(cutoffs(3), vec![0.0, 2.0]);
        assert_eq!(cutoffs(5), vec![0.0, 2.0, 2.0]);
        assert_eq!(cutoffs(7), vec![0.0, 2.0, 3.0, 2.0]);
        assert_eq!(cutoffs(9), vec![0.0, 2.0, 3.0, 6.0, 2.0]);
        let rings = BasisConfig::default().rings(5).unwrap();
        let radii: Vec<f64> = rings.iter().map(|r| r.radius).collect();
        let sigma: Vec<f64> = rings.iter().map(|r| r.sigma).collect();
        assert_eq!(radii, vec![0.0, 1.0, 2.0]);
        assert_eq!(sigma, vec![0.005, 0.6, 0.4]);
        let one = BasisConfig::default().rings(1).unwrap();
        assert_eq!(one, vec![Ring { radius: 0.0, sigma: 0.005, max_frequency: 0.0 }]);
        // Dilation scales radii and the grid.
        let dil = BasisConfig::default().with_dilation(2);
        assert_eq!(dil.rings(3).unwrap()[1].radius, 2.0);
        assert_eq!(dil.grid(3)[0], [-2.0, 2.0]);
    }

    #[test]
    fn grid_follows_escnn_coordinates() {
        let g = BasisConfig::default().grid(3);
        // Row 0 is the top (y = +1), column 0 the left (x = -1).
        assert_eq!(g[0], [-1.0, 1.0]);
        assert_eq!(g[2], [1.0, 1.0]);
        assert_eq!(g[4], [0.0, 0.0]);
        assert_eq!(g[8], [1.0, -1.0]);
    }

    #[test]
    fn invalid_parameters_are_errors() {
        let c = BasisConfig::default();
        assert!(c.rings(0).unwrap_err().to_string().contains("kernel size 0"));
        let e = c.clone().with_dilation(0).rings(3).unwrap_err();
        assert!(e.to_string().contains("dilation 0"), "{e}");
        let e = c.clone().with_rings(vec![0.0, 5.0]).rings(3).unwrap_err();
        assert!(e.to_string().contains("ring 1 has radius 5"), "{e}");
        let e = c.clone().with_sigma(vec![0.1, 0.2, 0.3]).rings(3).unwrap_err();
        assert!(e.to_string().contains("3 sigmas for 2 rings"), "{e}");
        let e = c.clone().with_sigma(vec![-1.0]).rings(3).unwrap_err();
        assert!(e.to_string().contains("sigma -1"), "{e}");
        let e = c.with_cutoff(FrequencyCutoff::PerRing(vec![1.0])).rings(3).unwrap_err();
        assert!(e.to_string().contains("1 frequency cutoffs for 2 rings"), "{e}");
    }
}
