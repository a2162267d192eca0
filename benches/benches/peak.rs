//! The CPU's multiply-add peak, the ceiling of every product in the other benches: f32 fused
//! multiply-adds on 512- and 256-bit vectors and bf16 pair dot products (`vdpbf16ps`, two
//! products per f32 lane), on one thread and on two at once. Each call runs 12 independent
//! accumulator chains (more than an FMA's latency times its issue rate), so it measures issue
//! throughput; criterion's `thrpt` line is then floating-point operations per second (a
//! multiply-add counts 2). Functions the CPU lacks are skipped.
//!
//! `cargo bench --bench peak`

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    /// Independent accumulator chains per call.
    pub const CHAINS: usize = 12;

    /// `iters x CHAINS` 512-bit f32 FMAs (16 lanes each); returns a sum so nothing is elided.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn fma512(iters: usize) -> f32 {
        let (b, c) = (_mm512_set1_ps(0.999_999), _mm512_set1_ps(1e-8));
        let mut acc = [_mm512_set1_ps(1.0); CHAINS];
        for _ in 0..iters {
            for a in acc.iter_mut() {
                *a = _mm512_fmadd_ps(*a, b, c);
            }
        }
        acc.iter().map(|&a| _mm512_reduce_add_ps(a)).sum()
    }

    /// `iters x CHAINS` 256-bit f32 FMAs (8 lanes each).
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn fma256(iters: usize) -> f32 {
        let (b, c) = (_mm256_set1_ps(0.999_999), _mm256_set1_ps(1e-8));
        let mut acc = [_mm256_set1_ps(1.0); CHAINS];
        for _ in 0..iters {
            for a in acc.iter_mut() {
                *a = _mm256_fmadd_ps(*a, b, c);
            }
        }
        let mut lanes = [0f32; 8];
        acc.iter()
            .map(|&a| {
                _mm256_storeu_ps(lanes.as_mut_ptr(), a);
                lanes.iter().sum::<f32>()
            })
            .sum()
    }

    /// `iters x CHAINS` 512-bit bf16 pair dot products (32 multiply-adds each, f32 sums).
    #[target_feature(enable = "avx512f,avx512bf16")]
    pub unsafe fn dpbf16(iters: usize) -> f32 {
        let b = _mm512_cvtne2ps_pbh(_mm512_set1_ps(1e-3), _mm512_set1_ps(-1e-3));
        let mut acc = [_mm512_set1_ps(1.0); CHAINS];
        for _ in 0..iters {
            for a in acc.iter_mut() {
                *a = _mm512_dpbf16_ps(*a, b, b);
            }
        }
        acc.iter().map(|&a| _mm512_reduce_add_ps(a)).sum()
    }
}

#[cfg(target_arch = "x86_64")]
fn bench(c: &mut criterion::Criterion) {
    use criterion::Throughput;
    use std::hint::black_box;
    use x86::*;
    const ITERS: usize = 1 << 20;
    // (name, available, multiply-adds per instruction, kernel)
    type Kernel = unsafe fn(usize) -> f32;
    let kernels: [(&str, bool, usize, Kernel); 3] = [
        ("f32_fma_512", is_x86_feature_detected!("avx512f"), 16, fma512),
        (
            "f32_fma_256",
            is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"),
            8,
            fma256,
        ),
        (
            "bf16_dot_512",
            is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("avx512bf16"),
            32,
            dpbf16,
        ),
    ];
    let mut g = c.benchmark_group("peak");
    for (name, available, macs, kernel) in kernels {
        if !available {
            eprintln!("peak/{name}: skipped, this CPU lacks it");
            continue;
        }
        let flops = (2 * macs * CHAINS * ITERS) as u64;
        // SAFETY: `available` checked the CPU features the kernel is compiled for.
        let run = move || unsafe { kernel(black_box(ITERS)) };
        g.throughput(Throughput::Elements(flops));
        g.bench_function(format!("{name}_1_thread"), |b| b.iter(run));
        g.throughput(Throughput::Elements(2 * flops));
        g.bench_function(format!("{name}_2_threads"), |b| {
            b.iter(|| std::thread::scope(|s| [s.spawn(run), s.spawn(run)].map(|h| h.join())))
        });
    }
    g.finish();
}

#[cfg(not(target_arch = "x86_64"))]
fn bench(_: &mut criterion::Criterion) {
    eprintln!("peak: x86-64 only");
}

criterion::criterion_group!(benches, bench);
criterion::criterion_main!(benches);
