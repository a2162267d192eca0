//! The trainer: the learning-rate schedule, logs and checkpoints, exact resume, and a
//! checkpoint from another configuration.

use std::collections::HashMap;

use burn::module::{Module, ModuleVisitor, Param, ParamId};
use burn::tensor::{Device, Tensor, TensorData};
use diffusion::error::DiffusionError;
use diffusion::policy::ObservationBatch;
use diffusion::trainer::{BatchSource, Trainer, TrainerConfig};

mod common;
use common::{obs, policy};

/// The trainers of these tests seed and draw from flex's one generator; they take turns, so that
/// each run's draws follow its own seeds.
static GENERATOR: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// +1 / -1 actions chosen by a hash of the step: the same data on every run.
struct Toy;

impl BatchSource for Toy {
    fn batch(
        &mut self,
        step: usize,
        device: &Device,
    ) -> diffusion::Result<(ObservationBatch, Tensor<3>)> {
        let v: Vec<f32> = (0..16)
            .flat_map(|i| {
                let h = (step * 31 + i * 17) % 7;
                std::iter::repeat_n(if h < 3 { 1.0 } else { -1.0 }, 4)
            })
            .collect();
        Ok((obs(16, device), Tensor::from_data(TensorData::new(v, [16, 4, 1]), device)))
    }
}

struct Params(HashMap<String, Vec<f32>>, Vec<String>);
impl ModuleVisitor for Params {
    fn enter_module(&mut self, name: &str, _: &str) {
        self.1.push(name.to_string());
    }
    fn exit_module(&mut self, _: &str, _: &str) {
        self.1.pop();
    }
    fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
        let _: ParamId = p.id;
        self.0.insert(self.1.join("."), p.val().into_data().try_to_vec().unwrap());
    }
}

fn params<M: Module>(m: &M) -> HashMap<String, Vec<f32>> {
    let mut v = Params(HashMap::new(), vec![]);
    m.visit(&mut v);
    v.0
}

fn config() -> TrainerConfig {
    TrainerConfig::new(10)
        .with_warmup_steps(3)
        .with_lr(1e-3)
        .with_max_grad_norm(Some(1.0))
        .with_progress(false)
}

#[test]
fn learning_rate_warms_up_from_zero_then_decays_to_zero() {
    let c = TrainerConfig::new(1000).with_warmup_steps(500).with_lr(1e-4);
    assert_eq!(c.lr_at(0), 0.0);
    assert!((c.lr_at(250) - 5e-5).abs() < 1e-15);
    assert!((c.lr_at(500) - 1e-4).abs() < 1e-15);
    assert!((c.lr_at(750) - 5e-5).abs() < 1e-12);
    assert!(c.lr_at(1000).abs() < 1e-15);
}

