//! Sampling one action chunk (batch 1, horizon 16, 10-D actions) with the paper's two U-Nets:
//! down_dims [512, 1024, 2048] with a 2066-D condition (Equi Enc; 307 M parameters in PyTorch)
//! and [256, 512, 1024] with 530 (pretrained encoders), DDPM-100 and DDIM-16.
//! The `peers` bench times the paper-size chunk against PyTorch in one run.
//!
//! `prepared`: [`ConditionalUnet1d::prepare`] once per chunk (weights laid out once, FiLM's
//! global half computed once, its step half tabulated), as `DiffusionPolicy` samples.
//! `plain`: `forward` per denoising step (everything redone each step), DDIM-16 only.

use std::time::Duration;

use burn::tensor::{Device, Distribution, Tensor};
use criterion::{criterion_group, criterion_main, Criterion};
use diffusion::scheduler::{DdimSchedulerConfig, DdpmSchedulerConfig};
use diffusion::unet::ConditionalUnet1dConfig;

fn bench(c: &mut Criterion) {
    equi_nn::kernels::keep_freed_memory();
    let dev = Device::flex();
    let mut g = c.benchmark_group("unet_sampling_batch1");
    g.sample_size(10).measurement_time(Duration::from_secs(20));
    for (name, dims, cond) in [
        ("512-1024-2048", vec![512, 1024, 2048], 2066),
        ("256-512-1024", vec![256, 512, 1024], 530),
    ] {
        let unet = ConditionalUnet1dConfig::new(10)
            .with_global_cond_dim(cond)
            .with_down_dims(dims)
            .init(&dev)
            .unwrap();
        let ddpm = DdpmSchedulerConfig::new().init().unwrap();
        let ddim = DdimSchedulerConfig::new().init(16).unwrap();
        let cond_t = Tensor::<2>::random([1, cond], Distribution::Default, &dev);
        let noise = || Tensor::<3>::random([1, 16, 10], Distribution::Normal(0.0, 1.0), &dev);
        g.bench_function(format!("{name}_ddpm100_prepared"), |b| {
            b.iter(|| {
                let net = unet.prepare(ddpm.timesteps(), Some(cond_t.clone())).unwrap();
                let mut x = noise();
                for &t in ddpm.timesteps() {
                    let eps = net.forward(x.clone(), t).unwrap();
                    x = ddpm.step(eps, t, x, None).unwrap().prev_sample;
                }
                x.into_data()
            })
        });
        g.bench_function(format!("{name}_ddim16_prepared"), |b| {
            b.iter(|| {
                let net = unet.prepare(ddim.timesteps(), Some(cond_t.clone())).unwrap();
                let mut x = noise();
                for &t in ddim.timesteps() {
                    let eps = net.forward(x.clone(), t).unwrap();
                    x = ddim.step(eps, t, x, 0.0, None).unwrap().prev_sample;
                }
                x.into_data()
            })
        });
        g.bench_function(format!("{name}_ddim16_plain"), |b| {
            b.iter(|| {
                let mut x = noise();
                for &t in ddim.timesteps() {
                    let eps = unet.forward(x.clone(), &[t as f32], Some(cond_t.clone())).unwrap();
                    x = ddim.step(eps, t, x, 0.0, None).unwrap().prev_sample;
                }
                x.into_data()
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
