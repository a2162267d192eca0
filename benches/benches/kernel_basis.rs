//! Building the steerable bases of the paper's C8 equivariant encoder.
//! escnn needs 5.4 s for the encoder's basis construction on the 2-core reference machine.

use criterion::{criterion_group, criterion_main, Criterion};
use equi_core::basis::{BasisConfig, KernelBasis};
use equi_core::{Group, Representation};

/// Every (rep_in, rep_out, kernel size) request of the encoder's R2Convs, one per layer.
fn encoder_requests() -> Vec<(Representation, Representation, usize)> {
    let c8 = Group::cyclic(8).unwrap();
    let (t, r) = (Representation::trivial(c8), Representation::regular(c8));
    let mut reqs = vec![(t, r.clone(), 5)];
    // 8 residual blocks of two k3 convs, 3 of them with a 1x1 skip, then the final k3 conv.
    for block in 0..8 {
        reqs.push((r.clone(), r.clone(), 3));
        reqs.push((r.clone(), r.clone(), 3));
        if block % 2 == 0 && block > 0 {
            reqs.push((r.clone(), r.clone(), 1));
        }
    }
    reqs.push((r.clone(), r, 3));
    reqs
}

fn bench(c: &mut Criterion) {
    equi_nn::kernels::keep_freed_memory();
    let cfg = BasisConfig::default();
    let reqs = encoder_requests();
    c.bench_function("encoder_bases_every_layer_uncached", |b| {
        b.iter(|| {
            for (ri, ro, k) in &reqs {
                std::hint::black_box(KernelBasis::build(ri, ro, *k, &cfg).unwrap());
            }
        })
    });
    c.bench_function("encoder_bases_cold_cache", |b| {
        // Distinct requests only: what the first construction of the encoder pays.
        let mut distinct = reqs.clone();
        distinct.dedup_by(|a, b| a.2 == b.2 && a.0 == b.0 && a.1 == b.1);
        distinct.sort_by_key(|r| (r.2, r.0.size()));
        distinct.dedup_by(|a, b| a.2 == b.2 && a.0 == b.0 && a.1 == b.1);
        b.iter(|| {
            for (ri, ro, k) in &distinct {
                std::hint::black_box(KernelBasis::build(ri, ro, *k, &cfg).unwrap());
            }
        })
    });
    c.bench_function("encoder_bases_cached", |b| {
        b.iter(|| {
            for (ri, ro, k) in &reqs {
                std::hint::black_box(KernelBasis::r2(ri, ro, *k, &cfg).unwrap());
            }
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
