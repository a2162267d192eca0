//! mimicgen_policy: generate expert demonstrations in the built-in simulator (or read a
//! robomimic/MimicGen HDF5 file), train a symmetric diffusion policy, evaluate it in closed
//! loop and write a report. With no arguments: `run` with the CPU preset on Stack D1.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use mimicgen_policy::config::{
    ActionKind, Activation, DeviceKind, EncoderKind, ObservationKind, Precision, PredictionKind,
    Preset, ProprioKind, RunConfig, SamplerKind,
};
use mimicgen_policy::dataset::generate::expert_outcomes;
use mimicgen_policy::dataset::{hdf5, ActionFormat, ArrayData};
use mimicgen_policy::error::{Error, Result};
use mimicgen_policy::pipeline;
use mimicgen_policy::report::summary::ClosingPlaces;
use mimicgen_policy::sim::{EnvConfig, Level, Task, TaskKind};

#[derive(Parser)]
#[command(
    name = "mimicgen_policy",
    about = "Train and evaluate a symmetric diffusion policy (equi)"
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Generate, train, evaluate and write the report (the default).
    Run(RunArgs),
    /// Generate expert demonstrations into an HDF5 file.
    Generate {
        #[command(flatten)]
        opts: Options,
        /// Output file.
        #[arg(long, default_value = "demos.hdf5")]
        output: PathBuf,
    },
    /// Train (and evaluate at the configured steps) into --out from --dataset or generated demos.
    Train(RunArgs),
    /// Evaluate a checkpoint (a step-N folder, or a run folder's latest) in closed loop.
    Eval {
        /// Checkpoint or run folder.
        checkpoint: PathBuf,
        /// Episodes (default: the checkpoint's).
        #[arg(long)]
        episodes: Option<usize>,
        /// Backend to run on (may differ from training).
        #[arg(long, value_enum, default_value = "flex")]
        device: DeviceKind,
        #[command(flatten)]
        sampling: Sampling,
    },
    /// Seconds per action chunk at batch 1 (encoder once + every denoising step) of the
    /// configured policy, with random weights.
    Latency {
        #[command(flatten)]
        opts: Options,
        /// Calls to time (the median is reported).
        #[arg(long, default_value_t = 3)]
        reps: usize,
    },
    /// Serve a checkpoint over openpi's websocket protocol (openpi-client's
    /// WebsocketClientPolicy drives it): observations with robomimic's keys in, absolute
    /// world-frame [pos, axis-angle, gripper] actions out.
    Serve {
        /// Checkpoint or run folder.
        checkpoint: PathBuf,
        /// Address to listen on.
        #[arg(long, default_value = "127.0.0.1")]
        host: String,
        /// Port (0: any free port).
        #[arg(long, default_value_t = 8000)]
        port: u16,
        /// Backend.
        #[arg(long, value_enum, default_value = "flex")]
        device: DeviceKind,
        /// Most requests answered by one batched policy call.
        #[arg(long, default_value_t = 64)]
        max_batch: usize,
        /// Seed of the noise of requests that carry no __noise_seed__.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[command(flatten)]
        sampling: Sampling,
    },
    /// Summarise a robomimic/MimicGen HDF5 file.
    Inspect {
        /// The file.
        path: PathBuf,
    },
    /// Scripted-expert success over seeded episodes, per task and level.
    Experts {
        /// Episodes per task and level.
        #[arg(long, default_value_t = 200)]
        episodes: u64,
    },
    /// Run a grid of methods over seeds (resumable) and write the paper-style table and chart.
    Sweep {
        #[command(flatten)]
        opts: Options,
        /// Methods as ACTIONS:ENCODER[-cN][:OBSERVATION], e.g. rel:equi rel:equi-c4 abs:cnn
        /// rel:pretrain-fa (abs methods take world-frame proprioception, as Diffusion Policy
        /// does).
        #[arg(long, num_args = 1.., default_values_t = ["rel:equi".to_string(), "abs:cnn".to_string(), "rel:cnn".to_string()])]
        methods: Vec<String>,
        /// Seeds per method.
        #[arg(long, default_value_t = 3)]
        seeds: u64,
        /// Sweep folder.
        #[arg(long, default_value = "runs/sweep")]
        out: PathBuf,
    },
}

