//! The same small burn computation (conv2d, ReLU, matmul and a gradient) on flex, ndarray and
//! wgpu agrees. Later modules add their own cases here.

use burn::tensor::activation::relu;
use burn::tensor::module::conv2d;
use burn::tensor::ops::ConvOptions;
use equi_tests::{assert_close, parity_devices, pseudo_random, tensor, values};

#[test]
fn conv_relu_matmul_and_gradient_agree_across_backends() {
    let x = pseudo_random(2 * 3 * 8 * 8, 1);
    let w = pseudo_random(4 * 3 * 3 * 3, 2);
    let m = pseudo_random(8 * 5, 3);
    let mut results: Vec<(&str, Vec<f32>, Vec<f32>)> = vec![];
    for (name, device) in parity_devices() {
        let dev = device.autodiff();
        let xt = tensor(&x, [2, 3, 8, 8], &dev);
        let wt = tensor(&w, [4, 3, 3, 3], &dev).require_grad();
        let y = relu(conv2d(xt, wt.clone(), None, ConvOptions::new([1, 1], [1, 1], [1, 1], 1)));
        let out = y.matmul(tensor(&m, [1, 1, 8, 5], &dev)); // [2, 4, 8, 5]
        let loss = out.clone().powf_scalar(2.0).sum();
        let grads = loss.backward();
        let gw = wt.grad(&grads).expect("the weight takes part in the loss");
        results.push((name, values(out), values(gw)));
    }
    let (_, out_ref, grad_ref) = &results[0];
    assert!(out_ref.iter().any(|&v| v > 0.1), "the reference output is not trivial");
    for (name, out, grad) in &results[1..] {
        assert_close(out, out_ref, 1e-4, 1e-4, &format!("{name} vs flex: output"));
        assert_close(grad, grad_ref, 1e-3, 1e-4, &format!("{name} vs flex: weight gradient"));
    }
}

#[test]
fn equivariant_encoder_features_agree_across_backends() {
    use burn::module::Module;
    use equi_nn::encoder::{EquiResNetEncoderConfig, ImageEncoder};
    let devices = parity_devices();
    let flex = &devices[0].1;
    flex.seed(3);
    let config = EquiResNetEncoderConfig::new()
        .with_input_size(40)
        .with_stem_fields(2)
        .with_stage_fields(vec![2, 4, 4])
        .with_pools(vec![2, 2, 3])
        .with_blocks_per_stage(1)
        .with_out_fields(4);
    let encoder = config.init(flex).unwrap();
    let images = pseudo_random(2 * 3 * 40 * 40, 4);
    let mut features = vec![];
    for (name, device) in &devices {
        let enc = encoder.clone().to_device(device);
        let y = enc.encode(tensor(&images, [2, 3, 40, 40], device)).unwrap();
        features.push((*name, values(y)));
    }
    let (_, reference) = &features[0];
    assert_eq!(reference.len(), 2 * 4 * 8);
    for (name, f) in &features[1..] {
        assert_close(f, reference, 1e-4, 1e-4, &format!("{name} vs flex: encoder features"));
    }
}

#[test]
fn frame_averaged_resnet_encoder_agrees_across_backends() {
    use burn::module::Module;
    use equi_nn::encoder::{ImageEncoder, PretrainedFaEncoderConfig};
    let devices = parity_devices();
    let flex = &devices[0].1;
    flex.seed(5);
    let encoder = PretrainedFaEncoderConfig::new()
        .with_width(4)
        .with_blocks([1, 1, 1, 1])
        .with_features(16)
        .init(flex)
        .unwrap();
    let images: Vec<f32> = pseudo_random(3 * 84 * 84, 6).iter().map(|v| 0.5 + 0.5 * v).collect();
    let mut features = vec![];
    for (name, device) in &devices {
        let enc = encoder.clone().to_device(device);
        features
            .push((*name, values(enc.encode(tensor(&images, [1, 3, 84, 84], device)).unwrap())));
    }
    let (_, reference) = &features[0];
    for (name, f) in &features[1..] {
        assert_close(f, reference, 1e-4, 1e-4, &format!("{name} vs flex: FA encoder features"));
    }
}
