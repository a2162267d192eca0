//! The built-in simulator: one control step of 50 parallel Stack D1 environments (expert
//! action, physics, 84x84 eye-in-hand and external renders), one 84x84 eye-in-hand frame (one
//! ray and 4 x 4 rays per pixel), and generating 100 Stack D1 demonstrations.

use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use mimicgen_policy::dataset::generate::generate;
use mimicgen_policy::expert::Expert;
use mimicgen_policy::render::{render_in_hand, CameraConfig, Scratch};
use mimicgen_policy::sim::{EnvConfig, Level, Task, TaskKind, VecEnv};

fn bench(c: &mut Criterion) {
    equi_nn::kernels::keep_freed_memory();
    let task = Task { kind: TaskKind::Stack, level: Level::D1 };
    let config = EnvConfig::new(task, 84);
    let fresh = || {
        let envs = VecEnv::new(config, 0..50);
        let experts: Vec<Expert> = envs
            .envs
            .iter()
            .enumerate()
            .map(|(s, e)| Expert::new(&task, &e.world, s as u64))
            .collect();
        (envs, experts)
    };
    let (mut envs, mut experts) = fresh();
    c.bench_function("vec_env_50_step_render_84", |b| {
        b.iter(|| {
            if envs.all_done() {
                (envs, experts) = fresh();
            }
            let obs = envs.observe();
            let actions: Vec<_> =
                envs.envs.iter().zip(&mut experts).map(|(e, x)| x.act(&e.world)).collect();
            envs.step(&actions);
            obs.len()
        })
    });
    let env = &VecEnv::new(config, [3]).envs[0];
    let (mut rgb, mut scratch) = (vec![0u8; 84 * 84 * 3], Scratch::default());
    c.bench_function("render_in_hand_84", |b| {
        b.iter(|| render_in_hand(&env.world, &config.in_hand, &mut rgb, &mut scratch))
    });
    let supersampled = CameraConfig { samples: 4, ..config.in_hand };
    c.bench_function("render_in_hand_84_4x4_rays", |b| {
        b.iter(|| render_in_hand(&env.world, &supersampled, &mut rgb, &mut scratch))
    });
    let mut slow = c.benchmark_group("generate");
    slow.sample_size(10).measurement_time(Duration::from_secs(20));
    slow.bench_function("stack_d1_100_demos_84", |b| {
        b.iter(|| generate(config, 100, 0, 0.1, || {}).demos.len())
    });
    slow.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