#[test]
fn resume_reproduces_an_uninterrupted_run() {
    let _turn = GENERATOR.lock().unwrap_or_else(|e| e.into_inner());
    let device = Device::flex().autodiff();
    let root = std::env::temp_dir().join(format!("equi-trainer-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    // 10 steps straight, from the same initial weights as the interrupted run.
    let init = policy(&device);
    let mut straight =
        Trainer::new(init.clone(), config(), device.clone(), root.join("a")).unwrap();
    straight.train(&mut Toy, 10).unwrap();
    // 5 steps, checkpoint, a fresh trainer resumed from it, 5 more steps.
    let mut first = Trainer::new(init, config(), device.clone(), root.join("b")).unwrap();
    first.train(&mut Toy, 5).unwrap();
    let ckpt = first.save().unwrap();
    assert!(ckpt.join("model.bpk").is_file() && ckpt.join("optim.bpk").is_file());
    // A freshly initialised trainer (other weights, a progress bar) restored from the checkpoint.
    let shown = config().with_progress(true);
    let mut resumed = Trainer::new(policy(&device), shown, device.clone(), root.join("b"))
        .unwrap()
        .resume()
        .unwrap();
    assert_eq!(resumed.step, 5);
    for (k, v) in params(&first.policy) {
        assert_eq!(v, params(&resumed.policy)[&k], "{k} differs right after loading");
    }
    resumed.train(&mut Toy, 10).unwrap();
    let (a, b) = (params(&straight.policy), params(&resumed.policy));
    assert_eq!(a.len(), b.len());
    let mut checked = 0;
    for (k, va) in &a {
        let vb = &b[k];
        for (x, y) in va.iter().zip(vb) {
            assert!((x - y).abs() <= 1e-6, "{k}: {x} vs {y}");
            checked += 1;
        }
    }
    assert!(checked > 1000);
    let (ea, eb) = (params(&straight.ema.model), params(&resumed.ema.model));
    for (k, va) in &ea {
        for (x, y) in va.iter().zip(&eb[k]) {
            assert!((x - y).abs() <= 1e-6, "ema {k}: {x} vs {y}");
        }
    }
    let log = std::fs::read_to_string(root.join("a/metrics.jsonl")).unwrap();
    assert_eq!(log.lines().count(), 10);
    assert!(log.lines().next().unwrap().starts_with("{\"step\": 1, \"loss\": "));
    // Another trainer configuration is refused, naming both.
    let other =
        Trainer::new(policy(&device), config().with_lr(5e-4), device.clone(), root.join("b"))
            .unwrap();
    let e = other.resume().err().expect("a mismatching config must fail");
    assert!(
        matches!(e, DiffusionError::Config { .. }) && e.to_string().contains("trainer config"),
        "{e}"
    );
    // A checkpoint of another policy configuration (wider U-Net) is refused too.
    let wide = {
        use diffusion::normalizer::{LinearNormalizer, NormalizerMode};
        let a = LinearNormalizer::fit(&[-1.0, 1.0], 1, &[NormalizerMode::Range], &device).unwrap();
        let p = LinearNormalizer::fit(&[0.0, 0.0], 1, &[NormalizerMode::Range], &device).unwrap();
        let mut cfg = common::config();
        cfg.unet = cfg.unet.clone().with_down_dims(vec![32, 64]);
        cfg.init(common::Blind { features: 1 }, a, p, &device).unwrap()
    };
    let e = Trainer::new(wide, config(), device.clone(), root.join("b"))
        .unwrap()
        .resume()
        .err()
        .expect("must fail");
    assert!(e.to_string().contains("model.bpk (another model configuration?)"), "{e}");
    let _ = std::fs::remove_dir_all(&root);
}

/// Toy's actions, with each sample's proprioception its own value in [-1, 1] (so that a part
/// given another part's observations would learn something else).
struct Distinct;

impl BatchSource for Distinct {
    fn batch(
        &mut self,
        step: usize,
        device: &Device,
    ) -> diffusion::Result<(ObservationBatch, Tensor<3>)> {
        let (mut obs, actions) = Toy.batch(step, device)?;
        let p: Vec<f32> = (0..16).map(|i| ((i * 5 + step) % 16) as f32 / 7.5 - 1.0).collect();
        obs.proprio = Tensor::from_data(TensorData::new(p, [16, 1, 1]), device);
        Ok((obs, actions))
    }
}

#[test]
fn data_parallel_parts_train_as_the_whole_batch() {
    let _turn = GENERATOR.lock().unwrap_or_else(|e| e.into_inner());
    use diffusion::normalizer::{LinearNormalizer, NormalizerMode};
    let device = Device::flex().autodiff();
    let root = std::env::temp_dir().join(format!("equi-trainer-dp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let fit =
        |lo, hi| LinearNormalizer::fit(&[lo, hi], 1, &[NormalizerMode::Range], &device).unwrap();
    let init = common::config()
        .init(common::Blind { features: 1 }, fit(-1.0, 1.0), fit(-1.0, 1.0), &device)
        .unwrap();
    let run = |parts: usize, draws: usize| {
        let dir = root.join(format!("parts-{parts}-draws-{draws}"));
        let mut t =
            Trainer::new(init.clone(), config().with_noise_samples(draws), device.clone(), dir)
                .unwrap()
                .with_data_parallel(parts);
        let losses: Vec<f32> = (0..4).map(|_| t.train_step(&mut Distinct).unwrap()).collect();
        (losses, params(&t.policy))
    };
    let mut first_losses = vec![];
    // Two noise draws per window: a part must take its own windows' draws.
    for draws in [1, 2] {
        let (losses, whole) = run(1, draws);
        // 3 parts of 5, 5 and 6 samples: each part's loss weighs by its size.
        for parts in [2, 3] {
            let (l, p) = run(parts, draws);
            for (a, b) in losses.iter().zip(&l) {
                let what = format!("{parts} parts, {draws} draws");
                assert!((a - b).abs() <= 1e-6 * a.abs().max(1.0), "{what}: loss {b} vs {a}");
            }
            let mut checked = 0;
            for (k, va) in &whole {
                for (x, y) in va.iter().zip(&p[k]) {
                    assert!((x - y).abs() <= 1e-5, "{parts} parts, {draws} draws, {k}: {y} vs {x}");
                    checked += 1;
                }
            }
            assert!(checked > 1000);
        }
        first_losses.push(losses[0]);
    }
    assert!((first_losses[0] - first_losses[1]).abs() > 1e-4, "{first_losses:?}");
    let _ = std::fs::remove_dir_all(&root);
}

/// Toy's actions with one observation fewer than action windows.
struct Short;

impl BatchSource for Short {
    fn batch(
        &mut self,
        step: usize,
        device: &Device,
    ) -> diffusion::Result<(ObservationBatch, Tensor<3>)> {
        let (_, actions) = Toy.batch(step, device)?;
        Ok((obs(15, device), actions))
    }
}

#[test]
fn a_batch_with_fewer_observations_than_actions_is_refused() {
    let _turn = GENERATOR.lock().unwrap_or_else(|e| e.into_inner());
    let device = Device::flex().autodiff();
    let dir = std::env::temp_dir().join(format!("equi-trainer-short-{}", std::process::id()));
    for parts in [1, 2] {
        let mut t = Trainer::new(policy(&device), config(), device.clone(), &dir)
            .unwrap()
            .with_data_parallel(parts);
        let e = t.train_step(&mut Short).unwrap_err();
        assert!(e.to_string().contains("15 observations for 16 action windows"), "{parts}: {e}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
