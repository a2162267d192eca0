//! Diagnostic: does a policy's image encoder tell where each cube is?
//!
//! `cargo run --release --example encoder_probe -- CHECKPOINT [SCENES]`, or
//! `-- --untrained SEED [SCENES]` for the default configuration's random initialisation.
//! Encodes the first eye-in-hand observation of SCENES seeded evaluation scenes (default 1200),
//! fits a ridge regression from the features to each cube's planar offset in the gripper
//! frame on the first three quarters and prints R^2 on the last quarter (1: the offset is a
//! linear function of the features; 0: no better than its mean). For the equivariant encoder
//! it does the same for the feature map after the stem and after each stage (average-pooled
//! to at most 4x4), which shows at which depth a cube is lost.

use std::path::Path;

use burn::tensor::module::avg_pool2d;
use burn::tensor::ops::AvgPoolOptions;
use burn::tensor::{Device, Tensor};
use equi_nn::encoder::ImageEncoder;
use mimicgen_policy::config::{Preset, RunConfig};
use mimicgen_policy::eval::{first_observation_batch, EVAL_SEED_OFFSET};
use mimicgen_policy::policy::{self, Encoder};
use mimicgen_policy::sim::VecEnv;
use mimicgen_policy::train::load_checkpoint;
use nalgebra::{DMatrix, DVector, Vector2};

/// Held-out R^2 of a ridge fit `y ~ [x, 1]`, trained on the first `train` rows of `x`
/// (`[n, d]`); the ridge is 1e-2 times the mean squared column norm.
fn held_out_r2(x: &DMatrix<f64>, y: &DVector<f64>, train: usize) -> f64 {
    let (n, d) = x.shape();
    let xa = DMatrix::from_fn(n, d + 1, |i, j| if j == d { 1.0 } else { x[(i, j)] });
    let xt = xa.rows(0, train);
    let ridge = 1e-2 * (0..d).map(|j| xt.column(j).norm_squared()).sum::<f64>() / d as f64;
    let gram = xt.transpose() * xt + DMatrix::identity(d + 1, d + 1) * ridge;
    let w = gram
        .cholesky()
        .expect("a ridge Gram matrix is positive definite")
        .solve(&(xt.transpose() * y.rows(0, train)));
    let pred = &xa * w;
    let test = train..n;
    let mean = test.clone().map(|i| y[i]).sum::<f64>() / test.len() as f64;
    let sse: f64 = test.clone().map(|i| (y[i] - pred[i]).powi(2)).sum();
    let sst: f64 = test.map(|i| (y[i] - mean).powi(2)).sum();
    1.0 - sse / sst
}

/// `[n, d]` rows of a `[n, d]` or (average-pooled to at most 4x4) `[n, c, h, w]` tensor.
fn rows<const D: usize>(t: Tensor<D>) -> Result<DMatrix<f64>, String> {
    let dims = t.dims();
    let flat: Tensor<2> = if D == 4 {
        let t: Tensor<4> = t.reshape([dims[0], dims[1], dims[2], dims[3]]);
        let k = (dims[2] / 4).max(1);
        let t = avg_pool2d(t, AvgPoolOptions::new([k, k]));
        let [n, c, h, w] = t.dims();
        t.reshape([n, c * h * w])
    } else {
        t.reshape([dims[0], dims[1]])
    };
    let [n, d] = flat.dims();
    let v = flat.into_data().try_to_vec::<f32>().map_err(|e| format!("{e:?}"))?;
    Ok(DMatrix::from_fn(n, d, |i, j| v[i * d + j] as f64))
}

/// `"; cube k x R2 y R2"` for every cube, each offset fitted from the rows of `x`.
fn cube_r2(x: &DMatrix<f64>, envs: &VecEnv) -> String {
    let n = x.nrows();
    let mut line = String::new();
    for k in 0..envs.envs[0].world.cubes.len() {
        let offsets: Vec<Vector2<f64>> = envs
            .envs
            .iter()
            .map(|e| {
                let g = &e.world.gripper;
                let o = e.world.cubes[k].pos.xy() - g.pos.xy();
                let (cy, sy) = (g.yaw.cos(), g.yaw.sin());
                Vector2::new(cy * o.x + sy * o.y, -sy * o.x + cy * o.y)
            })
            .collect();
        let r2: Vec<f64> = (0..2)
            .map(|a| held_out_r2(x, &DVector::from_fn(n, |i, _| offsets[i][a]), n * 3 / 4))
            .collect();
        line += &format!("; cube {k} x {:.2} y {:.2}", r2[0], r2[1]);
    }
    line
}

const USAGE: &str = "usage: encoder_probe CHECKPOINT|--untrained SEED [SCENES]";

fn run() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dev = Device::flex();
    let (label, config, policy, rest) = match args.as_slice() {
        [] => return Err(USAGE.into()),
        [flag] if flag == "--untrained" => return Err(USAGE.into()),
        [flag, seed, rest @ ..] if flag == "--untrained" => {
            let seed: u64 = seed.parse().map_err(|_| format!("--untrained {seed}: not a seed"))?;
            let config = RunConfig::preset(Preset::Cpu);
            dev.seed(seed);
            let p = policy::untrained(&config, &dev).map_err(|e| e.to_string())?;
            (format!("untrained seed {seed}"), config, p, rest)
        }
        [dir, rest @ ..] => {
            let (c, p) = load_checkpoint(Path::new(dir), &dev).map_err(|e| e.to_string())?;
            (dir.clone(), c, p, rest)
        }
    };
    let n: usize = match rest.first() {
        Some(s) => s.parse().ok().filter(|&n| n >= 8).ok_or(format!("{s}: SCENES must be >= 8"))?,
        None => 1200,
    };
    let mut envs = VecEnv::new(config.env(), EVAL_SEED_OFFSET..EVAL_SEED_OFFSET + n as u64);
    let (batch, _) =
        first_observation_batch(&config, &mut envs, &dev).map_err(|e| e.to_string())?;
    let [b, t, c, h, w] = batch.images.dims();
    let current: Tensor<4> =
        batch.images.reshape([b, t, c * h * w]).narrow(1, t - 1, 1).reshape([b, c, h, w]);
    let features = rows(policy.encoder.encode(current.clone()).map_err(|e| e.to_string())?)?;
    println!(
        "{label} ({} features, {n} scenes): held-out R^2{}",
        features.ncols(),
        cube_r2(&features, &envs)
    );
    if let Encoder::Equi(e) = &policy.encoder {
        for (i, map) in e.stage_maps(current).map_err(|e| e.to_string())?.into_iter().enumerate() {
            let x = rows(map.tensor)?;
            let name = if i == 0 { "the stem".to_string() } else { format!("stage {i}") };
            println!("  after {name} ({} pooled values){}", x.ncols(), cube_r2(&x, &envs));
        }
    }
    Ok(())
}

fn main() {
    if let Err(e) = run() {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}
