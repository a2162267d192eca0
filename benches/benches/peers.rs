//! equi against the PyTorch stack, side by side: each workload timed in PyTorch (2 threads)
//! and in equi (flex) in the same run, printed as a Markdown table of medians and ratios.
//!
//! ```text
//! EQUI_PEER_PYTHON=/path/to/venv/bin/python EQUI_PEER_SCRIPTS=/path/to/peers \
//!   cargo bench --bench peers
//! ```
//!
//! `EQUI_PEER_SCRIPTS` holds `equi_encoder.py` (e2cnn's C8 encoder and torchvision's ResNet-18
//! trunk over 8 rotations) and `policy_chunk.py` (the paper-size chunk: the C8 encoder on two
//! 76x76 steps + Diffusion Policy's ConditionalUnet1D [512, 1024, 2048], diffusers' schedulers);
//! both print one JSON object. The U-Net peer is the re-typed module of
//! `diffusion/tests/reference/conditional_unet1d.py`, checked against the original by the U-Net
//! parity test; `benches/peers/policy_chunk_batches.py` runs `policy_chunk.py` and times its
//! chunk at batch 8 too. Each side takes the median of the same number of repetitions after the
//! same warm-up. Workload group by group, the peer runs before and after equi, and each PyTorch
//! figure is the faster of its two runs.
//! After the table: the read floor of the U-Net's weights (f32 and bf16) against a batch-1
//! step, and how far bf16 weights move a chunk's actions.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use burn::module::Module;
use burn::tensor::{Device, Distribution, Tensor};
use diffusion::kernels::HostWeights;
use diffusion::policy::{ObservationBatch, SamplingWeights};
use diffusion::unet::UnetConvs;
use equi_nn::encoder::{
    EquiResNetEncoderConfig, ImageEncoder, PretrainedFaEncoderConfig, ResNetConfig,
};
use mimicgen_policy::config::{Preset, RunConfig, SamplerKind};
use mimicgen_policy::dataset::sampler::proprio_dim;
use mimicgen_policy::policy::{untrained, Policy};

