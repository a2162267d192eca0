//! DDPM / DDIM against diffusers: betas, alphas_cumprod, add_noise, step outputs (epsilon and
//! sample prediction, clipping on and off, DDIM eta 0 and 1, set_alpha_to_one, steps_offset).
//! Vectors from `reference/diffusers_schedulers.py` (diffusers 0.43, torch 2.16, float32),
//! compared to 1e-6 absolute + 1e-6 relative; betas and alphas_cumprod to the bit.

use std::collections::HashMap;

use burn::tensor::{Device, Tensor, TensorData};
use diffusion::scheduler::{
    BetaSchedule, DdimSchedulerConfig, DdpmSchedulerConfig, PredictionType,
};

const SHAPE: [usize; 3] = [2, 4, 3];

fn reference() -> HashMap<String, Vec<f64>> {
    include_str!("reference/diffusers_schedulers.txt")
        .lines()
        .map(|l| {
            let mut it = l.split_whitespace();
            let name = it.next().unwrap().to_string();
            (name, it.map(|v| v.parse().unwrap()).collect())
        })
        .collect()
}

/// The script's deterministic inputs.
fn pattern(seed: f64, dev: &Device) -> Tensor<3> {
    let v: Vec<f32> = (0..24)
        .map(|i| {
            let i = i as f64;
            ((0.37 * i + seed).sin() * 1.3 + 0.2 * (1.7 * i * seed + 0.1).cos()) as f32
        })
        .collect();
    Tensor::from_data(TensorData::new(v, SHAPE), dev)
}

fn close(name: &str, got: &[f64], want: &[f64]) {
    assert_eq!(got.len(), want.len(), "{name}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!((g - w).abs() <= 1e-6 + 1e-6 * w.abs(), "{name}[{i}]: {g} vs diffusers {w}");
    }
}

fn vals(t: Tensor<3>) -> Vec<f64> {
    t.into_data().try_to_vec::<f32>().unwrap().into_iter().map(f64::from).collect()
}

const SCHEDULES: [(&str, BetaSchedule); 3] = [
    ("linear", BetaSchedule::Linear),
    ("scaled_linear", BetaSchedule::ScaledLinear),
    ("squaredcos_cap_v2", BetaSchedule::SquaredCosCapV2),
];

#[test]
fn schedules_and_add_noise_match_diffusers() {
    let r = reference();
    let dev = Device::flex();
    for (name, schedule) in SCHEDULES {
        let s = DdpmSchedulerConfig::new().with_beta_schedule(schedule).init().unwrap();
        close(&format!("{name}.betas"), s.betas(), &r[&format!("{name}.betas")]);
        let ac: Vec<f64> = s.alphas_cumprod().iter().map(|&a| a as f64).collect();
        close(&format!("{name}.alphas_cumprod"), &ac, &r[&format!("{name}.alphas_cumprod")]);
        let noisy = s.add_noise(pattern(1.0, &dev), pattern(2.0, &dev), &[3, 77]).unwrap();
        close(&format!("{name}.add_noise"), &vals(noisy), &r[&format!("{name}.add_noise")]);
    }
}

#[test]
fn ddpm_steps_match_diffusers() {
    let r = reference();
    let dev = Device::flex();
    let mut checked = 0;
    for (name, schedule) in SCHEDULES {
        for (pname, pred) in
            [("epsilon", PredictionType::Epsilon), ("sample", PredictionType::Sample)]
        {
            for clip in [true, false] {
                let s = DdpmSchedulerConfig::new()
                    .with_beta_schedule(schedule)
                    .with_prediction_type(pred)
                    .with_clip_sample(clip)
                    .init()
                    .unwrap();
                for t in [99, 50, 1, 0] {
                    let tag = format!(
                        "{name}.ddpm.{pname}.{}.t{t}",
                        if clip { "clip" } else { "noclip" }
                    );
                    // Zero noise: the step returns the posterior mean.
                    let zeros = Tensor::zeros(SHAPE, &dev);
                    let out =
                        s.step(pattern(3.0, &dev), t, pattern(4.0, &dev), Some(zeros)).unwrap();
                    close(
                        &format!("{tag}.mean"),
                        &vals(out.prev_sample),
                        &r[&format!("{tag}.mean")],
                    );
                    close(
                        &format!("{tag}.x0"),
                        &vals(out.pred_original_sample),
                        &r[&format!("{tag}.x0")],
                    );
                    if t > 0 {
                        close(
                            &format!("{tag}.std"),
                            &[s.variance(t).unwrap().sqrt() as f64],
                            &r[&format!("{tag}.std")],
                        );
                    }
                    let prev = s.previous_timestep(t).unwrap().map(|p| p as f64).unwrap_or(-1.0);
                    close(&format!("{tag}.prev_t"), &[prev], &r[&format!("{tag}.prev_t")]);
                    checked += 1;
                }
            }
        }
    }
    assert_eq!(checked, 48);
}

