//! The policy sees the same inputs in training and in closed-loop evaluation: a window built
//! from a recorded demo (HDF5 round trip included) equals the observation batch evaluation
//! builds from the live episode at the same step, and decoding the window's encoded actions at
//! the current pose gives back the recorded absolute targets.

use std::collections::VecDeque;

use burn::tensor::Device;
use mimicgen_policy::config::{ActionKind, ObservationKind, Preset, RunConfig};
use mimicgen_policy::dataset::batches::WindowBatches;
use mimicgen_policy::dataset::generate::generate;
use mimicgen_policy::dataset::{ActionFormat, Trajectory};
use mimicgen_policy::eval::observation_batch;
use mimicgen_policy::expert::Expert;
use mimicgen_policy::sim::{Env, Observation};
use mimicgen_policy::train::window_spec;

fn values<const D: usize>(t: burn::tensor::Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

#[test]
fn training_windows_match_what_evaluation_feeds_the_policy() {
    let device = Device::flex();
    for (actions, observation, n_obs) in [
        (ActionKind::Rel, ObservationKind::InHand, 1),
        (ActionKind::Abs, ObservationKind::InHandExternal, 2),
    ] {
        let mut cfg = RunConfig::preset(Preset::Cpu);
        (cfg.actions, cfg.observation, cfg.n_obs_steps) = (actions, observation, n_obs);
        let ds = generate(cfg.env(), 1, 5, 0.0, || {});
        let dir = std::env::temp_dir().join(format!("equi-inputs-{}-{n_obs}", std::process::id()));
        let path = dir.join("one.hdf5");
        mimicgen_policy::dataset::hdf5::write(&path, &ds).unwrap();
        let ds = mimicgen_policy::dataset::hdf5::read(&path).unwrap();
        let t = Trajectory::from_demo(
            &path,
            &ds.demos[0],
            ActionFormat::detect(&ds),
            cfg.resolution,
            n_obs == 2,
        )
        .unwrap();
        let b = WindowBatches::new(
            vec![t.clone()],
            window_spec(&cfg),
            cfg.horizon,
            cfg.n_action_steps,
            1,
            cfg.crop,
            0,
        )
        .unwrap();

        // The same episode live (demo 0 of generate(.., seed 5) is episode 5 when it succeeds).
        let mut env = Env::new(cfg.env(), 5);
        // The generator's expert: perturbed, the executed pose stepped, the clean one recorded.
        let mut expert = Expert::new(&cfg.task, &env.world, 5).perturbed(5);
        let mut history: VecDeque<Observation> = VecDeque::new();
        let off = (cfg.resolution - cfg.crop) / 2;
        let mut checked = 0;
        while env.steps < t.len() {
            let step = env.steps;
            let o = env.observe();
            while history.len() < n_obs {
                history.push_back(o.clone());
            }
            history.push_back(o);
            history.pop_front();
            if step >= b.len() {
                break;
            }
            // Window `step` starts at `step - (n_obs - 1)` (pad_before = n_obs - 1), so its
            // last observation step is `step`.
            let i = step;
            assert_eq!(b.steps(i).1[n_obs - 1], step);
            let (train_obs, train_actions) = b.gather(&[i], &[(off, off)], &device).unwrap();
            let (eval_obs, currents) = observation_batch(&cfg, &[&history], &device).unwrap();
            assert_eq!(
                values(train_obs.images),
                values(eval_obs.images),
                "{actions:?} step {step}: images differ"
            );
            let (p, q) = (values(train_obs.proprio), values(eval_obs.proprio));
            assert!(
                p.iter().zip(&q).all(|(a, b)| (a - b).abs() < 1e-6),
                "step {step}: proprio {p:?} vs {q:?}"
            );
            // The gripper state of the current step ends with the TCP's height.
            let z = history.back().expect("a history").eef_pos[2] as f32;
            let last = q[q.len() - 1];
            assert!((last - z).abs() < 1e-6, "step {step}: proprio ends with {last}, not z {z}");
            // Decoding the encoded window at the live pose gives the recorded targets.
            let mut flat = values(train_actions);
            cfg.actions.representation().decode_batch(&currents, &mut flat, cfg.horizon).unwrap();
            let (_, steps) = b.steps(i);
            for (k, &s) in steps.iter().enumerate() {
                let want = t.actions[s].0.action10(t.actions[s].1);
                for d in 0..10 {
                    assert!(
                        (flat[k * 10 + d] as f64 - want[d]).abs() < 1e-4,
                        "step {step} horizon {k} [{d}]"
                    );
                }
            }
            checked += 1;
            let (_, grip) = expert.act(&env.world);
            env.step(&expert.executed(), grip);
        }
        assert!(checked > 20, "{checked} steps");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
