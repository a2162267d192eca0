//! `serve` end to end on loopback: a websocket client (tungstenite here, the real
//! `openpi-client` from PyPI when `EQUI_PYTHON` names a Python with it) reads the metadata,
//! gets the actions the in-process policy gives for the same observations and noise seeds,
//! is told what is wrong with bad requests and keeps being served, and shares the server with
//! another client.

use std::collections::VecDeque;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use burn::tensor::Device;
use diffusion::policy::SamplingWeights;
use mimicgen_policy::config::{Preset, RunConfig};
use mimicgen_policy::dataset::keys;
use mimicgen_policy::policy::{untrained, with_sampling_weights, Policy};
use mimicgen_policy::serve::{batcher, metadata, protocol, Server};
use mimicgen_policy::sim::{Env, Observation};
use rmpv::Value;
use tungstenite::Message;

struct Running {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Drop for Running {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.join().unwrap();
        }
    }
}

fn start(policy: &Policy, config: &RunConfig) -> Running {
    let meta = metadata(config, std::path::Path::new("runs/x/step-00000042"), 16);
    let server =
        Server::bind("127.0.0.1:0", policy.clone(), config, &meta, Device::flex(), 16, 0).unwrap();
    let addr = server.local_addr();
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let thread = std::thread::spawn(move || server.run_until(&flag).unwrap());
    Running { addr, stop, thread: Some(thread) }
}

type Ws = tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<TcpStream>>;

/// Connects and returns the socket and the metadata.
fn connect(addr: SocketAddr) -> (Ws, Vec<(String, Value)>) {
    let (mut ws, _) = tungstenite::connect(format!("ws://{addr}")).unwrap();
    let Message::Binary(b) = ws.read().unwrap() else { panic!("metadata first, as binary") };
    (ws, protocol::decode_map(&b).unwrap())
}

fn get<'a>(m: &'a [(String, Value)], k: &str) -> &'a Value {
    &m.iter().find(|(n, _)| n == k).unwrap_or_else(|| panic!("no '{k}'")).1
}

/// A decoded top-level reply.
type Reply = Vec<(String, Value)>;

/// What the server answers: the actions and the whole reply, or the error text.
fn ask(ws: &mut Ws, request: &Value) -> Result<(Vec<f32>, Reply), String> {
    ask_raw(ws, Message::binary(protocol::encode(request)))
}

fn ask_raw(ws: &mut Ws, m: Message) -> Result<(Vec<f32>, Reply), String> {
    ws.send(m).unwrap();
    match ws.read().unwrap() {
        Message::Text(t) => Err(t.as_str().to_string()),
        Message::Binary(b) => {
            let m = protocol::decode_map(&b).unwrap();
            let a = protocol::ndarray(get(&m, "actions")).unwrap();
            assert_eq!(a.dtype, "<f4");
            let v = a.to_f64().unwrap().into_iter().map(|x| x as f32).collect();
            Ok((v, m))
        }
        other => panic!("unexpected {other:?}"),
    }
}

fn observation(config: &RunConfig, seed: u64) -> Observation {
    Env::new(config.env(), seed).observe()
}

fn request(o: &Observation, extra: Vec<(&str, Value)>) -> Value {
    let n = (o.in_hand.len() / 3).isqrt();
    let f = |v: &[f64]| {
        protocol::pack_ndarray("<f8", &[v.len()], v.iter().flat_map(|x| x.to_le_bytes()).collect())
    };
    let mut entries = vec![
        (keys::IN_HAND, protocol::pack_ndarray("|u1", &[n, n, 3], o.in_hand.clone())),
        (keys::EEF_POS, f(&o.eef_pos)),
        (keys::EEF_QUAT, f(&o.eef_quat)),
        (keys::GRIPPER_QPOS, f(&o.gripper_qpos)),
    ];
    entries.extend(extra);
    protocol::map(entries)
}

/// One chunk in process, sampled with `weights`.
fn chunk_with(
    policy: &Policy,
    weights: &SamplingWeights,
    config: &RunConfig,
    history: &[&Observation],
    seed: u64,
) -> Vec<f32> {
    let h: VecDeque<Observation> = history.iter().map(|&o| o.clone()).collect();
    batcher::infer(policy, weights, config, &[&h], &[seed], &Device::flex()).unwrap().remove(0)
}

/// The chunk in process, with the weights laid out as the server's worker lays them out.
fn in_process(
    policy: &Policy,
    config: &RunConfig,
    history: &[&Observation],
    seed: u64,
) -> Vec<f32> {
    with_sampling_weights(policy, |w| Ok(chunk_with(policy, w, config, history, seed))).unwrap()
}

/// The chunk in process through the policy's own equivariant modules (no export).
fn in_process_modules(
    policy: &Policy,
    config: &RunConfig,
    history: &[&Observation],
    seed: u64,
) -> Vec<f32> {
    chunk_with(policy, &policy.sampling_weights().unwrap(), config, history, seed)
}