#[test]
fn ddim_steps_match_diffusers() {
    let r = reference();
    let dev = Device::flex();
    let mut checked = 0;
    for (name, schedule) in SCHEDULES {
        for set_one in [true, false] {
            for offset in [0, 1] {
                for (pname, pred) in
                    [("epsilon", PredictionType::Epsilon), ("sample", PredictionType::Sample)]
                {
                    let s = DdimSchedulerConfig::new()
                        .with_beta_schedule(schedule)
                        .with_set_alpha_to_one(set_one)
                        .with_steps_offset(offset)
                        .with_prediction_type(pred)
                        .init(10)
                        .unwrap();
                    let tag = format!("{name}.ddim.{pname}.one{}.off{offset}", set_one as u8);
                    let ts: Vec<f64> = s.timesteps().iter().map(|&t| t as f64).collect();
                    close(&format!("{tag}.timesteps"), &ts, &r[&format!("{tag}.timesteps")]);
                    for t in [s.timesteps()[0], s.timesteps()[5], s.timesteps()[9]] {
                        for eta in [0.0, 1.0] {
                            let out = s
                                .step(
                                    pattern(3.0, &dev),
                                    t,
                                    pattern(4.0, &dev),
                                    eta,
                                    Some(pattern(5.0, &dev)),
                                )
                                .unwrap();
                            let key = format!("{tag}.t{t}.eta{}", eta as u8);
                            close(
                                &format!("{key}.prev"),
                                &vals(out.prev_sample),
                                &r[&format!("{key}.prev")],
                            );
                            close(
                                &format!("{key}.x0"),
                                &vals(out.pred_original_sample),
                                &r[&format!("{key}.x0")],
                            );
                            checked += 1;
                        }
                    }
                }
            }
        }
    }
    assert_eq!(checked, 144);
}

#[test]
fn bad_scheduler_input_is_an_error() {
    let dev = Device::flex();
    let s = DdpmSchedulerConfig::new().init().unwrap();
    let e = s.step(pattern(1.0, &dev), 100, pattern(2.0, &dev), None).unwrap_err();
    assert!(e.to_string().contains("timestep 100 is outside the schedule (0..100)"), "{e}");
    assert!(DdpmSchedulerConfig::new().with_num_train_timesteps(0).init().is_err());
    assert!(DdpmSchedulerConfig::new()
        .with_beta_schedule(BetaSchedule::Linear)
        .with_beta_start(0.5)
        .with_beta_end(0.1)
        .init()
        .is_err());
    assert!(DdimSchedulerConfig::new().init(0).is_err());
    let ok = DdpmSchedulerConfig::new().with_trained_betas(Some(vec![0.01; 100])).init().unwrap();
    assert!((ok.alphas_cumprod()[1] - 0.99 * 0.99).abs() < 1e-6);
    let e = DdpmSchedulerConfig::new().with_trained_betas(Some(vec![0.1; 3])).init().unwrap_err();
    assert!(e.to_string().contains("3 betas for 100 training timesteps"), "{e}");
    assert!(DdimSchedulerConfig::new().init(101).is_err());
    let e = s.add_noise(pattern(1.0, &dev), pattern(2.0, &dev), &[1]).unwrap_err();
    assert!(e.to_string().contains("add_noise"), "{e}");
}

#[test]
fn betas_and_alphas_cumprod_match_diffusers_to_the_bit() {
    // diffusers holds both as float32; the linear schedules come from torch's float32 linspace.
    let r = reference();
    for (name, schedule) in SCHEDULES {
        for t in [1usize, 2, 7, 1000, 1001] {
            let s = DdpmSchedulerConfig::new()
                .with_beta_schedule(schedule)
                .with_num_train_timesteps(t)
                .init()
                .unwrap();
            let key = format!("{name}.T{t}.betas");
            let want = &r[&key];
            assert_eq!(s.betas().len(), want.len(), "{key}: length");
            let off: Vec<usize> =
                (0..t).filter(|&i| s.betas()[i] as f32 != want[i] as f32).collect();
            assert!(
                off.is_empty(),
                "{key}: {} of {t} differ from diffusers, first {:?}",
                off.len(),
                off.first()
            );
            let key = format!("{name}.T{t}.alphas_cumprod");
            let want = &r[&key];
            let off: Vec<usize> =
                (0..t).filter(|&i| s.alphas_cumprod()[i] != want[i] as f32).collect();
            assert!(
                off.is_empty(),
                "{key}: {} of {t} differ from diffusers, first {:?}",
                off.len(),
                off.first()
            );
        }
    }
}
