//! The websocket server: one thread per connection, all sharing one policy [`batcher`]. A
//! connection gets the metadata first, then answers each binary frame with the actions or, for
//! a bad request, a text frame naming what is wrong (the connection stays open). `GET /healthz`
//! answers 200 without a websocket.

use std::collections::VecDeque;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

use burn::tensor::Device;
use rand::{RngCore, SeedableRng};
use rmpv::Value;
use tungstenite::{Error as WsError, Message};

use super::batcher::{self, Job, ACTION7};
use super::protocol;
use super::spec::{Control, ObservationSpec, Request};
use crate::config::RunConfig;
use crate::error::{Error, Result};
use crate::policy::Policy;
use crate::sim::Observation;

/// What every connection shares.
struct Shared {
    metadata: Vec<u8>,
    spec: ObservationSpec,
    n_action_steps: usize,
    jobs: Mutex<mpsc::Sender<Job>>,
    seeds: Mutex<rand::rngs::StdRng>,
    verbose: bool,
}

/// A bound server (see the module docs).
pub struct Server {
    listener: TcpListener,
    shared: Arc<Shared>,
}

impl Server {
    /// Binds `addr` (`host:port`; port 0 picks a free one) and starts the policy worker.
    /// `metadata` is sent to every client after the handshake; requests without a noise seed
    /// draw one from a generator seeded with `seed`.
    pub fn bind(
        addr: &str,
        policy: Policy,
        config: &RunConfig,
        metadata: &serde_json::Value,
        device: Device,
        max_batch: usize,
        seed: u64,
    ) -> Result<Self> {
        let listener = TcpListener::bind(addr)
            .map_err(|e| Error::Invalid(format!("cannot listen on {addr}: {e}")))?;
        listener
            .set_nonblocking(true)
            .map_err(|e| Error::Invalid(format!("cannot listen on {addr}: {e}")))?;
        let (jobs, _worker) = batcher::spawn(policy, config.clone(), device, max_batch);
        let shared = Arc::new(Shared {
            metadata: protocol::encode(&protocol::from_json(metadata)),
            spec: ObservationSpec::new(config),
            n_action_steps: config.n_action_steps,
            jobs: Mutex::new(jobs),
            seeds: Mutex::new(rand::rngs::StdRng::seed_from_u64(seed)),
            verbose: true,
        });
        Ok(Self { listener, shared })
    }

    /// The address it listens on.
    pub fn local_addr(&self) -> SocketAddr {
        self.listener.local_addr().expect("a bound listener")
    }

    /// No log line per connection (bad requests are still logged).
    pub fn quiet(mut self) -> Self {
        Arc::get_mut(&mut self.shared).expect("not yet serving").verbose = false;
        self
    }

    /// Accepts connections until `stop` is set, then stops listening and returns; open
    /// connections are closed when the process exits.
    pub fn run_until(self, stop: &AtomicBool) -> Result<()> {
        while !stop.load(Ordering::Relaxed) {
            match self.listener.accept() {
                Ok((stream, peer)) => {
                    let shared = self.shared.clone();
                    std::thread::spawn(move || connection(stream, peer, &shared));
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    std::thread::sleep(Duration::from_millis(10));
                }
                Err(e) => eprintln!("serve: accept failed: {e}"),
            }
        }
        Ok(())
    }
}

/// Answers `GET /healthz` (from a plain HTTP client) with 200; returns whether it did.
fn health_check(stream: &mut TcpStream) -> std::io::Result<bool> {
    let mut line = [0u8; 16];
    let deadline = Instant::now() + Duration::from_secs(5);
    let n = loop {
        let n = stream.peek(&mut line)?;
        if n == 0 || n == line.len() || line[..n].contains(&b'\n') || Instant::now() > deadline {
            break n;
        }
        std::thread::sleep(Duration::from_millis(1));
    };
    let head = &line[..n];
    if !(head.starts_with(b"GET /healthz ") || head.starts_with(b"GET /healthz?")) {
        return Ok(false);
    }
    let mut request = Vec::new();
    let mut byte = [0u8; 1];
    while !request.ends_with(b"\r\n\r\n") && request.len() < 16 << 10 {
        if stream.read(&mut byte)? == 0 {
            break;
        }
        request.push(byte[0]);
    }
    stream.write_all(
        b"HTTP/1.1 200 OK\r\nContent-Type: text/plain\r\nContent-Length: 3\r\nConnection: close\r\n\r\nOK\n",
    )?;
    Ok(true)
}

