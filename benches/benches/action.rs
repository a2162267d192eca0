//! Encoding and decoding a training batch of action windows (64 windows x 16 poses, f32
//! `[pos, rot6d, gripper]`) in the relative and delta representations.

use criterion::{criterion_group, criterion_main, Criterion};
use equi_core::se3::{ActionRepresentation, Pose};

fn bench(c: &mut Criterion) {
    equi_nn::kernels::keep_freed_memory();
    let (batch, horizon) = (64, 16);
    let pose = |i: usize| {
        let f = i as f64;
        Pose::from_pos_axis_angle([0.01 * f, -0.02 * f, 0.3], [0.1 * f.sin(), 0.2, 0.05 * f])
            .unwrap()
    };
    let currents: Vec<Pose> = (0..batch).map(pose).collect();
    let abs: Vec<f32> =
        (0..batch * horizon).flat_map(|i| pose(i + 7).action10(0.5).map(|x| x as f32)).collect();
    for rep in [ActionRepresentation::Relative, ActionRepresentation::Delta] {
        let mut buf = abs.clone();
        c.bench_function(&format!("{rep:?}_encode_64x16"), |b| {
            b.iter(|| {
                buf.copy_from_slice(&abs);
                rep.encode_batch(&currents, &mut buf, horizon).unwrap();
            })
        });
        let mut enc = abs.clone();
        rep.encode_batch(&currents, &mut enc, horizon).unwrap();
        c.bench_function(&format!("{rep:?}_decode_64x16"), |b| {
            b.iter(|| {
                buf.copy_from_slice(&enc);
                rep.decode_batch(&currents, &mut buf, horizon).unwrap();
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
