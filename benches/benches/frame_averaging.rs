//! The paper's Pretrain + FA encoder on the CPU backend (flex): ResNet-18 trunk (GroupNorm)
//! over the 8 rotations of a 76x76 crop, AttentionPool2d, regular Frame Averaging; inference
//! also with the trunk's convolutions prepared (`PretrainedFaEncoder::prepare`; f32 and
//! bfloat16 products), the rotated
//! copies and the attention pooling around the trunk, that trunk alone on 8 images, and its
//! prepared layers that Winograd does not take (the 7x7 stem, the stride-2 3x3 and 1x1 layers)
//! on their 8-image inputs; the stem's max pool in a training step, ours beside burn's.
//! The `peers` bench times the same workloads against PyTorch in one run.

use std::time::Duration;

use burn::nn::conv::Conv2dConfig;
use burn::nn::PaddingConfig2d;
use burn::tensor::ops::MaxPoolOptions;
use burn::tensor::{Device, Distribution, Tensor};
use criterion::{criterion_group, criterion_main, Criterion};
use equi_nn::encoder::{ImageEncoder, PretrainedFaEncoderConfig, ResNetConfig};
use equi_nn::kernels::{HostWeights, PreparedConvs};

/// A max pooling, as `equi_nn::kernels::max_pool2d` and burn's `max_pool2d` are.
type Pool = fn(Tensor<4>, MaxPoolOptions<2>) -> Tensor<4>;

fn bench(c: &mut Criterion) {
    equi_nn::kernels::keep_freed_memory();
    let dev = Device::flex();
    dev.seed(0);
    let enc = PretrainedFaEncoderConfig::new().init(&dev).unwrap();
    let one = Tensor::<4>::random([1, 3, 84, 84], Distribution::Default, &dev);
    let mut g = c.benchmark_group("pretrain_fa_resnet18_c8_76");
    g.sample_size(10).measurement_time(Duration::from_secs(10));
    g.bench_function("inference_one_observation", |b| {
        b.iter(|| enc.encode(one.clone()).unwrap().into_data())
    });
    let prepared = enc.prepare();
    g.bench_function("inference_one_observation_prepared", |b| {
        b.iter(|| prepared.encode(one.clone()).unwrap().into_data())
    });
    let bf16 = enc.prepare().with_host_weights(HostWeights::Bf16);
    g.bench_function("inference_one_observation_prepared_bf16", |b| {
        b.iter(|| bf16.encode(one.clone()).unwrap().into_data())
    });
    // The two steps around the trunk: the 8 rotated copies of a crop, the pooling of their maps.
    let crop = Tensor::<4>::random([1, 3, 76, 76], Distribution::Default, &dev);
    g.bench_function("copies_8_rotations", |b| b.iter(|| enc.fa.copies(crop.clone()).into_data()));
    let maps = Tensor::<4>::random([8, 512, 3, 3], Distribution::Default, &dev);
    let attention = enc.fa.inner.attention.as_ref().expect("the default pooling");
    g.bench_function("attention_pool_8_maps", |b| {
        b.iter(|| attention.forward(maps.clone()).unwrap().into_data())
    });
    // The trunk alone on the 8 rotated copies, the PyTorch peer's workload.
    let copies = Tensor::<4>::random([8, 3, 76, 76], Distribution::Default, &dev);
    let resnet = ResNetConfig::group_norm_trunk(64, [2, 2, 2, 2]).init(&dev).unwrap();
    let convs = resnet.prepare();
    g.bench_function("trunk_8_images_prepared", |b| {
        b.iter(|| resnet.prepared_trunk(&convs, copies.clone()).into_data())
    });
    let bf16 = resnet.prepare().with_host_weights(HostWeights::Bf16);
    g.bench_function("trunk_8_images_prepared_bf16", |b| {
        b.iter(|| resnet.prepared_trunk(&bf16, copies.clone()).into_data())
    });
    {
        // (name, input, output channels, kernel, stride, padding).
        let shapes = [
            ("stem", [8, 3, 76, 76], 64, 7, 2, 3),
            ("s2_64_128", [8, 64, 19, 19], 128, 3, 2, 1),
            ("s2_128_256", [8, 128, 10, 10], 256, 3, 2, 1),
            ("s2_256_512", [8, 256, 5, 5], 512, 3, 2, 1),
            ("ds_64_128", [8, 64, 19, 19], 128, 1, 2, 0),
            ("ds_128_256", [8, 128, 10, 10], 256, 1, 2, 0),
            ("ds_256_512", [8, 256, 5, 5], 512, 1, 2, 0),
        ];
        for (name, xs, co, k, st, p) in shapes {
            let conv = Conv2dConfig::new([xs[1], co], [k, k])
                .with_stride([st, st])
                .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
                .with_bias(false)
                .init(&dev);
            let prepared = PreparedConvs::new([&conv]);
            let x = Tensor::<4>::random(xs, Distribution::Default, &dev);
            g.bench_function(format!("layer_{name}"), |b| {
                b.iter(|| prepared.forward(&conv, x.clone()).into_data())
            });
        }
    }
    let ad = dev.clone().autodiff();
    // The stem's 3x3 stride-2 max pool in a training step at batch 64 (512 images of 64 x 38 x
    // 38), forward and input gradient: ours and burn's, side by side.
    let pool = MaxPoolOptions::new([3, 3]).with_stride([2, 2]).with_padding([1, 1]);
    let pools: [(&str, Pool); 2] =
        [("ours", equi_nn::kernels::max_pool2d), ("burn", burn::tensor::module::max_pool2d)];
    for (name, f) in pools {
        g.bench_function(format!("stem_pool_batch64_forward_backward_{name}"), |b| {
            // Made here, so that the other rows do not pay for its 47 million values.
            let stem = Tensor::<4>::random([512, 64, 38, 38], Distribution::Default, &ad);
            let stem = stem.require_grad();
            b.iter(|| std::hint::black_box(f(stem.clone(), pool.clone()).sum().backward()))
        });
    }
    let train = PretrainedFaEncoderConfig::new().init(&ad).unwrap();
    let batch = Tensor::<4>::random([64, 3, 84, 84], Distribution::Default, &ad);
    g.measurement_time(Duration::from_secs(60));
    g.bench_function("train_step_batch64_forward_backward", |b| {
        b.iter(|| {
            let y = train.encode(batch.clone()).unwrap();
            std::hint::black_box(y.powf_scalar(2.0).mean().backward());
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