/// Median wall time in milliseconds of `reps` calls after `warm` unmeasured ones.
fn median_ms(warm: usize, reps: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..warm {
        f();
    }
    let mut ts: Vec<f64> = (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    ts.sort_by(f64::total_cmp);
    ts[ts.len() / 2]
}

/// One row: the workload, PyTorch's and equi's median milliseconds.
struct Row {
    workload: String,
    peer_ms: f64,
    equi_ms: f64,
}

/// One of equi's figures and the field of the peer's JSON it is compared with (`to_ms` turns
/// that field into milliseconds).
struct Timed {
    workload: String,
    key: String,
    to_ms: f64,
    equi_ms: f64,
}

impl Timed {
    fn new(workload: &str, key: &str, to_ms: f64, equi_ms: f64) -> Self {
        Self { workload: workload.into(), key: key.into(), to_ms, equi_ms }
    }
}

/// The rows of a group whose peer ran once `before` and once `after` equi's figures: each
/// PyTorch figure is the faster of its two runs, so that a slow phase of the machine during one
/// of them does not count against PyTorch.
fn bracketed(before: &serde_json::Value, after: &serde_json::Value, timed: Vec<Timed>) -> Vec<Row> {
    timed
        .into_iter()
        .map(|t| Row {
            peer_ms: field(before, &t.key).min(field(after, &t.key)) * t.to_ms,
            workload: t.workload,
            equi_ms: t.equi_ms,
        })
        .collect()
}

fn peer(python: &Path, script: &Path, args: &[&str], unet_py: &Path) -> serde_json::Value {
    eprintln!("peer: {} {}", script.display(), args.join(" "));
    let out = Command::new(python)
        .arg(script)
        .args(args)
        .env("UNET_PY", unet_py)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", python.display()));
    if !out.status.success() {
        panic!(
            "{} {} failed ({}):\n{}",
            python.display(),
            script.display(),
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text.lines().rev().find(|l| l.starts_with('{')).unwrap_or_else(|| {
        panic!("{} printed no JSON line:\n{text}", script.display());
    });
    serde_json::from_str(line)
        .unwrap_or_else(|e| panic!("{}: bad JSON {line:?}: {e}", script.display()))
}

fn field(v: &serde_json::Value, key: &str) -> f64 {
    v[key].as_f64().unwrap_or_else(|| panic!("the peer's JSON has no number '{key}': {v}"))
}

fn encoder_rows(python: &Path, scripts: &Path, unet_py: &Path, rows: &mut Vec<Row>) {
    let script = scripts.join("equi_encoder.py");
    let before = peer(python, &script, &[], unet_py);
    let mut timed = vec![];
    let dev = Device::flex();
    dev.seed(0);

    let t = Instant::now();
    let enc = EquiResNetEncoderConfig::new().init(&dev).unwrap();
    let build_ms = t.elapsed().as_secs_f64() * 1e3;
    timed.push(Timed::new("C8 encoder: build (bases + init)", "equi_enc_build_s", 1e3, build_ms));
    let one = Tensor::<4>::random([1, 3, 76, 76], Distribution::Default, &dev);
    let b1 = "equi_enc_infer_b1_ms";
    timed.push(inference("C8 encoder: inference, batch 1, equivariant modules", b1, || {
        enc.encode(one.clone()).unwrap().into_data();
    }));
    let exported = enc.export();
    let workload = "C8 encoder: inference, batch 1, equi exported (peer: modules)";
    timed.push(inference(workload, b1, || {
        exported.forward(one.clone()).into_data();
    }));
    let prepared = exported.prepare();
    let workload = "C8 encoder: inference, batch 1, equi exported, weights laid out once";
    timed.push(inference(workload, b1, || {
        prepared.forward(one.clone()).into_data();
    }));
    let bf16 = exported.prepare().with_host_weights(HostWeights::Bf16);
    let workload = "C8 encoder: inference, batch 1, weights laid out once, bf16 products";
    timed.push(inference(workload, b1, || {
        bf16.forward(one.clone()).into_data();
    }));

    let ad = dev.clone().autodiff();
    let train = EquiResNetEncoderConfig::new().init(&ad).unwrap();
    timed.push(Timed::new(
        "C8 encoder: training step, batch 64",
        "equi_enc_train_step_ms",
        1.0,
        train_step_ms(&train, &ad, 3),
    ));

    // The peer times the trunk alone on the 8 rotated images; equi's figure also holds the
    // rotations, the attention pool and the average over the group.
    let fa = PretrainedFaEncoderConfig::new().with_input_size(76).with_crop_size(76);
    let fa_enc = fa.init(&dev).unwrap();
    let obs = Tensor::<4>::random([1, 3, 76, 76], Distribution::Default, &dev);
    let fa8 = "resnet18_fa8_infer_b1_ms";
    let workload = "FA8 encoder (peer: trunk alone): inference, one observation (8 images)";
    timed.push(inference(workload, fa8, || {
        fa_enc.encode(obs.clone()).unwrap().into_data();
    }));
    let fa_prepared = fa_enc.prepare();
    let workload =
        "FA8 encoder (peer: trunk alone): inference, one observation, weights laid out once";
    timed.push(inference(workload, fa8, || {
        fa_prepared.encode(obs.clone()).unwrap().into_data();
    }));
    let fa_bf16 = fa_enc.prepare().with_host_weights(HostWeights::Bf16);
    let workload = "FA8 encoder (peer: trunk alone): one observation, laid out once, bf16 products";
    timed.push(inference(workload, fa8, || {
        fa_bf16.encode(obs.clone()).unwrap().into_data();
    }));
    // The peer's own workload: the trunk alone on 8 images (its BatchNorm at eval; here the
    // paper's GroupNorm, which also computes each map's statistics).
    let trunk = ResNetConfig::group_norm_trunk(64, [2, 2, 2, 2]).init(&dev).unwrap();
    let copies = Tensor::<4>::random([8, 3, 76, 76], Distribution::Default, &dev);
    for (precision, laid_out) in [
        (HostWeights::F32, "weights laid out once"),
        (HostWeights::Bf16, "laid out once, bf16 products"),
    ] {
        let convs = trunk.prepare().with_host_weights(precision);
        let workload = format!("FA8 ResNet-18: the trunk alone on 8 images, {laid_out}");
        timed.push(inference(&workload, fa8, || {
            trunk.prepared_trunk(&convs, copies.clone()).into_data();
        }));
    }
    timed.push(Timed::new(
        "FA8 encoder (peer: trunk alone): training step, batch 64 (512 images)",
        "resnet18_fa8_train_step_ms",
        1.0,
        train_step_ms(&fa.init(&ad).unwrap(), &ad, 2),
    ));
    let after = peer(python, &script, &[], unet_py);
    rows.extend(bracketed(&before, &after, timed));
}

/// An inference row: the median of 10 calls of `f` after 2, against the peer's `key` (ms).
fn inference(workload: &str, key: &str, f: impl FnMut()) -> Timed {
    Timed::new(workload, key, 1.0, median_ms(2, 10, f))
}

/// Median milliseconds of a forward + backward of `encoder` on a batch of 64 76x76 images, the
/// loss the peer's (the mean square of the features).
fn train_step_ms(encoder: &impl ImageEncoder, ad: &Device, reps: usize) -> f64 {
    let batch = Tensor::<4>::random([64, 3, 76, 76], Distribution::Default, ad);
    median_ms(1, reps, || {
        let y = encoder.encode(batch.clone()).unwrap();
        std::hint::black_box(y.powf_scalar(2.0).mean().backward());
    })
}

/// How a chunk gets its U-Net weights.
#[derive(Clone, Copy, PartialEq)]
enum Weights {
    /// Laid out per chunk, as a lone `sample_horizon` call does.
    PerChunk,
    /// The encoder and the U-Net laid out once for every chunk, as `serve` does, the U-Net's
    /// weights and the encoder's products (`PreparedConvs::with_host_weights`) in this
    /// precision.
    Once(HostWeights),
}

fn chunk_rows(python: &Path, scripts: &Path, unet_py: &Path, rows: &mut Vec<Row>) -> Vec<String> {
    let batches = Path::new(env!("CARGO_MANIFEST_DIR")).join("peers/policy_chunk_batches.py");
    let chunk_py = scripts.join("policy_chunk.py");
    let args = [chunk_py.to_str().expect("a UTF-8 path")];
    let before = peer(python, &batches, &args, unet_py);
    let dev = Device::flex();
    dev.seed(0);
    let mut config = RunConfig::preset(Preset::Paper);
    config.ddim_steps = 16;
    let policy = |sampler: SamplerKind| {
        dev.seed(0);
        untrained(&RunConfig { sampler, ..config.clone() }, &dev).unwrap()
    };
    let (ddim, ddpm) = (policy(SamplerKind::Ddim), policy(SamplerKind::Ddpm));
    let s = config.crop;
    let proprio = proprio_dim(config.proprio.representation());
    let obs = |batch: usize| ObservationBatch {
        images: Tensor::random([batch, 2, 3, s, s], Distribution::Uniform(-1.0, 1.0), &dev),
        proprio: Tensor::random([batch, 2, proprio], Distribution::Uniform(-1.0, 1.0), &dev),
    };
    let draw = |batch: usize| {
        Tensor::<3>::random([batch, config.horizon, 10], Distribution::Normal(0.0, 1.0), &dev)
    };
    let chunk = |policy: &Policy, batch: usize, weights: Weights, warm: usize, reps: usize| {
        let obs = obs(batch);
        // Batches are cut into one part per core, as evaluation and `serve` sample them.
        let parts = if batch > 1 { 2 } else { 1 };
        let Weights::Once(precision) = weights else {
            return median_ms(warm, reps, || {
                policy.sample_horizon_in_parts(&obs, parts).unwrap().into_data();
            });
        };
        let noise: Vec<Tensor<3>> = (0..policy.noised_steps()).map(|_| draw(batch)).collect();
        let exported = policy.encoder.export();
        let encoder = exported.prepare().with_host_weights(precision);
        let unet = UnetConvs::of(&policy.unet).unwrap().with_host_weights(precision);
        let weights = SamplingWeights { unet, encoder: &encoder };
        median_ms(warm, reps, || {
            policy
                .sample_horizon_with(&weights, &obs, draw(batch), &noise, parts)
                .unwrap()
                .into_data();
        })
    };
    let mut timed = vec![];
    let mut row = |workload: &str, key: &str, equi_ms: f64| {
        timed.push(Timed::new(workload, key, 1e3, equi_ms))
    };
    let b1 = "ddim16_b1_s";
    row("paper-size chunk, DDIM-16, batch 1", b1, chunk(&ddim, 1, Weights::PerChunk, 1, 3));
    let once = chunk(&ddim, 1, Weights::Once(HostWeights::F32), 1, 3);
    row("paper-size chunk, DDIM-16, batch 1, weights laid out once (as served)", b1, once);
    let bf16 = chunk(&ddim, 1, Weights::Once(HostWeights::Bf16), 1, 3);
    let label =
        "paper-size chunk, DDIM-16, batch 1, laid out once, bf16 U-Net and encoder products";
    row(label, b1, bf16);
    let ddpm100 = chunk(&ddpm, 1, Weights::PerChunk, 1, 1);
    row("paper-size chunk, DDPM-100, batch 1", "ddpm100_b1_s", ddpm100);
    for batch in [8, 50] {
        row(
            &format!("paper-size chunk, DDIM-16, batch {batch}"),
            &format!("ddim16_b{batch}_s"),
            chunk(&ddim, batch, Weights::PerChunk, 1, 1),
        );
    }
    let after = peer(python, &batches, &args, unet_py);
    rows.extend(bracketed(&before, &after, timed));
    let mut notes = vec![];
    // The floor of a batch-1 step: reading every U-Net weight once, on both cores.
    let params = ddim.unet.num_params();
    for (name, bytes, step_ms) in [("f32", 4, once), ("bf16", 2, bf16)] {
        let floor = read_ms(params * bytes);
        let per_step = step_ms / 16.0;
        notes.push(format!(
            "U-Net weights in {name}: {:.2} GB, read once in {floor:.1} ms; a batch-1 DDIM-16 chunk \
             laid out once takes {step_ms:.1} ms, {per_step:.1} ms per step with the encoder ({:.2}x the floor)",
            (params * bytes) as f64 / 1e9,
            per_step / floor
        ));
    }
    // What bf16 weights change: the same observation and noise through both.
    let (o, x) = (obs(1), draw(1));
    let exported = ddim.encoder.export();
    let sample = |precision| {
        let unet = UnetConvs::of(&ddim.unet).unwrap().with_host_weights(precision);
        let encoder = exported.prepare().with_host_weights(precision);
        let weights = SamplingWeights { unet, encoder: &encoder };
        let y = ddim.sample_horizon_with(&weights, &o, x.clone(), &[], 1).unwrap();
        y.into_data().as_slice::<f32>().unwrap().to_vec()
    };
    let (a, b) = (sample(HostWeights::F32), sample(HostWeights::Bf16));
    let diff = a.iter().zip(&b).map(|(p, q)| (p - q).abs()).fold(0f32, f32::max);
    let range = a.iter().map(|v| v.abs()).fold(0f32, f32::max);
    notes.push(format!(
        "bf16 against f32 U-Net weights and encoder products, one DDIM-16 chunk of the randomly \
         initialised paper-size policy: largest action difference {diff:.2e} (largest action magnitude {range:.2})"
    ));
    notes
}

/// Median milliseconds of summing `bytes` of memory on two threads (a plain read).
fn read_ms(bytes: usize) -> f64 {
    let words = vec![1u64; bytes / 8];
    median_ms(1, 5, || {
        let (a, b) = words.split_at(words.len() / 2);
        let sum = |w: &[u64]| w.iter().fold(0u64, |s, &v| s.wrapping_add(v));
        let (x, y) = std::thread::scope(|t| {
            let h = t.spawn(|| sum(a));
            (sum(b), h.join().unwrap())
        });
        std::hint::black_box(x.wrapping_add(y));
    })
}

fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into())
}

/// The vector extensions that pick equi's kernels: AVX-512 and AVX512-BF16 (the paired bf16
/// products) or AVX2 with FMA.
fn vector_extensions() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if is_x86_feature_detected!("avx512bf16") {
            return "AVX-512, AVX512-BF16";
        }
        if is_x86_feature_detected!("avx512f") {
            return "AVX-512 without AVX512-BF16";
        }
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            return "AVX2 and FMA, no AVX-512";
        }
    }
    "no AVX2"
}

