//! Serving speed on loopback: `target/release/examples/serve_throughput [CHECKPOINT]
//! [--requests N] [--out FILE.json]`.
//!
//! Starts `serve`'s server in this process on a free port (the checkpoint's policy, or the CPU
//! preset's with random weights), then measures (1) the in-process batch-1 call
//! (`serve::batcher::infer`) against the round trip of one websocket client, whose difference
//! is what serving adds per chunk, and (2) chunks per second with 1, 4 and 16 clients sending
//! at once, each request a real first observation of the built-in task. Prints a table and
//! writes it as JSON.

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Instant;

use burn::tensor::Device;
use diffusion::policy::SamplingWeights;
use mimicgen_policy::config::{Preset, RunConfig};
use mimicgen_policy::dataset::keys;
use mimicgen_policy::serve::{batcher, metadata, protocol, Server};
use mimicgen_policy::sim::{Env, Observation};
use tungstenite::Message;

fn request(o: &Observation) -> Vec<u8> {
    let n = (o.in_hand.len() / 3).isqrt();
    let f = |v: &[f64]| {
        protocol::ndarray_f32(&[v.len()], &v.iter().map(|&x| x as f32).collect::<Vec<_>>())
    };
    protocol::encode(&protocol::map(vec![
        (keys::IN_HAND, protocol::pack_ndarray("|u1", &[n, n, 3], o.in_hand.clone())),
        (keys::EEF_POS, f(&o.eef_pos)),
        (keys::EEF_QUAT, f(&o.eef_quat)),
        (keys::GRIPPER_QPOS, f(&o.gripper_qpos)),
    ]))
}

/// Each of `clients` threads connects and sends `per_client` requests back to back; returns
/// the wall seconds and every round trip (ms).
fn drive(addr: SocketAddr, frame: &[u8], clients: usize, per_client: usize) -> (f64, Vec<f64>) {
    let barrier = Arc::new(std::sync::Barrier::new(clients));
    let start = Instant::now();
    let threads: Vec<_> = (0..clients)
        .map(|_| {
            let (frame, barrier) = (frame.to_vec(), barrier.clone());
            std::thread::spawn(move || {
                let (mut ws, _) = tungstenite::connect(format!("ws://{addr}")).expect("connects");
                ws.read().expect("metadata");
                barrier.wait();
                (0..per_client)
                    .map(|_| {
                        let t = Instant::now();
                        ws.send(Message::binary(frame.clone())).unwrap();
                        let Message::Binary(_) = ws.read().unwrap() else {
                            panic!("an error reply")
                        };
                        1e3 * t.elapsed().as_secs_f64()
                    })
                    .collect::<Vec<f64>>()
            })
        })
        .collect();
    let times: Vec<f64> = threads.into_iter().flat_map(|t| t.join().unwrap()).collect();
    (start.elapsed().as_secs_f64(), times)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    mimicgen_policy::keep_freed_memory();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let flag = |name: &str| args.iter().position(|a| a == name).map(|i| args[i + 1].clone());
    let requests: usize = flag("--requests").map_or(24, |s| s.parse().expect("a count"));
    let out = flag("--out").unwrap_or_else(|| "serve_throughput.json".into());
    let checkpoint = args.first().filter(|a| !a.starts_with("--")).cloned();
    let device = Device::flex();
    let (config, policy, name) = match &checkpoint {
        Some(c) => {
            let ckpt =
                mimicgen_policy::pipeline::resolve_checkpoint(c.as_ref()).expect("a checkpoint");
            let (config, policy) =
                mimicgen_policy::train::load_checkpoint(&ckpt, &device).expect("loads");
            (config, policy, ckpt.display().to_string())
        }
        None => {
            let config = RunConfig::preset(Preset::Cpu);
            let policy = mimicgen_policy::policy::untrained(&config, &device).expect("builds");
            (config, policy, "CPU preset, random weights".to_string())
        }
    };
    let o = Env::new(config.env(), 1_000_000).observe();
    let history: VecDeque<Observation> =
        std::iter::repeat_n(o.clone(), config.n_obs_steps).collect();
    let meta = metadata(&config, "in-process".as_ref(), 64);
    let server = Server::bind("127.0.0.1:0", policy.clone(), &config, &meta, device.clone(), 64, 0)
        .expect("binds")
        .quiet();
    let addr = server.local_addr();
    let stop: &'static AtomicBool = Box::leak(Box::new(AtomicBool::new(false)));
    std::thread::spawn(move || server.run_until(stop));

    let frame = request(&o);
    let (mut ws, _) = tungstenite::connect(format!("ws://{addr}")).expect("connects");
    ws.read().expect("metadata");
    // Alternated pairs (in-process call, then the same through the socket), so the machine's
    // drift hits both alike; the overhead is the median of the pairs' differences.
    let (mut inp, mut srv, mut diff) = (vec![], vec![], vec![]);
    // The weights laid out once, as the server's worker does.
    let exported = policy.encoder.export();
    let encoder = exported.prepare();
    let weights = SamplingWeights { unet: policy.unet_convs().unwrap(), encoder: &encoder };
    for k in 0..requests + 2 {
        let t = Instant::now();
        batcher::infer(&policy, &weights, &config, &[&history], &[k as u64], &device).unwrap();
        let a = 1e3 * t.elapsed().as_secs_f64();
        let t = Instant::now();
        ws.send(Message::binary(frame.clone())).unwrap();
        let Message::Binary(_) = ws.read().unwrap() else { panic!("an error reply") };
        let b = 1e3 * t.elapsed().as_secs_f64();
        if k >= 2 {
            inp.push(a);
            srv.push(b);
            diff.push(b - a);
        }
    }
    drop(ws);
    let (inp, srv, over) = (median(inp), median(srv), median(diff));
    println!("policy: {} ({name})", config.method());
    println!("batch 1: in-process {inp:.2} ms, served {srv:.2} ms (medians of {requests} alternated pairs): serving adds {over:.2} ms per chunk (median difference)");
    println!("| clients | chunks/s | median round trip (ms) |\n|---|---|---|");
    let mut rows = vec![];
    for clients in [1usize, 4, 16] {
        let per = (requests / clients).max(4);
        let (wall, times) = drive(addr, &frame, clients, per);
        let rate = (clients * per) as f64 / wall;
        let rt = median(times);
        println!("| {clients} | {rate:.1} | {rt:.1} |");
        rows.push(serde_json::json!({"clients": clients, "requests": clients * per, "chunks_per_second": rate, "median_round_trip_ms": rt}));
    }
    let json = serde_json::json!({
        "policy": config.method(), "checkpoint": name,
        "batch1_in_process_ms": inp, "batch1_served_ms": srv, "serving_overhead_ms": over,
        "concurrent": rows,
    });
    std::fs::write(&out, serde_json::to_string_pretty(&json).unwrap()).expect("writes");
    println!("written to {out}");
}
