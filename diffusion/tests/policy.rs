//! DiffusionPolicy end to end on toy data: it learns a bimodal action distribution (what a
//! regression policy cannot: an MSE regressor on this data collapses to the mean, 0), and
//! rejects bad input.

use burn::module::Module;
use burn::optim::{AdamWConfig, GradientsParams};
use burn::tensor::{Device, Distribution, Tensor};
use diffusion::normalizer::{LinearNormalizer, NormalizerMode};
use diffusion::policy::ObservationBatch;

mod common;
use common::{config, obs, policy, Blind};

const STEPS: usize = 400;

/// The tests of this file draw from flex's one generator (weights, noise); they take turns, so
/// that each one's draws follow its own seed.
static GENERATOR: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn learns_both_modes_of_a_bimodal_action() {
    let _turn = GENERATOR.lock().unwrap_or_else(|e| e.into_inner());
    let device = Device::flex().autodiff();
    device.seed(11);
    let mut policy = policy(&device);
    let mut optim =
        AdamWConfig::new().with_beta_1(0.95).with_epsilon(1e-8).with_weight_decay(1e-6).init();
    let batch = 64;
    for _ in 0..STEPS {
        // +1 or -1 with equal chance, the same for the whole horizon.
        let sign =
            Tensor::<3>::random([batch, 1, 1], Distribution::Bernoulli(0.5), &device) * 2.0 - 1.0;
        let actions = sign.repeat_dim(1, 4);
        let loss = policy.compute_loss(&obs(batch, &device), actions).unwrap();
        let grads = GradientsParams::from_grads(loss.backward(), &policy);
        policy = optim.step(1e-3, policy, grads);
    }
    let eval = policy.valid();
    check_modes("DDPM-50", &eval);
    // DDIM with 10 steps on the same network keeps both modes.
    check_modes("DDIM-10", &eval.with_sampler(diffusion::policy::Sampler::Ddim(10)).unwrap());
}

/// 200 samples: each mode in 30-70%, under 5% in [-0.5, 0.5].
fn check_modes(name: &str, policy: &diffusion::policy::DiffusionPolicy<common::Blind>) {
    let samples: Vec<f32> = policy
        .predict_action(&obs(200, &Device::flex()))
        .unwrap()
        .narrow(1, 0, 1)
        .into_data()
        .try_to_vec()
        .unwrap();
    let frac = |f: &dyn Fn(f32) -> bool| {
        samples.iter().filter(|&&v| f(v)).count() as f64 / samples.len() as f64
    };
    let (plus, minus, middle) =
        (frac(&|v| v > 0.5), frac(&|v| v < -0.5), frac(&|v| v.abs() <= 0.5));
    println!("{name} modes: +1 {plus:.2}, -1 {minus:.2}, in between {middle:.3}");
    assert!(
        (0.3..=0.7).contains(&plus) && (0.3..=0.7).contains(&minus),
        "{name}: +1 {plus}, -1 {minus}"
    );
    assert!(middle < 0.05, "{name}: in between {middle}");
}

#[test]
fn bad_input_names_what_differs() {
    let _turn = GENERATOR.lock().unwrap_or_else(|e| e.into_inner());
    let d = Device::flex();
    let p = policy(&d);
    let e = p.compute_loss(&obs(2, &d), Tensor::zeros([2, 3, 1], &d)).unwrap_err();
    assert!(e.to_string().contains("expected [B, 4, 1]"), "{e}");
    let bad_obs = ObservationBatch {
        images: Tensor::zeros([2, 2, 1, 2, 2], &d),
        proprio: Tensor::zeros([2, 2, 1], &d),
    };
    let e = p.compute_loss(&bad_obs, Tensor::zeros([2, 4, 1], &d)).unwrap_err();
    assert!(e.to_string().contains("expected [B, 1, C, H, W]"), "{e}");
    let nan = Tensor::<3>::zeros([2, 4, 1], &d) / 0.0;
    let e = p.compute_loss(&obs(2, &d), nan).unwrap_err();
    assert!(e.to_string().contains("NaN"), "{e}");
    let (noise, ts) = p.draw_noise(3, &d);
    let e = p.loss_with(&obs(2, &d), Tensor::zeros([2, 4, 1], &d), noise, &ts).unwrap_err();
    assert!(e.to_string().contains("noise [3, 4, 1] and 3 timesteps for actions [2, 4, 1]"), "{e}");
    let (noise, ts) = p.draw_noise(2, &d);
    assert!(p.loss_with(&obs(2, &d), Tensor::zeros([2, 4, 1], &d), noise, &ts[..1]).is_err());
    // Sampling in parts cuts the batch: images and proprioception of different batch sizes are
    // refused by name, with one part or several.
    let mixed = ObservationBatch { images: obs(3, &d).images, proprio: obs(2, &d).proprio };
    let e = p.sample_horizon_from(&obs(2, &d), Tensor::zeros([2, 4, 1], &d), &[], 1).unwrap_err();
    assert!(e.to_string().contains("0 step noises for [2, 4, 1] and 49 noised steps"), "{e}");
    for parts in [1, 2] {
        let e = p.sample_horizon_in_parts(&mixed, parts).unwrap_err();
        assert!(
            e.to_string()
                .contains("[3, 1, 1, 2, 2] and proprio [2, 1, 1] have different batch sizes"),
            "{e}"
        );
    }
    let actions = LinearNormalizer::fit(&[-1.0, 1.0], 1, &[NormalizerMode::Range], &d).unwrap();
    let proprio = LinearNormalizer::fit(&[0.0, 0.0], 1, &[NormalizerMode::Range], &d).unwrap();
    let e = config()
        .with_horizon(1)
        .with_n_action_steps(2)
        .with_n_obs_steps(1)
        .init(Blind { features: 1 }, actions, proprio, &d)
        .unwrap_err();
    assert!(
        e.to_string().contains("horizon 1 is shorter than n_obs_steps + n_action_steps - 1 = 2"),
        "{e}"
    );
}