fn main() {
    equi_nn::kernels::keep_freed_memory();
    // cargo passes `--bench`; a filter argument picks one group (encoder or chunk).
    let filter = std::env::args().skip(1).find(|a| !a.starts_with('-'));
    let (Some(python), Some(scripts)) =
        (std::env::var_os("EQUI_PEER_PYTHON"), std::env::var_os("EQUI_PEER_SCRIPTS"))
    else {
        eprintln!(
            "the peers bench needs EQUI_PEER_PYTHON (a Python with torch, torchvision, e2cnn and \
             diffusers) and EQUI_PEER_SCRIPTS (the folder holding equi_encoder.py and \
             policy_chunk.py)"
        );
        std::process::exit(2);
    };
    let (python, scripts) = (PathBuf::from(python), PathBuf::from(scripts));
    let unet_py = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../diffusion/tests/reference/conditional_unet1d.py");
    let wants = |g: &str| filter.as_deref().is_none_or(|f| g.contains(f));
    let mut rows = Vec::new();
    if wants("encoder") {
        encoder_rows(&python, &scripts, &unet_py, &mut rows);
    }
    let mut notes = vec![];
    if wants("chunk") {
        notes = chunk_rows(&python, &scripts, &unet_py, &mut rows);
    }
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "\n{} ({}; {threads} threads); PyTorch with 2 threads, equi on flex\n",
        cpu_model(),
        vector_extensions()
    );
    println!("| workload | PyTorch (ms) | equi (ms) | PyTorch / equi |");
    println!("|---|---:|---:|---:|");
    for r in &rows {
        println!(
            "| {} | {:.1} | {:.1} | {:.2}x |",
            r.workload,
            r.peer_ms,
            r.equi_ms,
            r.peer_ms / r.equi_ms
        );
    }
    for n in &notes {
        println!("\n{n}");
    }
}
