//! The CPU preset's training step, split: the C8 encoder alone and the whole denoising loss
//! (encoder + ConditionalUnet1d), forward + backward on flex at batch 8 (one of the preset's
//! two data-parallel parts of 16). The U-Net's share is the difference. On a 2-core 2.0 GHz
//! Xeon, beside a training run: encoder 0.32-0.48 s, whole loss 0.65-0.68 s, so the encoder is
//! about 60% of the gradient pass.

use std::time::Duration;

use burn::tensor::{Device, Distribution, Tensor};
use criterion::{criterion_group, criterion_main, Criterion};
use diffusion::policy::ObservationBatch;
use equi_nn::encoder::ImageEncoder;
use mimicgen_policy::config::{Preset, RunConfig};
use mimicgen_policy::dataset::sampler::proprio_dim;
use mimicgen_policy::policy::untrained;

fn bench(c: &mut Criterion) {
    equi_nn::kernels::keep_freed_memory();
    let config = RunConfig::preset(Preset::Cpu);
    let dev = Device::flex().autodiff();
    dev.seed(0);
    let policy = untrained(&config, &dev).unwrap();
    let (b, s) = (8, config.crop);
    let p = proprio_dim(config.proprio.representation());
    let obs = ObservationBatch {
        images: Tensor::random([b, 1, 3, s, s], Distribution::Uniform(-1.0, 1.0), &dev),
        proprio: Tensor::random([b, 1, p], Distribution::Uniform(-1.0, 1.0), &dev),
    };
    let actions = Tensor::<3>::random([b, config.horizon, 10], Distribution::Default, &dev);
    let noise = Tensor::<3>::random([b, config.horizon, 10], Distribution::Default, &dev);
    let steps: Vec<usize> = (0..b).map(|i| i * 12).collect();
    let mut g = c.benchmark_group("cpu_preset_train_step_batch8");
    g.sample_size(20).measurement_time(Duration::from_secs(20));
    let images = obs.images.clone().reshape([b, 3, s, s]);
    g.bench_function("encoder_forward_backward", |bench| {
        bench.iter(|| {
            let y = policy.encoder.encode(images.clone()).unwrap();
            std::hint::black_box(y.powf_scalar(2.0).mean().backward());
        })
    });
    g.bench_function("loss_forward_backward", |bench| {
        bench.iter(|| {
            let loss = policy.loss_with(&obs, actions.clone(), noise.clone(), &steps).unwrap();
            std::hint::black_box(loss.backward());
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
