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
