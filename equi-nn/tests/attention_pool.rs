//! AttentionPool2d against CLIP's PyTorch definition (values from
//! `reference/attention_pool.py`, committed).

use std::collections::HashMap;

use burn::module::Param;
use burn::nn::Linear;
use burn::tensor::{Device, Tensor, TensorData};
use equi_nn::encoder::AttentionPool2dConfig;

fn reference() -> HashMap<String, Vec<f32>> {
    include_str!("reference/attention_pool.txt")
        .lines()
        .map(|l| {
            let mut it = l.split_whitespace();
            (it.next().unwrap().to_string(), it.map(|v| v.parse().unwrap()).collect())
        })
        .collect()
}

/// A burn Linear from PyTorch's `[out, in]` weight and bias.
fn linear(r: &HashMap<String, Vec<f32>>, name: &str, out: usize, inp: usize, d: &Device) -> Linear {
    let w = Tensor::<2>::from_data(
        TensorData::new(r[&format!("{name}.weight")].clone(), [out, inp]),
        d,
    );
    let b = Tensor::<1>::from_data(TensorData::new(r[&format!("{name}.bias")].clone(), [out]), d);
    Linear { weight: Param::from_tensor(w.transpose()), bias: Some(Param::from_tensor(b)) }
}

#[test]
fn attention_pool_matches_pytorch() {
    let r = reference();
    let d = Device::flex();
    let mut pool = AttentionPool2dConfig::new(3, 16, 4).with_output_dim(Some(8)).init(&d).unwrap();
    pool.positional_embedding = Param::from_tensor(Tensor::from_data(
        TensorData::new(r["positional_embedding"].clone(), [10, 16]),
        &d,
    ));
    pool.q_proj = linear(&r, "q_proj", 16, 16, &d);
    pool.k_proj = linear(&r, "k_proj", 16, 16, &d);
    pool.v_proj = linear(&r, "v_proj", 16, 16, &d);
    pool.c_proj = linear(&r, "c_proj", 8, 16, &d);
    let x = Tensor::<4>::from_data(TensorData::new(r["input"].clone(), [2, 16, 3, 3]), &d);
    let y: Vec<f32> = pool.forward(x).unwrap().into_data().try_to_vec().unwrap();
    let want = &r["output"];
    assert_eq!(y.len(), want.len());
    for (i, (a, b)) in y.iter().zip(want).enumerate() {
        assert!((a - b).abs() <= 1e-4 * b.abs().max(1e-2), "output[{i}]: {a} vs torch {b}");
    }
    // The wrong map size is refused.
    assert!(pool.forward(Tensor::zeros([1, 16, 4, 4], &d)).is_err());
    assert!(AttentionPool2dConfig::new(3, 16, 5).init(&d).is_err());
}