#[derive(Args)]
struct RunArgs {
    #[command(flatten)]
    opts: Options,
    /// Train on this robomimic/MimicGen HDF5 file instead of generated demos (offline metrics).
    #[arg(long)]
    dataset: Option<PathBuf>,
    /// Report folder.
    #[arg(long, default_value = "runs/default")]
    out: PathBuf,
    /// No progress bars.
    #[arg(long)]
    quiet: bool,
}

/// How a trained policy samples its chunks: settings that leave the weights as they are.
#[derive(Args, Clone, Copy)]
struct Sampling {
    /// Sampler (default: the checkpoint's).
    #[arg(long, value_enum)]
    sampler: Option<SamplerKind>,
    /// DDIM steps (default: the checkpoint's).
    #[arg(long)]
    ddim_steps: Option<usize>,
    /// Predicted steps executed per chunk (default: the checkpoint's).
    #[arg(long)]
    n_action_steps: Option<usize>,
    /// The precision of the weights sampling reads on the CPU, the U-Net's and the encoder's
    /// convolutions' (default: the checkpoint's).
    #[arg(long, value_enum, alias = "unet-weights")]
    precision: Option<Precision>,
}

impl Sampling {
    /// Overrides the checkpoint's configuration where a value is given.
    fn apply(self, c: &mut RunConfig) {
        c.sampler = self.sampler.unwrap_or(c.sampler);
        c.ddim_steps = self.ddim_steps.unwrap_or(c.ddim_steps);
        c.n_action_steps = self.n_action_steps.unwrap_or(c.n_action_steps);
        c.precision = self.precision.unwrap_or(c.precision);
    }
}

