//! `mimicgen_policy serve`: a trained policy behind openpi's websocket protocol, so that
//! `openpi_client.websocket_client_policy.WebsocketClientPolicy` drives it unchanged.
//!
//! A connection receives the [`metadata`] (observation keys, shapes and dtypes, the action
//! layout, the policy's study choices), then sends one observation per request (robomimic's
//! keys, one step, or the whole `n_obs_steps` history stacked on a leading axis) and receives
//! `{"actions": float32 [n_action_steps, 7], "server_timing": {...}}`: absolute world-frame
//! `[pos, axis-angle, gripper]`, robosuite's absolute OSC_POSE input. The server keeps each
//! connection's last `n_obs_steps` observations (padded with the first at an episode's start,
//! as evaluation does); a new connection, openpi's `{"__ctrl__": "episode_start"}` (answered
//! `{"__ack__": "episode_start"}`) or `"__episode_start__": True` in an observation start a
//! new episode. Requests that arrive together from several connections share one batched
//! policy call ([`batcher`]).

pub mod batcher;
pub mod protocol;
pub mod server;
pub mod spec;

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::ValueEnum;

pub use server::Server;
pub use spec::{ObservationSpec, CONTROL_KEY, EPISODE_START_KEY, NOISE_SEED_KEY};

use crate::config::{DeviceKind, RunConfig, SamplerKind};
use crate::error::Result;

/// The step of a checkpoint folder named `step-N`.
pub fn checkpoint_step(checkpoint: &Path) -> Option<u64> {
    checkpoint.file_name()?.to_str()?.strip_prefix("step-")?.parse().ok()
}

/// Everything a client needs to drive the policy of `config` loaded from `checkpoint`.
pub fn metadata(config: &RunConfig, checkpoint: &Path, max_batch: usize) -> serde_json::Value {
    let name = |v: &dyn Fn() -> Option<clap::builder::PossibleValue>| {
        v().map(|p| p.get_name().to_string()).unwrap_or_default()
    };
    let sampler = match config.sampler {
        SamplerKind::Ddpm => format!("ddpm-{}", config.train_timesteps),
        SamplerKind::Ddim => format!("ddim-{}", config.ddim_steps),
    };
    serde_json::json!({
        "server": "equi mimicgen_policy serve",
        "version": env!("CARGO_PKG_VERSION"),
        "policy": "diffusion policy",
        "method": config.method(),
        "encoder": name(&|| config.encoder.to_possible_value()),
        "group": format!("C{}", config.group_order),
        "action_representation": name(&|| config.actions.to_possible_value()),
        "proprio": name(&|| config.proprio.to_possible_value()),
        "checkpoint": checkpoint.display().to_string(),
        "checkpoint_step": checkpoint_step(checkpoint),
        "trained_on": config.dataset.as_ref().map(|d| serde_json::to_value(d).expect("serialisable")),
        "observation": ObservationSpec::new(config).describe(),
        "image_size": config.resolution,
        "crop": config.crop,
        "n_obs_steps": config.n_obs_steps,
        "horizon": config.horizon,
        "n_action_steps": config.n_action_steps,
        "sampler": sampler,
        "precision": name(&|| config.precision.to_possible_value()),
        "action": {
            "key": "actions",
            "shape": [config.n_action_steps, batcher::ACTION7],
            "dtype": "float32",
            "layout": ["x", "y", "z", "axis_angle_x", "axis_angle_y", "axis_angle_z", "gripper"],
            "frame": "world",
            "rotation": "axis-angle (rad) of the absolute target orientation",
            "gripper": "-1 open, +1 closed",
            "controller": "robosuite OSC_POSE with input_type absolute, input_ref_frame world",
        },
        "history": format!(
            "the server keeps each connection's last {} observation(s); send one step per \
             request, or all {} stacked on a leading axis",
            config.n_obs_steps, config.n_obs_steps
        ),
        "episode_start_key": EPISODE_START_KEY,
        "noise_seed_key": NOISE_SEED_KEY,
        "control_key": CONTROL_KEY,
        "control": ["episode_start", "episode_end"],
        "max_batch": max_batch,
    })
}

static SIGNALLED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    SIGNALLED.store(true, Ordering::Relaxed);
}

/// Serves the checkpoint (a `step-N` folder or a run folder's latest) on `host:port` until
/// Ctrl-C or SIGTERM; `adjust` changes the saved configuration's sampling settings (sampler,
/// DDIM steps, executed steps per chunk) before the policy is built, and the metadata reports
/// the adjusted values.
pub fn serve(
    checkpoint: &Path,
    host: &str,
    port: u16,
    device: DeviceKind,
    max_batch: usize,
    seed: u64,
    adjust: impl FnOnce(&mut RunConfig),
) -> Result<()> {
    let ckpt = crate::pipeline::resolve_checkpoint(checkpoint)?;
    let d = device.device();
    let (config, policy) = crate::train::load_checkpoint_as(&ckpt, &d, |c| {
        c.device = device;
        adjust(c);
    })?;
    let meta = metadata(&config, &ckpt, max_batch);
    let server =
        Server::bind(&format!("{host}:{port}"), policy, &config, &meta, d, max_batch, seed)?;
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
    }
    eprintln!(
        "serve: {} (step {}) on ws://{} ({:?}); Ctrl-C stops",
        config.method(),
        checkpoint_step(&ckpt).map_or("?".into(), |s| s.to_string()),
        server.local_addr(),
        device
    );
    server.run_until(&SIGNALLED)?;
    eprintln!("serve: stopped");
    Ok(())
}