fn assert_close(got: &[f32], want: &[f32], tol: f32, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!((g - w).abs() <= tol, "{what}: value {i}: served {g}, in process {w}");
    }
}

fn seeded(seed: u64) -> Vec<(&'static str, Value)> {
    vec![("__noise_seed__", Value::from(seed))]
}

#[test]
fn served_actions_equal_the_in_process_policy_and_bad_requests_are_answered() {
    let config = RunConfig::preset(Preset::Cpu);
    let device = Device::flex();
    device.seed(1);
    let policy = untrained(&config, &device).unwrap();
    let server = start(&policy, &config);
    let (mut ws, meta) = connect(server.addr);
    assert_eq!(get(&meta, "n_action_steps").as_u64(), Some(config.n_action_steps as u64));
    assert_eq!(get(&meta, "checkpoint_step").as_u64(), Some(42));
    assert_eq!(get(&meta, "action_representation").as_str(), Some("rel"));
    assert_eq!(get(&meta, "episode_start_key").as_str(), Some("__episode_start__"));
    let obs = get(&meta, "observation").as_map().unwrap();
    assert_eq!(obs.len(), 4, "eye-in-hand image, eef pos and quat, fingers");

    let o = observation(&config, 3);
    let want = in_process(&policy, &config, &[&o], 5);
    let (got, reply) = ask(&mut ws, &request(&o, seeded(5))).unwrap();
    assert_close(&got, &want, 1e-6, "seed 5");
    // The server encodes with the exported encoder, whose sums round differently (Winograd
    // products, fused layers): 1.2e-5 at most measured over repeated runs beside other load.
    let modules = in_process_modules(&policy, &config, &[&o], 5);
    assert_close(&got, &modules, 1e-4, "seed 5, the policy's modules");
    assert_eq!(got.len(), config.n_action_steps * 7);
    let timing = get(&reply, "server_timing").as_map().unwrap();
    assert!(timing
        .iter()
        .any(|(k, v)| k.as_str() == Some("infer_ms") && v.as_f64().unwrap() > 0.0));

    // Bad requests: a text frame naming the key and the expected shape, then service goes on.
    let n = config.resolution;
    let mut bad_image = o.clone();
    bad_image.in_hand.truncate(3 * n * (n - 1));
    let bytes = |o: &Observation| request(o, vec![]);
    let mut nan = o.clone();
    nan.eef_pos[1] = f64::NAN;
    let missing = {
        let Value::Map(mut m) = bytes(&o) else { unreachable!() };
        m.retain(|(k, _)| k.as_str() != Some(keys::GRIPPER_QPOS));
        Value::Map(m)
    };
    let cases: Vec<(Message, String)> = vec![
        (Message::binary(vec![0x85, 0xa1]), "not a msgpack value".into()),
        (Message::text("hello"), "expected a binary frame".into()),
        (
            Message::binary(protocol::encode(&missing)),
            format!(
                "missing observation key '{}' (float32 or float64 of shape [2])",
                keys::GRIPPER_QPOS
            ),
        ),
        (
            Message::binary(protocol::encode(&{
                let Value::Map(mut m) = bytes(&o) else { unreachable!() };
                m[0].1 = protocol::pack_ndarray("|u1", &[n - 1, n, 3], bad_image.in_hand.clone());
                Value::Map(m)
            })),
            format!(
                "'{}': shape [{}, {n}, 3], expected uint8 of shape [{n}, {n}, 3]",
                keys::IN_HAND,
                n - 1
            ),
        ),
        (
            Message::binary(protocol::encode(&{
                let Value::Map(mut m) = bytes(&o) else { unreachable!() };
                m[1].1 = protocol::ndarray_f32(&[3], &[0.0; 3]);
                m[0].1 = protocol::ndarray_f32(&[n, n, 3], &vec![0.0; n * n * 3]);
                Value::Map(m)
            })),
            format!("'{}': dtype <f4, expected uint8", keys::IN_HAND),
        ),
        (
            Message::binary(protocol::encode(&bytes(&nan))),
            format!("'{}': value NaN at flat index 1 is not finite", keys::EEF_POS),
        ),
    ];
    for (m, message) in cases {
        let e = ask_raw(&mut ws, m).unwrap_err();
        assert!(e.contains(&message), "{e}\n  should contain: {message}");
        let (again, _) = ask(&mut ws, &request(&o, seeded(5))).unwrap();
        assert_close(&again, &want, 1e-6, "after a bad request");
    }

    // openpi's control messages.
    ws.send(Message::binary(protocol::encode(&protocol::map(vec![(
        "__ctrl__",
        Value::from("episode_start"),
    )]))))
    .unwrap();
    let Message::Binary(ack) = ws.read().unwrap() else { panic!("a binary ack") };
    let ack = protocol::decode_map(&ack).unwrap();
    assert_eq!(get(&ack, "__ack__").as_str(), Some("episode_start"));

    // Two clients at once, each with its own seed: each gets its own actions.
    let o2 = observation(&config, 4);
    let addr = server.addr;
    let clients: Vec<_> = [(o.clone(), 21u64), (o2.clone(), 22)]
        .into_iter()
        .map(|(o, seed)| {
            std::thread::spawn(move || {
                let (mut ws, _) = connect(addr);
                (0..3)
                    .map(|_| ask(&mut ws, &request(&o, seeded(seed))).unwrap().0)
                    .collect::<Vec<_>>()
            })
        })
        .collect();
    for (c, (o, seed)) in clients.into_iter().zip([(&o, 21), (&o2, 22)]) {
        let want = in_process(&policy, &config, &[o], seed);
        for got in c.join().unwrap() {
            assert_close(&got, &want, 1e-5, &format!("concurrent client, seed {seed}"));
        }
    }

    // GET /healthz answers 200 without a websocket.
    let mut s = TcpStream::connect(server.addr).unwrap();
    s.write_all(b"GET /healthz HTTP/1.1\r\nHost: localhost\r\n\r\n").unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).unwrap();
    assert!(text.starts_with("HTTP/1.1 200 OK") && text.ends_with("OK\n"), "{text}");
}