/// The study's choices; unset values come from the preset.
#[derive(Args, Clone)]
struct Options {
    /// Hyper-parameter preset.
    #[arg(long, value_enum, default_value = "cpu")]
    preset: Preset,
    /// Task: lift, stack, stack_three.
    #[arg(long, value_parser = parse_task)]
    task: Option<TaskKind>,
    /// Level: D0 or D1.
    #[arg(long, value_parser = parse_level)]
    level: Option<Level>,
    /// Demonstrations to generate.
    #[arg(long)]
    demos: Option<usize>,
    /// Seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Image encoder.
    #[arg(long, value_enum)]
    encoder: Option<EncoderKind>,
    /// Action representation.
    #[arg(long, value_enum)]
    actions: Option<ActionKind>,
    /// Cameras.
    #[arg(long, value_enum)]
    observation: Option<ObservationKind>,
    /// Proprioception frame (default: the preset's; world with --actions abs).
    #[arg(long, value_enum)]
    proprio: Option<ProprioKind>,
    /// Eye-in-hand field of view in degrees.
    #[arg(long)]
    fov_deg: Option<f64>,
    /// Rays per pixel side of the rendered cameras: each pixel the mean of an N x N grid (1:
    /// one ray through the pixel centre).
    #[arg(long)]
    render_samples: Option<usize>,
    /// Rendered image size (the crop follows, 4 pixels smaller, unless --crop is given).
    #[arg(long)]
    resolution: Option<usize>,
    /// Policy input size: a random crop in training, the centre crop in evaluation (equal to
    /// the resolution: no crop).
    #[arg(long)]
    crop: Option<usize>,
    /// Turn each training window by a uniform random angle about the gripper's approach axis
    /// (eye-in-hand images and relative actions together): rotation augmentation, the
    /// non-equivariant route to the symmetry the equivariant encoders build in.
    #[arg(long)]
    rotation_augmentation: bool,
    /// N of C_N (1, 2, 4, 8, 16).
    #[arg(long)]
    group_order: Option<usize>,
    /// Backend.
    #[arg(long, value_enum)]
    device: Option<DeviceKind>,
    /// What the denoiser predicts.
    #[arg(long, value_enum)]
    prediction: Option<PredictionKind>,
    /// Start the equivariant encoder's residual blocks as their shortcuts (true|false).
    #[arg(long, action = clap::ArgAction::Set)]
    zero_init_residual: Option<bool>,
    /// Sampler at evaluation.
    #[arg(long, value_enum)]
    sampler: Option<SamplerKind>,
    /// DDIM steps.
    #[arg(long)]
    ddim_steps: Option<usize>,
    /// Training steps.
    #[arg(long)]
    steps: Option<usize>,
    /// Batch size.
    #[arg(long)]
    batch_size: Option<usize>,
    /// Threads a training batch is split over (data parallelism: the parts' gradients are
    /// summed; each sample keeps its noise and timestep).
    #[arg(long)]
    data_parallel: Option<usize>,
    /// Noise draws per training window (its observation encoded once for all).
    #[arg(long)]
    noise_samples: Option<usize>,
    /// Evaluation episodes.
    #[arg(long)]
    eval_episodes: Option<usize>,
    /// Evaluate every this many steps (0: only at the end).
    #[arg(long)]
    eval_every: Option<usize>,
    /// Stop training after this many evaluations in a row without a new best success rate,
    /// counted from the first evaluation at 10% or more (0: train for --steps, which stays the
    /// learning-rate schedule's length).
    #[arg(long)]
    patience: Option<usize>,
    /// U-Net widths, e.g. 64,128,256.
    #[arg(long, value_delimiter = ',')]
    down_dims: Option<Vec<usize>>,
    /// Regular fields of the equivariant encoder: stem, four stages, output, e.g. 2,2,4,8,16,32.
    #[arg(long, value_delimiter = ',')]
    equi_fields: Option<Vec<usize>>,
    /// Keypoint fields of the equivariant encoder: softmax positions of the stem's map, in the
    /// frame of each map, appended to the features (0: none, as in the paper).
    #[arg(long)]
    equi_keypoints: Option<usize>,
    /// The equivariant encoder's nonlinearity (relu: the paper's).
    #[arg(long, value_enum)]
    equi_activation: Option<Activation>,
    /// First-stage width of the ResNet-18 trunk of `cnn`, `pretrain` and `pretrain-fa`
    /// (torchvision's and Diffusion Policy's: 64; the CPU preset's: 16).
    #[arg(long)]
    cnn_width: Option<usize>,
    /// Predicted steps per chunk.
    #[arg(long)]
    horizon: Option<usize>,
    /// Observation steps the policy sees (the current one and those before it).
    #[arg(long)]
    n_obs_steps: Option<usize>,
    /// Predicted steps executed before the policy is called again.
    #[arg(long)]
    n_action_steps: Option<usize>,
    /// Peak learning rate.
    #[arg(long)]
    lr: Option<f64>,
    /// torchvision ResNet-18 weights (resnet18-f37072fd.pth) for --encoder pretrain/pretrain-fa.
    #[arg(long)]
    pretrained: Option<PathBuf>,
}

fn parse_task(s: &str) -> std::result::Result<TaskKind, String> {
    s.parse().map_err(|e: Error| e.to_string())
}

fn parse_level(s: &str) -> std::result::Result<Level, String> {
    s.parse().map_err(|e: Error| e.to_string())
}

