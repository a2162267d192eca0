//! Diagnostic: does a checkpoint's first action chunk head for the cube it must pick?
//!
//! `cargo run --release --example first_chunk_heading -- CHECKPOINT [FIRST_SEED]` resets 50
//! episodes (evaluation seeds by default; 0 gives the training demos' scenes), samples one chunk
//! per episode and compares its planar displacement with the directions from the gripper to
//! cube 0 (the one every task picks first) and cube 1. A policy that localises the cube gives a
//! mean cosine near 1; one that does not, near 0.

use mimicgen_policy::eval::{first_observation_batch, EVAL_SEED_OFFSET};
use mimicgen_policy::sim::VecEnv;
use mimicgen_policy::train::load_checkpoint;
use nalgebra::Vector2;

fn main() {
    let mut args = std::env::args().skip(1);
    let Some(dir) = args.next() else {
        eprintln!("usage: first_chunk_heading CHECKPOINT [FIRST_SEED]");
        std::process::exit(2);
    };
    let base: u64 = args.next().map_or(EVAL_SEED_OFFSET, |s| s.parse().expect("a seed"));
    let n = 50usize;
    let dev = burn::tensor::Device::flex();
    let (config, policy) = match load_checkpoint(std::path::Path::new(&dir), &dev) {
        Ok(v) => v,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    };
    // The sampler's noise is drawn from the device: seeded like an evaluation, so a rerun
    // gives the same chunks.
    dev.seed(base);
    let mut envs = VecEnv::new(config.env(), base..base + n as u64);
    let (batch, currents) =
        first_observation_batch(&config, &mut envs, &dev).expect("observations");
    let flat = policy.predict_absolute(&batch, &currents).expect("a chunk").actions;
    let per = config.n_action_steps * 10;
    let (mut nearer0, mut cos_sum) = (0, 0.0);
    for (i, env) in envs.envs.iter().enumerate() {
        let end = &flat[i * per + per - 10..];
        let g = env.world.gripper.pos;
        let to = |p: nalgebra::Vector3<f64>| Vector2::new(p.x - g.x, p.y - g.y);
        let moved = Vector2::new(end[0] as f64 - g.x, end[1] as f64 - g.y);
        let cos = |d: Vector2<f64>| moved.dot(&d) / (moved.norm() * d.norm() + 1e-12);
        let c0 = cos(to(env.world.cubes[0].pos));
        let c1 = env.world.cubes.get(1).map_or(f64::NEG_INFINITY, |c| cos(to(c.pos)));
        nearer0 += usize::from(c0 >= c1);
        cos_sum += c0;
    }
    println!(
        "{}: first chunk heads more towards cube 0 than cube 1 in {nearer0}/{n} episodes; mean cosine to cube 0 {:.2}",
        config.method(),
        cos_sum / n as f64
    );
}