#[test]
fn sampling_in_parts_gives_every_sample_the_whole_batchs_draws() {
    let _turn = GENERATOR.lock().unwrap_or_else(|e| e.into_inner());
    use diffusion::policy::Sampler;
    let device = Device::flex();
    let fit = |lo, hi| LinearNormalizer::fit(&[lo, hi], 1, &[NormalizerMode::Range], &device);
    for sampler in [Sampler::Ddpm, Sampler::Ddim(5)] {
        let policy = config()
            .with_sampler(sampler)
            .init(Blind { features: 1 }, fit(-1.0, 1.0).unwrap(), fit(-1.0, 1.0).unwrap(), &device)
            .unwrap();
        // Each sample its own proprioception, so a part conditioned on another part's
        // observations (or denoising another part's noise) would differ.
        let b = 7;
        let proprio: Vec<f32> = (0..b).map(|i| i as f32 / 3.0 - 1.0).collect();
        let obs = ObservationBatch {
            images: Tensor::zeros([b, 1, 1, 2, 2], &device),
            proprio: Tensor::from_data(burn::tensor::TensorData::new(proprio, [b, 1, 1]), &device),
        };
        // Fixed draws, not the device's generator (tests running at once share it).
        let fixed = |k: usize| {
            let v: Vec<f32> = (0..b * 4)
                .map(|i| (((i + 7 * k) as f64 * 0.618).fract() * 4.0 - 2.0) as f32)
                .collect();
            Tensor::<3>::from_data(burn::tensor::TensorData::new(v, [b, 4, 1]), &device)
        };
        let noise: Vec<Tensor<3>> = (1..=policy.noised_steps()).map(fixed).collect();
        assert_eq!(noise.len(), if sampler == Sampler::Ddpm { 49 } else { 0 });
        let sample = |parts: usize| -> Vec<f32> {
            let x = policy.sample_horizon_from(&obs, fixed(0), &noise, parts).unwrap();
            assert_eq!(x.dims(), [b, 4, 1]);
            x.into_data().try_to_vec().unwrap()
        };
        let whole = sample(1);
        assert!(whole.iter().any(|&v| (v - whole[0]).abs() > 1e-3), "{sampler:?}: {whole:?}");
        // 3 parts of 2, 2 and 3 samples; more parts than samples is one part per sample.
        for parts in [2, 3, 7, 9] {
            let got = sample(parts);
            for (i, (a, g)) in whole.iter().zip(&got).enumerate() {
                assert!((a - g).abs() <= 1e-6, "{sampler:?}, {parts} parts, value {i}: {g} vs {a}");
            }
        }
    }
}

#[test]
fn several_noise_draws_per_window_average_their_losses() {
    let _turn = GENERATOR.lock().unwrap_or_else(|e| e.into_inner());
    use burn::tensor::TensorData;
    let device = Device::flex();
    let fit = |lo, hi| LinearNormalizer::fit(&[lo, hi], 1, &[NormalizerMode::Range], &device);
    let policy = config()
        .init(Blind { features: 1 }, fit(-1.0, 1.0).unwrap(), fit(-1.0, 1.0).unwrap(), &device)
        .unwrap();
    // Each window its own proprioception and actions, so a draw paired with another window's
    // condition or target would give another loss.
    let (b, k) = (3, 2);
    let proprio: Vec<f32> = (0..b).map(|i| i as f32 - 1.0).collect();
    let obs = ObservationBatch {
        images: Tensor::zeros([b, 1, 1, 2, 2], &device),
        proprio: Tensor::from_data(TensorData::new(proprio, [b, 1, 1]), &device),
    };
    let acts: Vec<f32> = (0..b * 4).map(|i| ((i as f64 * 0.37).sin()) as f32).collect();
    let actions = Tensor::<3>::from_data(TensorData::new(acts, [b, 4, 1]), &device);
    let v: Vec<f32> =
        (0..k * b * 4).map(|i| ((i as f64 * 0.618).fract() * 4.0 - 2.0) as f32).collect();
    let noise = Tensor::<3>::from_data(TensorData::new(v, [k * b, 4, 1]), &device);
    let timesteps = [3, 40, 17, 8, 29, 49];
    let loss = |noise: Tensor<3>, ts: &[usize]| -> f32 {
        policy.loss_with(&obs, actions.clone(), noise, ts).unwrap().into_scalar()
    };
    let both = loss(noise.clone(), &timesteps);
    // Draw j of window i is row k i + j.
    let single: Vec<f32> = (0..k)
        .map(|j| {
            let rows: Vec<i64> = (0..b).map(|i| (k * i + j) as i64).collect();
            let idx = Tensor::<1, burn::tensor::Int>::from_data(
                TensorData::new(rows.clone(), [b]),
                &device,
            );
            let ts: Vec<usize> = rows.iter().map(|&r| timesteps[r as usize]).collect();
            loss(noise.clone().select(0, idx), &ts)
        })
        .collect();
    assert!((single[0] - single[1]).abs() > 1e-3, "draws too alike: {single:?}");
    let mean = (single[0] + single[1]) / 2.0;
    assert!((both - mean).abs() <= 1e-5 * mean.abs().max(1.0), "{both} vs {mean} ({single:?})");
    // Rows that are not a whole number of draws per window are refused.
    let e = policy.loss_with(&obs, actions.clone(), noise.narrow(0, 0, 5), &timesteps[..5]);
    assert!(e.unwrap_err().to_string().contains("noise [5, 4, 1] and 5 timesteps"));
}
