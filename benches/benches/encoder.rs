//! The paper's C8 equivariant encoder (1.33 M parameters, 3x76x76) on the CPU backend (flex):
//! a training step (forward + backward) at batch 64 and inference of one image through
//! the equivariant modules, through the exported plain-burn form (filters expanded once) and
//! through the prepared export (its 3x3 layers' Winograd filters transformed once as well), in
//! f32 and with bfloat16 products.
//! The `peers` bench times the same workloads against e2cnn + PyTorch in one run.

use std::time::Duration;

use burn::tensor::{Device, Distribution, Tensor};
use criterion::{criterion_group, criterion_main, Criterion};
use equi_nn::encoder::{EquiResNetEncoderConfig, ImageEncoder};
use equi_nn::kernels::HostWeights;

fn bench(c: &mut Criterion) {
    equi_nn::kernels::keep_freed_memory();
    let dev = Device::flex();
    dev.seed(0);
    let enc = EquiResNetEncoderConfig::new().init(&dev).unwrap();
    let one = Tensor::<4>::random([1, 3, 76, 76], Distribution::Default, &dev);
    let mut g = c.benchmark_group("equi_encoder_c8_76");
    g.sample_size(10).measurement_time(Duration::from_secs(10));
    g.bench_function("inference_batch1_modules", |b| {
        b.iter(|| enc.encode(one.clone()).unwrap().into_data())
    });
    let exported = enc.export();
    g.bench_function("inference_batch1_exported", |b| {
        b.iter(|| exported.forward(one.clone()).into_data())
    });
    let prepared = exported.prepare();
    g.bench_function("inference_batch1_prepared", |b| {
        b.iter(|| prepared.forward(one.clone()).into_data())
    });
    let bf16 = exported.prepare().with_host_weights(HostWeights::Bf16);
    g.bench_function("inference_batch1_prepared_bf16", |b| {
        b.iter(|| bf16.forward(one.clone()).into_data())
    });

    let ad = dev.clone().autodiff();
    let train = EquiResNetEncoderConfig::new().init(&ad).unwrap();
    let batch = Tensor::<4>::random([64, 3, 76, 76], Distribution::Default, &ad);
    g.measurement_time(Duration::from_secs(60));
    g.bench_function("train_step_batch64_forward_backward", |b| {
        b.iter(|| {
            let y = train.encode(batch.clone()).unwrap();
            let grads = y.powf_scalar(2.0).mean().backward();
            std::hint::black_box(grads);
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