impl Options {
    fn config(&self) -> Result<RunConfig> {
        let mut c = RunConfig::preset(self.preset);
        if let Some(a) = self.actions {
            c.set_actions(a);
        }
        if let Some(e) = self.encoder {
            c.set_encoder(e);
        }
        macro_rules! set {
            ($($f:ident),*) => { $( if let Some(v) = self.$f.clone() { c.$f = v; } )* };
        }
        set!(
            demos,
            seed,
            observation,
            proprio,
            fov_deg,
            render_samples,
            group_order,
            device,
            prediction,
            zero_init_residual,
            sampler,
            ddim_steps,
            steps,
            batch_size,
            data_parallel,
            noise_samples,
            eval_episodes,
            eval_every,
            patience,
            down_dims,
            equi_fields,
            equi_keypoints,
            equi_activation,
            cnn_width,
            horizon,
            n_obs_steps,
            n_action_steps,
            lr
        );
        if let Some(r) = self.resolution {
            c.crop = r.saturating_sub(c.resolution - c.crop);
            c.resolution = r;
        }
        if let Some(s) = self.crop {
            c.crop = s;
        }
        c.rotation_augmentation |= self.rotation_augmentation;
        if self.pretrained.is_some() {
            c.pretrained = self.pretrained.clone();
            c.cnn_width = self.cnn_width.unwrap_or(64);
        }
        if let Some(k) = self.task {
            c.task.kind = k;
        }
        if let Some(l) = self.level {
            c.task.level = l;
        }
        c.validate()?;
        Ok(c)
    }
}