fn connection(mut stream: TcpStream, peer: SocketAddr, shared: &Shared) {
    let _ = stream.set_nonblocking(false);
    let _ = stream.set_nodelay(true);
    let _ = stream.set_read_timeout(Some(Duration::from_secs(10)));
    match health_check(&mut stream) {
        Ok(true) => return,
        Ok(false) => {}
        Err(e) => {
            eprintln!("serve: {peer}: {e}");
            return;
        }
    }
    let mut ws = match tungstenite::accept(stream) {
        Ok(ws) => ws,
        Err(e) => {
            eprintln!("serve: {peer}: websocket handshake failed: {e}");
            return;
        }
    };
    let _ = ws.get_mut().set_read_timeout(None);
    if shared.verbose {
        eprintln!("serve: {peer} connected");
    }
    if let Err(e) = ws.send(Message::binary(shared.metadata.clone())) {
        eprintln!("serve: {peer}: {e}");
        return;
    }
    let mut history: VecDeque<Observation> = VecDeque::new();
    let mut prev_total_ms: Option<f64> = None;
    loop {
        let frame = match ws.read() {
            Ok(Message::Binary(b)) => b,
            Ok(Message::Text(_)) => {
                let e = "expected a binary frame of msgpack (openpi-client's msgpack_numpy), got a text frame";
                eprintln!("serve: {peer}: bad request: {e}");
                if ws.send(Message::text(e)).is_err() {
                    break;
                }
                continue;
            }
            Ok(_) => continue,
            Err(WsError::ConnectionClosed | WsError::AlreadyClosed) => break,
            Err(e) => {
                if shared.verbose {
                    eprintln!("serve: {peer}: {e}");
                }
                break;
            }
        };
        let start = Instant::now();
        let reply = match answer(&frame, &mut history, prev_total_ms, shared) {
            Ok(bytes) => Message::binary(bytes),
            Err(e) => {
                eprintln!("serve: {peer}: bad request: {e}");
                Message::text(e)
            }
        };
        if ws.send(reply).is_err() {
            break;
        }
        prev_total_ms = Some(1e3 * start.elapsed().as_secs_f64());
    }
    if shared.verbose {
        eprintln!("serve: {peer} closed");
    }
}

/// The reply to one frame: the packed answer, or the error text.
fn answer(
    frame: &[u8],
    history: &mut VecDeque<Observation>,
    prev_total_ms: Option<f64>,
    shared: &Shared,
) -> std::result::Result<Vec<u8>, String> {
    let entries = protocol::decode_map(frame)?;
    let (steps, new_episode, noise_seed) = match shared.spec.parse(&entries)? {
        Request::Control(c) => {
            let word = match c {
                Control::EpisodeStart | Control::EpisodeEnd => {
                    history.clear();
                    if c == Control::EpisodeStart {
                        "episode_start"
                    } else {
                        "episode_end"
                    }
                }
                Control::Other(_) => "ignored",
            };
            return Ok(protocol::encode(&protocol::map(vec![("__ack__", Value::from(word))])));
        }
        Request::Infer { steps, new_episode, noise_seed } => (steps, new_episode, noise_seed),
    };
    let n = shared.spec.n_obs_steps;
    if new_episode {
        history.clear();
    }
    if steps.len() == n && n > 1 {
        *history = steps.into();
    } else {
        let o = steps.into_iter().next().expect("one step");
        while history.len() < n {
            history.push_back(o.clone());
        }
        history.push_back(o);
        while history.len() > n {
            history.pop_front();
        }
    }
    let seed = noise_seed.unwrap_or_else(|| shared.seeds.lock().expect("seeds").next_u64());
    let (tx, rx) = mpsc::channel();
    let sent = Instant::now();
    let job = Job { history: history.clone(), seed, queued: sent, reply: tx };
    shared
        .jobs
        .lock()
        .expect("jobs")
        .send(job)
        .map_err(|_| "the policy worker has stopped".to_string())?;
    let chunk = rx.recv().map_err(|_| "the policy worker has stopped".to_string())??;
    let mut timing = vec![
        ("infer_ms", Value::F64(1e3 * sent.elapsed().as_secs_f64())),
        ("batch_ms", Value::F64(chunk.infer_ms)),
        ("queue_ms", Value::F64(chunk.queue_ms)),
        ("batch_size", Value::from(chunk.batch_size as u64)),
    ];
    if let Some(t) = prev_total_ms {
        timing.push(("prev_total_ms", Value::F64(t)));
    }
    Ok(protocol::encode(&protocol::map(vec![
        ("actions", protocol::ndarray_f32(&[shared.n_action_steps, ACTION7], &chunk.actions)),
        ("server_timing", protocol::map(timing)),
    ])))
}
