//! escnn's generalized He initialisation, as plain statistics.
//!
//! For a weight `w` attached to a basis element from input irrep type `tau` to the output irrep
//! at (layer-wide) position `o`: `std(w) = 1 / sqrt(T(o) c(tau, o))`, where `T(o)` is the number
//! of distinct input irrep types that reach `o` and `c(tau, o)` the number of basis elements
//! (over all input fields) from type `tau` to `o` (escnn `generalized_he_init`).

use std::collections::{HashMap, HashSet};

use crate::irrep::IrrepId;

/// The standard deviation of each weight, given for each weight its input irrep type and the
/// layer-wide position of its output irrep.
pub fn generalized_he_std(weights: &[(IrrepId, usize)]) -> Vec<f64> {
    let mut types: HashMap<usize, HashSet<IrrepId>> = HashMap::new();
    let mut count: HashMap<(IrrepId, usize), usize> = HashMap::new();
    for &(tau, o) in weights {
        types.entry(o).or_default().insert(tau);
        *count.entry((tau, o)).or_default() += 1;
    }
    weights
        .iter()
        .map(|&(tau, o)| 1.0 / ((types[&o].len() * count[&(tau, o)]) as f64).sqrt())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_types_and_elements_per_output_irrep() {
        let t = IrrepId::TRIVIAL;
        let p1 = IrrepId::cyclic(1);
        // Output irrep 0 is reached by 2 trivial elements and 1 psi_1 element; output 1 by
        // 4 trivial elements.
        let w = [(t, 0), (t, 0), (p1, 0), (t, 1), (t, 1), (t, 1), (t, 1)];
        let s = generalized_he_std(&w);
        assert!((s[0] - 1.0 / 4f64.sqrt()).abs() < 1e-15);
        assert!((s[2] - 1.0 / 2f64.sqrt()).abs() < 1e-15);
        assert!((s[3] - 0.5).abs() < 1e-15);
    }
}