fn inspect(path: &Path) -> Result<()> {
    let ds = hdf5::read(path)?;
    let lengths: Vec<usize> = ds.demos.iter().map(|d| d.len()).collect();
    println!("{}", path.display());
    println!("  env: {}", ds.env_args["env_name"].as_str().unwrap_or("(no env_args)"));
    println!(
        "  demos: {}, steps: {} (length min {}, mean {:.1}, max {})",
        lengths.len(),
        ds.total(),
        lengths.iter().min().unwrap_or(&0),
        ds.total() as f64 / lengths.len().max(1) as f64,
        lengths.iter().max().unwrap_or(&0)
    );
    for (k, v) in &ds.masks {
        println!("  mask/{k}: {} demos", v.len());
    }
    let first = &ds.demos[0];
    println!(
        "  actions: {:?} {} ({:?})",
        first.actions.shape[1..].to_vec(),
        first.actions.dtype(),
        ActionFormat::detect(&ds)
    );
    for (k, a) in &first.obs {
        println!("  obs/{k}: {:?} {}", a.shape[1..].to_vec(), a.dtype());
    }
    let dim = first.actions.row();
    let mut rows: Vec<Vec<f64>> = vec![vec![]; dim];
    for d in &ds.demos {
        if let ArrayData::F64(v) = &d.actions.data {
            for (i, x) in v.iter().enumerate() {
                rows[i % dim].push(*x);
            }
        }
    }
    println!("  action statistics (per dimension: min / mean / max / std):");
    for (i, r) in rows.iter().enumerate() {
        let n = r.len().max(1) as f64;
        let mean = r.iter().sum::<f64>() / n;
        let std = (r.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
        let (lo, hi) =
            r.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
        println!("    [{i}] {lo:+.4} / {mean:+.4} / {hi:+.4} / {std:.4}");
    }
    Ok(())
}

fn experts(episodes: u64) {
    println!("scripted expert success over {episodes} seeded episodes");
    println!("| task | D0 | D1 |\n|---|---|---|");
    let mut places = vec![];
    for kind in [TaskKind::Lift, TaskKind::Stack, TaskKind::StackThree] {
        let mut rate = |level| {
            let task = Task { kind, level };
            let (ok, closings) = expert_outcomes(EnvConfig::new(task, 84), 0..episodes);
            places.push((task, ClosingPlaces::of(&closings)));
            format!("{ok}/{episodes} ({:.1}%)", 100.0 * ok as f64 / episodes as f64)
        };
        println!("| {kind} | {} | {} |", rate(Level::D0), rate(Level::D1));
    }
    println!("\nwhere the fingers closed (median cube offset, TCP travel in that step):");
    for (task, p) in places {
        println!("- {task}: {p}");
    }
}

fn print_summary(s: &mimicgen_policy::report::summary::Summary, dir: &Path) {
    if let Some(d) = &s.dataset {
        println!(
            "{} trained on {} ({}, {} train demos): {} steps, final loss {:.4}, train {:.0} s, chunk latency {:.1} ms, wall {:.0} s; no closed-loop evaluation ran (serve the checkpoint and evaluate it in {}); report in {}",
            s.method,
            d.path.display(),
            d.env_name,
            d.train_demos,
            s.train_steps,
            s.final_loss,
            s.train_seconds,
            1000.0 * s.chunk_latency_seconds,
            s.wall_seconds,
            d.env_name,
            dir.display()
        );
        return;
    }
    println!(
        "{} on {}: success {}/{} ({:.1}%, 95% CI [{:.1}, {:.1}]), train {:.0} s, eval {:.0} s, chunk latency {:.1} ms, wall {:.0} s; report in {}",
        s.method,
        s.task,
        s.successes,
        s.episodes,
        100.0 * s.success_rate,
        100.0 * s.success_ci95.0,
        100.0 * s.success_ci95.1,
        s.train_seconds,
        s.eval_seconds,
        1000.0 * s.chunk_latency_seconds,
        s.wall_seconds,
        dir.display()
    );
}

fn main_result(cli: Cli) -> Result<()> {
    let command = cli.command.unwrap_or(Command::Run(RunArgs {
        opts: Options::parse_from_defaults(),
        dataset: None,
        out: "runs/default".into(),
        quiet: false,
    }));
    match command {
        Command::Run(a) | Command::Train(a) => {
            let config = a.opts.config()?;
            let s = pipeline::run(&config, a.dataset.as_deref(), &a.out, !a.quiet)?;
            print_summary(&s, &a.out);
        }
        Command::Generate { opts, output } => {
            let config = opts.config()?;
            if output.exists() {
                return Err(Error::Invalid(format!(
                    "{} exists; nothing was overwritten",
                    output.display()
                )));
            }
            let secs = pipeline::generate_demos(&config, &output, true)?;
            println!(
                "{} demos of {} in {secs:.1} s -> {}",
                config.demos,
                config.task,
                output.display()
            );
        }
        Command::Eval { checkpoint, episodes, device, sampling } => {
            let ckpt = pipeline::resolve_checkpoint(&checkpoint)?;
            let (config, r, latency) =
                pipeline::eval_checkpoint(&ckpt, episodes, device, |c| sampling.apply(c), true)?;
            let sampler = match config.sampler {
                SamplerKind::Ddpm => format!("DDPM-{}", config.train_timesteps),
                SamplerKind::Ddim => format!("DDIM-{}", config.ddim_steps),
            };
            let (lo, hi) =
                mimicgen_policy::report::summary::wilson_95(r.success_count(), r.successes.len());
            println!(
                "{} on {} ({}, {sampler}, {} steps per chunk): success {}/{} ({:.1}%, 95% CI [{:.1}, {:.1}]), grasped a cube {}/{}, closings on a cube that held nothing {}, where the fingers closed: {}, {}, chunk latency {:.1} ms",
                config.method(),
                config.task,
                ckpt.display(),
                config.n_action_steps,
                r.success_count(),
                r.successes.len(),
                100.0 * r.success_rate(),
                100.0 * lo,
                100.0 * hi,
                r.grasp_count(),
                r.successes.len(),
                r.failed_grasps(),
                r.closing_places(),
                r.placements(&config.task),
                1000.0 * latency
            );
        }
        Command::Latency { opts, reps } => {
            let config = opts.config()?;
            let device = config.device.device();
            let policy = mimicgen_policy::policy::untrained(&config, &device)?;
            let secs = mimicgen_policy::eval::chunk_latency(&policy, &config, reps, &device)?;
            println!(
                "{} ({:?} preset, {} parameters, {:?} sampler): {:.1} ms per action chunk at batch 1",
                config.method(),
                config.preset,
                burn::module::Module::num_params(&policy),
                config.sampler,
                1000.0 * secs
            );
        }
        Command::Serve { checkpoint, host, port, device, max_batch, seed, sampling } => {
            mimicgen_policy::serve::serve(&checkpoint, &host, port, device, max_batch, seed, |c| {
                sampling.apply(c)
            })?
        }
        Command::Inspect { path } => inspect(&path)?,
        Command::Experts { episodes } => experts(episodes),
        Command::Sweep { opts, methods, seeds, out } => {
            let base = opts.config()?;
            mimicgen_policy::sweep::sweep(&base, &methods, opts.lr, seeds, &out)?;
        }
    }
    Ok(())
}

impl Options {
    fn parse_from_defaults() -> Self {
        #[derive(Parser)]
        struct Defaults {
            #[command(flatten)]
            opts: Options,
        }
        Defaults::parse_from(["mimicgen_policy"]).opts
    }
}

fn main() -> ExitCode {
    mimicgen_policy::keep_freed_memory();
    let cli = Cli::parse();
    if !matches!(cli.command, Some(Command::Serve { .. })) {
        exit_quietly_on_closed_pipe();
    }
    match main_result(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

/// `mimicgen_policy inspect F | head` ends when `head` does, as Unix tools do, instead of
/// panicking in `println!`. Rust ignores SIGPIPE so that writes fail with an error; `serve`
/// keeps that, since a client that goes away must not stop the server.
fn exit_quietly_on_closed_pipe() {
    #[cfg(unix)]
    // SAFETY: restoring a signal's default disposition; no handler runs.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn serve_and_eval_override_only_the_sampling_settings_given() {
        let sampling = |args: &[&str]| match Cli::parse_from(args).command {
            Some(Command::Serve { sampling, .. } | Command::Eval { sampling, .. }) => sampling,
            _ => unreachable!("serve or eval"),
        };
        let base = RunConfig::preset(Preset::Cpu);
        let mut c = base.clone();
        sampling(&["m", "serve", "ckpt", "--sampler", "ddpm", "--n-action-steps", "4"])
            .apply(&mut c);
        assert_eq!((c.sampler, c.ddim_steps, c.n_action_steps), (SamplerKind::Ddpm, 16, 4));
        let mut c = base.clone();
        sampling(&["m", "eval", "ckpt", "--ddim-steps", "8", "--precision", "bf16"]).apply(&mut c);
        assert_eq!((c.sampler, c.ddim_steps, c.n_action_steps), (base.sampler, 8, 8));
        assert_eq!(c.precision, Precision::Bf16);
        let mut c = base.clone();
        sampling(&["m", "serve", "ckpt"]).apply(&mut c);
        assert_eq!(c, base);
    }

    #[test]
    fn every_option_reaches_the_config() {
        let cli = Cli::parse_from([
            "mimicgen_policy",
            "train",
            "--task",
            "lift",
            "--level",
            "D0",
            "--demos",
            "7",
            "--seed",
            "3",
            "--encoder",
            "cnn",
            "--actions",
            "abs",
            "--observation",
            "in-hand+external",
            "--proprio",
            "world",
            "--fov-deg",
            "90",
            "--resolution",
            "48",
            "--crop",
            "48",
            "--group-order",
            "4",
            "--device",
            "ndarray",
            "--sampler",
            "ddpm",
            "--ddim-steps",
            "10",
            "--prediction",
            "sample",
            "--zero-init-residual",
            "false",
            "--steps",
            "20",
            "--batch-size",
            "4",
            "--data-parallel",
            "3",
            "--noise-samples",
            "2",
            "--eval-episodes",
            "5",
            "--eval-every",
            "10",
            "--down-dims",
            "8,16",
            "--equi-fields",
            "1,2,2,3,3,4",
            "--equi-keypoints",
            "2",
            "--equi-activation",
            "relu",
            "--cnn-width",
            "32",
            "--horizon",
            "12",
            "--n-obs-steps",
            "2",
            "--n-action-steps",
            "6",
            "--lr",
            "0.0005",
        ]);
        let Some(Command::Train(a)) = cli.command else { panic!("train expected") };
        let c = a.opts.config().unwrap();
        assert_eq!(c.task.to_string(), "lift D0");
        assert_eq!((c.demos, c.seed, c.group_order), (7, 3, 4));
        assert_eq!((c.encoder, c.actions), (EncoderKind::Cnn, ActionKind::Abs));
        assert_eq!(
            (c.observation, c.proprio),
            (ObservationKind::InHandExternal, ProprioKind::World)
        );
        assert_eq!((c.fov_deg, c.resolution, c.crop), (90.0, 48, 48));
        assert_eq!(
            (c.device, c.sampler, c.ddim_steps),
            (DeviceKind::Ndarray, SamplerKind::Ddpm, 10)
        );
        assert_eq!((c.steps, c.batch_size, c.eval_episodes, c.eval_every), (20, 4, 5, 10));
        assert_eq!((c.data_parallel, c.noise_samples), (3, 2));
        assert_eq!(c.down_dims, vec![8, 16]);
        assert_eq!((&c.equi_fields[..], c.equi_keypoints), (&[1, 2, 2, 3, 3, 4][..], 2));
        assert_eq!((c.equi_activation, c.cnn_width), (Activation::Relu, 32));
        assert_eq!((c.horizon, c.n_obs_steps, c.n_action_steps, c.lr), (12, 2, 6, 5e-4));
        assert_eq!(c.prediction, PredictionKind::Sample);
        assert!(!c.zero_init_residual);
        assert_eq!(c.env().in_hand.fov_deg, 90.0);
    }

    /// The configuration `mimicgen_policy train ARGS` runs.
    fn train_config(args: &[&str]) -> Result<RunConfig> {
        let cli = Cli::parse_from([&["mimicgen_policy", "train"], args].concat());
        let Some(Command::Train(a)) = cli.command else { panic!("train expected") };
        a.opts.config()
    }

    #[test]
    fn absolute_actions_default_to_world_proprioception() {
        assert_eq!(train_config(&[]).unwrap().proprio, ProprioKind::GripperRelative);
        assert_eq!(train_config(&["--actions", "abs"]).unwrap().proprio, ProprioKind::World);
        let e = train_config(&["--actions", "abs", "--proprio", "gripper-relative"]).unwrap_err();
        assert!(e.to_string().contains("--proprio world"), "{e}");
        let base = RunConfig::preset(Preset::Cpu);
        let proprio = |m| mimicgen_policy::sweep::method_config(&base, m, None).unwrap().proprio;
        assert_eq!(proprio("abs:cnn"), ProprioKind::World);
        assert_eq!(proprio("rel:cnn"), ProprioKind::GripperRelative);
    }

    #[test]
    fn each_encoder_takes_its_learning_rate_unless_lr_is_given() {
        let config = |args: &[&str]| train_config(args).unwrap().lr;
        assert_eq!(config(&[]), 1e-3);
        assert_eq!(config(&["--encoder", "cnn"]), 1e-4);
        assert_eq!(config(&["--encoder", "cnn", "--lr", "3e-4"]), 3e-4);
        assert_eq!(config(&["--lr", "3e-4", "--encoder", "equi"]), 3e-4);
        assert_eq!(config(&["--preset", "paper", "--encoder", "equi"]), 1e-4);
        let base = RunConfig::preset(Preset::Cpu);
        let lr = |m, given| mimicgen_policy::sweep::method_config(&base, m, given).unwrap().lr;
        assert_eq!((lr("rel:cnn", None), lr("rel:equi", None)), (1e-4, 1e-3));
        assert_eq!((lr("rel:cnn", Some(5e-4)), lr("rel:equi-c4", Some(5e-4))), (5e-4, 5e-4));
    }

    #[test]
    fn torchvision_weights_take_width_64_and_refuse_another() {
        let exe = std::env::current_exe().unwrap(); // any existing file
        let fa = ["--encoder", "pretrain-fa", "--pretrained", exe.to_str().unwrap()];
        assert_eq!(train_config(&fa).unwrap().cnn_width, 64);
        assert_eq!(train_config(&["--encoder", "cnn", "--cnn-width", "64"]).unwrap().cnn_width, 64);
        let err =
            train_config(&[&fa[..], &["--cnn-width", "32"]].concat()).unwrap_err().to_string();
        assert!(err.contains("width 64") && err.contains("32"), "{err}");
    }
}
