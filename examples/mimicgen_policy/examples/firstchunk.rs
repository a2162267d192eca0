//! Throwaway diagnostic: where does the first predicted chunk head, relative to cube 0 (picked)
//! and cube 1, versus the expert?
use mimicgen_policy::eval::{observation_batch, EVAL_SEED_OFFSET};
use mimicgen_policy::sim::VecEnv;
use mimicgen_policy::train::load_checkpoint;
use std::collections::VecDeque;

fn main() {
    let dir = std::env::args().nth(1).unwrap();
    let n: usize = 50;
    let dev = burn::tensor::Device::flex();
    let (config, policy) = load_checkpoint(std::path::Path::new(&dir), &dev).unwrap();
    let base: u64 = std::env::args().nth(2).map_or(EVAL_SEED_OFFSET, |s| s.parse().unwrap());
    let mut envs = VecEnv::new(config.env(), base..base + n as u64);
    let obs = envs.observe();
    let hs: Vec<VecDeque<_>> =
        obs.into_iter().map(|o| std::iter::repeat_n(o, config.n_obs_steps).collect()).collect();
    let refs: Vec<&VecDeque<_>> = hs.iter().collect();
    let (batch, currents) = observation_batch(&config, &refs, &dev).unwrap();
    let flat = policy.predict_absolute(&batch, &currents).unwrap();
    let per = config.n_action_steps * 10;
    let (mut to0, mut to1, mut dot0) = (0, 0, 0.0);
    for i in 0..n {
        let a = &flat[i * per + per - 10..i * per + per - 7];
        let g = envs.envs[i].world.gripper.pos;
        let c0 = envs.envs[i].world.cubes[0].pos;
        let c1 = envs.envs[i].world.cubes.get(1).map(|c| c.pos).unwrap_or(c0);
        let mv = nalgebra::Vector2::new(a[0] as f64 - g.x, a[1] as f64 - g.y);
        let d0 = nalgebra::Vector2::new(c0.x - g.x, c0.y - g.y);
        let d1 = nalgebra::Vector2::new(c1.x - g.x, c1.y - g.y);
        let cos0 = mv.dot(&d0) / (mv.norm() * d0.norm() + 1e-9);
        let cos1 = mv.dot(&d1) / (mv.norm() * d1.norm() + 1e-9);
        if cos0 > cos1 {
            to0 += 1
        } else {
            to1 += 1
        }
        dot0 += cos0;
        if i < 8 {
            println!("ep {i}: move ({:.3},{:.3}) |{:.3}| dz {:.3}; cube0 ({:.3},{:.3}) cos {cos0:.2}; cube1 ({:.3},{:.3}) cos {cos1:.2}", mv.x, mv.y, mv.norm(), a[2] as f64 - g.z, d0.x, d0.y, d1.x, d1.y);
        }
    }
    println!("first chunk heads closer to cube 0 in {to0}/{n}, cube 1 in {to1}/{n}; mean cos to cube 0 {:.2}", dot0 / n as f64);
}
