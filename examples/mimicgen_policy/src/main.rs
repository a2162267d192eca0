//! mimicgen_policy: the flagship program of equi.
//!
//! Training and closed-loop evaluation land with the simulator, dataset and policy issues.
//! What runs today: `mimicgen_policy inspect [N]` reports the steerable bases and parameter
//! count of the paper's C_N equivariant encoder (DESIGN.md section 6), computed from equi-core.

use std::process::ExitCode;

use equi_core::basis::{BasisConfig, KernelBasis};
use equi_core::{Group, Representation};

/// One R2Conv of the paper's encoder: input fields, output fields, kernel size, bias.
struct Conv {
    name: String,
    fields_in: usize,
    fields_out: usize,
    kernel: usize,
    trivial_in: bool,
    bias: bool,
}

/// The R2Convs of the paper's encoder (stem k5 3 -> 8, residual blocks 8-16-32-64, head k3 -> 128).
fn encoder_convs() -> Vec<Conv> {
    let conv = |name: String, i, o, k, bias| Conv {
        name,
        fields_in: i,
        fields_out: o,
        kernel: k,
        trivial_in: false,
        bias,
    };
    let mut convs = vec![Conv {
        name: "stem".into(),
        fields_in: 3,
        fields_out: 8,
        kernel: 5,
        trivial_in: true,
        bias: true,
    }];
    let mut width = 8;
    for (stage, out) in [8, 16, 32, 64].into_iter().enumerate() {
        for block in 0..2 {
            let name = format!("stage{stage}.block{block}");
            convs.push(conv(format!("{name}.conv1"), width, out, 3, true));
            convs.push(conv(format!("{name}.conv2"), out, out, 3, true));
            if width != out {
                convs.push(conv(format!("{name}.skip"), width, out, 1, false));
            }
            width = out;
        }
    }
    convs.push(conv("head".into(), 64, 128, 3, true));
    convs
}

/// Learnable parameters of each conv: fields_out * fields_in * basis dim (+ one bias per
/// output regular field, its single trivial irrep).
fn encoder_parameters(group: Group) -> equi_core::Result<Vec<(String, usize, usize)>> {
    let cfg = BasisConfig::default();
    let reg = Representation::regular(group);
    let triv = Representation::trivial(group);
    encoder_convs()
        .into_iter()
        .map(|c| {
            let rep_in = if c.trivial_in { &triv } else { &reg };
            let basis = KernelBasis::r2(rep_in, &reg, c.kernel, &cfg)?;
            let bias = if c.bias { c.fields_out * reg.bias_expansion().ncols() } else { 0 };
            Ok((c.name, basis.dim(), c.fields_out * c.fields_in * basis.dim() + bias))
        })
        .collect()
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.first().map(String::as_str) {
        Some("inspect") => {
            let n = match args.get(1).map(|s| s.parse::<usize>()) {
                None => 8,
                Some(Ok(n)) => n,
                Some(Err(_)) => {
                    eprintln!("error: group order '{}' is not a number", args[1]);
                    return ExitCode::from(2);
                }
            };
            let group = match Group::cyclic(n) {
                Ok(g) => g,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            };
            let start = std::time::Instant::now();
            let rows = match encoder_parameters(group) {
                Ok(r) => r,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(1);
                }
            };
            println!(
                "paper equivariant encoder on {group} (regular fields), bases built in {:.1} ms",
                start.elapsed().as_secs_f64() * 1e3
            );
            println!("{:<22} {:>10} {:>12}", "layer", "basis dim", "parameters");
            for (name, dim, params) in &rows {
                println!("{name:<22} {dim:>10} {params:>12}");
            }
            println!("{:<22} {:>10} {:>12}", "total", "", rows.iter().map(|r| r.2).sum::<usize>());
            ExitCode::SUCCESS
        }
        _ => {
            eprintln!(
                "usage: mimicgen_policy inspect [N]\n\n  inspect [N]  basis sizes and parameter count of the paper's C_N \
                 equivariant encoder (default N = 8)\n\ntrain / eval / run are not built yet: they arrive with the \
                 simulator, dataset and policy issues."
            );
            ExitCode::from(2)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_encoder_has_escnn_parameter_count() {
        let rows = encoder_parameters(Group::cyclic(8).unwrap()).unwrap();
        assert_eq!(rows.iter().map(|r| r.2).sum::<usize>(), 1_331_056);
        assert_eq!(rows[0].1, 11);
        assert_eq!(rows.len(), 1 + 16 + 3 + 1);
    }
}
