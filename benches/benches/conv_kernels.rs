//! The 3x3 convolution kernels side by side on the layers they serve: Winograd (its filters
//! transformed per call in the tiling `Tiling::for_output` picks, or once as a prepared layer
//! does: F(2x2, 3x3) and F(4x4, 3x3) with f32 products, F(2x2, 3x3) with bfloat16 ones on
//! AVX512-BF16) against the im2col path, and the filter gradient both ways, on the paper encoder's
//! blocks at batch 1 (76 px input: 72, 36, 18 and 9 px maps of 64-512 channels) and at batch
//! 64, the FA8 ResNet-18's stride-1 blocks (8 rotated 76 px images, and 512 in a training batch
//! of 64) and the CPU preset's at batch 16 (40 px input). Group `conv_patch`: the layers outside
//! Winograd that bfloat16 products pair along their kernel rows (FA8's 7x7 stem and stride-2
//! 3x3 layers, the paper encoder's 5x5 stem), im2col against [`PatchPairs`].

use burn::tensor::ops::ConvOptions;
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use equi_nn::kernels::patch_bf16::PatchPairs;
use equi_nn::kernels::{tiled_conv, weight_grad, winograd};

fn values(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
    (0..n)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 40) as f32 / (1u64 << 24) as f32 - 0.5
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    equi_nn::kernels::keep_freed_memory();
    let options = ConvOptions::new([1; 2], [1; 2], [1; 2], 1);
    let layers = [
        ("paper_b1_72px_64ch", [1, 64, 72, 72], 64),
        ("paper_b1_36px_128ch", [1, 128, 36, 36], 128),
        ("paper_b1_18px_256ch", [1, 256, 18, 18], 256),
        ("paper_b1_9px_512ch", [1, 512, 9, 9], 512),
        ("paper_b64_72px_64ch", [64, 64, 72, 72], 64),
        ("paper_b64_9px_512ch", [64, 512, 9, 9], 512),
        ("fa8_19px_64ch", [8, 64, 19, 19], 64),
        ("fa8_10px_128ch", [8, 128, 10, 10], 128),
        ("fa8_5px_256ch", [8, 256, 5, 5], 256),
        ("fa8_3px_512ch", [8, 512, 3, 3], 512),
        ("fa8_b64_5px_256ch", [512, 256, 5, 5], 256),
        ("fa8_b64_3px_512ch", [512, 512, 3, 3], 512),
        ("cpu_b16_9px_128ch", [16, 128, 9, 9], 128),
    ];
    let mut g = c.benchmark_group("conv3x3");
    g.sample_size(10);
    for (name, xs, c_out) in layers {
        let ws = [c_out, xs[1], 3, 3];
        let x = values(xs.iter().product(), 1);
        let w = values(ws.iter().product(), 2);
        assert!(
            winograd::applies(xs, ws, &options) && tiled_conv::takes_tiled_path(xs, ws, &options)
        );
        g.bench_with_input(BenchmarkId::new("winograd", name), &(), |b, _| {
            b.iter(|| winograd::conv2d(&x, xs, &w, ws, None, &options))
        });
        let filters = winograd::Filters::tiled(&w, ws, winograd::Tiling::F2x2);
        g.bench_with_input(BenchmarkId::new("winograd_prepared_f2x2", name), &(), |b, _| {
            b.iter(|| winograd::conv2d_with(&x, xs, &filters, None, &options))
        });
        let filters = winograd::Filters::tiled(&w, ws, winograd::Tiling::F4x4);
        g.bench_with_input(BenchmarkId::new("winograd_prepared_f4x4", name), &(), |b, _| {
            b.iter(|| winograd::conv2d_with(&x, xs, &filters, None, &options))
        });
        if let Some(filters) = winograd::Filters::bf16(&w, ws) {
            g.bench_with_input(BenchmarkId::new("winograd_prepared_bf16", name), &(), |b, _| {
                b.iter(|| winograd::conv2d_with(&x, xs, &filters, None, &options))
            });
        }
        g.bench_with_input(BenchmarkId::new("im2col", name), &(), |b, _| {
            b.iter(|| tiled_conv::conv2d(&x, xs, &w, ws, None, &options))
        });
        if PatchPairs::applies(ws, &options) {
            let pairs = PatchPairs::new(&w, ws, None, &options);
            g.bench_with_input(BenchmarkId::new("patch_pairs_bf16", name), &(), |b, _| {
                b.iter(|| pairs.conv2d(&x, xs))
            });
        }
        let dy = values(xs[0] * c_out * xs[2] * xs[3], 3);
        let dys = [xs[0], c_out, xs[2], xs[3]];
        g.bench_with_input(BenchmarkId::new("weight_grad_im2col", name), &(), |b, _| {
            b.iter(|| weight_grad::conv2d_weight_grad(&x, xs, &dy, dys, ws, &options))
        });
        g.bench_with_input(BenchmarkId::new("weight_grad_winograd", name), &(), |b, _| {
            b.iter(|| winograd::conv2d_weight_grad(&x, xs, &dy, dys, &options))
        });
    }
    g.finish();
    let layers = [
        ("fa8_stem_76px_7x7_s2", [8, 3, 76, 76], 64, 7, 2, 3),
        ("fa8_19px_64_128_s2", [8, 64, 19, 19], 128, 3, 2, 1),
        ("fa8_10px_128_256_s2", [8, 128, 10, 10], 256, 3, 2, 1),
        ("fa8_5px_256_512_s2", [8, 256, 5, 5], 512, 3, 2, 1),
        ("paper_stem_76px_5x5", [1, 3, 76, 76], 64, 5, 1, 0),
    ];
    let mut g = c.benchmark_group("conv_patch");
    g.sample_size(10);
    for (name, xs, c_out, k, s, p) in layers {
        let ws = [c_out, xs[1], k, k];
        let options = ConvOptions::new([s; 2], [p; 2], [1; 2], 1);
        let x = values(xs.iter().product(), 1);
        let w = values(ws.iter().product(), 2);
        assert!(tiled_conv::takes_tiled_path(xs, ws, &options));
        g.bench_with_input(BenchmarkId::new("im2col", name), &(), |b, _| {
            b.iter(|| tiled_conv::conv2d(&x, xs, &w, ws, None, &options))
        });
        if PatchPairs::applies(ws, &options) {
            let pairs = PatchPairs::new(&w, ws, None, &options);
            g.bench_with_input(BenchmarkId::new("patch_pairs_bf16", name), &(), |b, _| {
                b.iter(|| pairs.conv2d(&x, xs))
            });
        }
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