#[test]
fn the_history_holds_the_last_observations_and_restarts_with_an_episode() {
    let mut config = RunConfig::preset(Preset::Cpu);
    config.n_obs_steps = 2;
    let device = Device::flex();
    device.seed(2);
    let policy = untrained(&config, &device).unwrap();
    let server = start(&policy, &config);
    let (mut ws, _) = connect(server.addr);
    let (a, b, c) = (observation(&config, 1), observation(&config, 2), observation(&config, 3));
    let mut send = |o: &Observation, extra| ask(&mut ws, &request(o, extra)).unwrap().0;
    assert_close(
        &send(&a, seeded(1)),
        &in_process(&policy, &config, &[&a, &a], 1),
        1e-6,
        "first step padded",
    );
    assert_close(
        &send(&b, seeded(1)),
        &in_process(&policy, &config, &[&a, &b], 1),
        1e-6,
        "two steps",
    );
    assert_close(
        &send(&c, seeded(1)),
        &in_process(&policy, &config, &[&b, &c], 1),
        1e-6,
        "the last two",
    );
    let mut flag = seeded(1);
    flag.push(("__episode_start__", Value::Boolean(true)));
    assert_close(
        &send(&c, flag),
        &in_process(&policy, &config, &[&c, &c], 1),
        1e-6,
        "a new episode",
    );
}

/// The real `openpi-client` (PyPI) drives the server: `EQUI_PYTHON` names a Python that has it
/// (`.ci/run` makes one); without it this test says so and checks nothing.
#[test]
fn the_real_openpi_client_drives_the_server() {
    let Ok(python) = std::env::var("EQUI_PYTHON") else {
        eprintln!("skipped: set EQUI_PYTHON to a Python with openpi-client (see .ci/run)");
        return;
    };
    let config = RunConfig::preset(Preset::Cpu);
    let device = Device::flex();
    device.seed(3);
    let policy = untrained(&config, &device).unwrap();
    let server = start(&policy, &config);
    let dir =
        std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").into());
    let out = std::env::temp_dir().join(format!("equi-openpi-{}.json", std::process::id()));
    let status = std::process::Command::new(&python)
        .arg(format!("{dir}/tests/openpi_client_check.py"))
        .args(["--port", &server.addr.port().to_string(), "--out", out.to_str().unwrap()])
        .status()
        .expect("EQUI_PYTHON runs");
    assert!(status.success(), "openpi_client_check.py failed");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let _ = std::fs::remove_file(&out);
    let requests = report["requests"].as_array().unwrap();
    assert!(requests.len() >= 3, "{report}");
    for r in requests {
        let floats = |k: &str| -> Vec<f64> {
            r["obs"][k].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect()
        };
        let o = Observation {
            in_hand: r["obs"][keys::IN_HAND]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_u64().unwrap() as u8)
                .collect(),
            external: None,
            eef_pos: floats(keys::EEF_POS).try_into().unwrap(),
            eef_quat: floats(keys::EEF_QUAT).try_into().unwrap(),
            gripper_qpos: floats(keys::GRIPPER_QPOS).try_into().unwrap(),
        };
        let want = in_process(&policy, &config, &[&o], r["seed"].as_u64().unwrap());
        let got: Vec<f32> =
            r["actions"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap() as f32).collect();
        let tol = if r["concurrent"].as_bool().unwrap() { 1e-5 } else { 1e-6 };
        assert_close(&got, &want, tol, r["what"].as_str().unwrap());
    }
}
