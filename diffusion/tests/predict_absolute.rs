//! Decoding a sampled chunk back to absolute poses with the policy's action representation.

use burn::tensor::{Device, Tensor};
use diffusion::normalizer::{LinearNormalizer, NormalizerMode};
use diffusion::policy::{DiffusionPolicyConfig, ObservationBatch};
use diffusion::scheduler::DdpmSchedulerConfig;
use diffusion::unet::ConditionalUnet1dConfig;
use equi_core::se3::{ActionRepresentation, Pose};

mod common;
use common::Blind;

#[test]
fn relative_chunks_decode_at_the_current_pose() {
    let d = Device::flex();
    // The sampled chunk is decoded as poses; a fixed noise draw keeps its 6-D rotations away
    // from the rare degenerate pair that an unseeded draw could give.
    d.seed(11);
    let identity = [NormalizerMode::Identity; 10];
    let actions = LinearNormalizer::fit(&[0.0; 10], 10, &identity, &d).unwrap();
    let proprio = LinearNormalizer::fit(&[0.0, 0.0], 1, &[NormalizerMode::Range], &d).unwrap();
    let config = DiffusionPolicyConfig::new(
        1,
        ConditionalUnet1dConfig::new(10)
            .with_down_dims(vec![16, 32])
            .with_diffusion_step_embed_dim(16),
        DdpmSchedulerConfig::new().with_num_train_timesteps(20),
    )
    .with_horizon(8)
    .with_n_obs_steps(2)
    .with_n_action_steps(4)
    .with_action_representation(ActionRepresentation::Relative);
    let policy = config.init(Blind { features: 1 }, actions, proprio, &d).unwrap();
    let obs = ObservationBatch {
        images: Tensor::zeros([2, 2, 1, 2, 2], &d),
        proprio: Tensor::zeros([2, 2, 1], &d),
    };
    let t = Pose::from_pos_axis_angle([0.3, -0.1, 0.2], [0.0, 0.0, 1.2]).unwrap();
    let sampled = policy.sample_horizon(&obs).unwrap();
    let rel: Vec<f32> = sampled.clone().into_data().try_to_vec().unwrap();
    let chunk = policy.decode_chunk(sampled, &[t, Pose::identity()]).unwrap();
    assert_eq!(chunk.repaired_rotations, 0);
    let abs = chunk.actions;
    assert_eq!(policy.predict_absolute(&obs, &[t, Pose::identity()]).unwrap().actions.len(), 80);
    assert_eq!(abs.len(), 2 * 4 * 10);
    // Element 0 at chunk step s is T * a[1 + s]; element 1 (identity pose) is a[1 + s] itself.
    for s in 0..4 {
        let a = &rel[(1 + s) * 10..(2 + s) * 10];
        let a64: Vec<f64> = a.iter().map(|&v| v as f64).collect();
        let (pose, grip) = Pose::from_action10(&a64).unwrap();
        let want = (t * pose).action10(grip);
        for k in 0..10 {
            assert!((abs[s * 10 + k] as f64 - want[k]).abs() < 1e-4, "step {s}, value {k}");
        }
        let b = &rel[(8 + 1 + s) * 10..(8 + 2 + s) * 10];
        let (pose_b, grip_b) =
            Pose::from_action10(&b.iter().map(|&v| v as f64).collect::<Vec<_>>()).unwrap();
        let got = &abs[(4 + s) * 10..(5 + s) * 10];
        for (k, w) in pose_b.action10(grip_b).iter().enumerate() {
            assert!((got[k] as f64 - w).abs() < 1e-4);
        }
    }
    let e = policy.predict_absolute(&obs, &[t]).unwrap_err();
    assert!(e.to_string().contains("1 current poses for a batch of 2"), "{e}");

    // A sampled step whose rotation rows are parallel is executed as "no turn" and counted,
    // where decoding it strictly would abort an evaluation.
    let mut horizon: Vec<f32> =
        (0..8).flat_map(|_| Pose::identity().action10(1.0)).map(|x| x as f32).collect();
    horizon[2 * 10 + 3..2 * 10 + 9].copy_from_slice(&[1.0, 0.0, 0.0, 2.0, 0.0, 0.0]);
    let horizon = Tensor::<3>::from_data(burn::tensor::TensorData::new(horizon, [1, 8, 10]), &d);
    let chunk = policy.decode_chunk(horizon, &[t]).unwrap();
    assert_eq!(chunk.repaired_rotations, 1);
    // Chunk step 1 is horizon step 2 (n_obs_steps 2): the current pose itself.
    let step: Vec<f64> = chunk.actions[10..20].iter().map(|&x| x as f64).collect();
    let (pose, _) = Pose::from_action10(&step).unwrap();
    assert!(pose.rotation().angle_to(&t.rotation()) < 1e-5);
}
