//! C8's 45-degree elements under a smooth-input protocol (as escnn checks them): a smooth input
//! (a sum of wide Gaussian bumps, evaluated exactly at rotated coordinates), the output
//! rotated bilinearly, compared on a central disk. Exact equivariance is impossible on a square
//! grid at 45 degrees; a layer stays below 2%.

use burn::tensor::{Device, Tensor, TensorData};
use equi_core::{Group, GroupElement};
use equi_nn::geometric_tensor::{apply_fibre, rotate_bilinear};
use equi_nn::{FieldType, GeometricTensor, R2ConvConfig};

/// `channels` smooth images of `size x size`, each a sum of Gaussian bumps, seen after the
/// plane rotation `a` (out(x) = f(a^-1 x)).
fn smooth(
    channels: usize,
    size: usize,
    width: f64,
    a: nalgebra::Matrix2<f64>,
    dev: &Device,
) -> Tensor<4> {
    let c = (size as f64 - 1.0) / 2.0;
    let inv = a.try_inverse().unwrap();
    let mut v = Vec::with_capacity(channels * size * size);
    for ch in 0..channels {
        let bumps: Vec<(f64, f64, f64)> = (0..5)
            .map(|i| {
                let t = (ch * 5 + i) as f64;
                (0.3 * c * (1.7 * t).sin(), 0.3 * c * (2.3 * t + 1.0).cos(), (0.9 * t).sin())
            })
            .collect();
        for row in 0..size {
            for col in 0..size {
                let p = inv * nalgebra::Vector2::new(col as f64 - c, c - row as f64);
                let val: f64 = bumps
                    .iter()
                    .map(|&(bx, by, amp)| {
                        amp * (-((p.x - bx).powi(2) + (p.y - by).powi(2)) / (2.0 * width * width))
                            .exp()
                    })
                    .sum();
                v.push(val as f32);
            }
        }
    }
    Tensor::from_data(TensorData::new(v, [1, channels, size, size]), dev)
}

/// Relative L2 error on the disk of radius `r` about the centre.
fn disk_error(a: Tensor<4>, b: Tensor<4>, r: f64) -> f64 {
    let [_, ch, h, w] = a.dims();
    let (a, b) =
        (a.into_data().try_to_vec::<f32>().unwrap(), b.into_data().try_to_vec::<f32>().unwrap());
    let c = (h as f64 - 1.0) / 2.0;
    let (mut num, mut den) = (0.0, 0.0);
    for k in 0..ch {
        for row in 0..h {
            for col in 0..w {
                if (row as f64 - c).hypot(col as f64 - c) <= r {
                    let i = (k * h + row) * w + col;
                    num += ((a[i] - b[i]) as f64).powi(2);
                    den += (b[i] as f64).powi(2);
                }
            }
        }
    }
    (num / den).sqrt()
}

#[test]
fn r2conv_at_45_degrees_is_within_2_percent() {
    let dev = Device::flex();
    dev.seed(1);
    let c8 = Group::cyclic(8).unwrap();
    let g = GroupElement::rotation(1);
    let a = c8.action_matrix(g);
    let (ti, to) = (FieldType::trivial(c8, 2), FieldType::regular(c8, 2));
    for k in [3, 5] {
        let conv =
            R2ConvConfig::new(ti.clone(), to.clone(), k).with_padding(k / 2).init(&dev).unwrap();
        let x = smooth(2, 49, 4.0, nalgebra::Matrix2::identity(), &dev);
        let gx = smooth(2, 49, 4.0, a, &dev);
        let lhs = conv.forward(GeometricTensor::new(gx, ti.clone()).unwrap()).unwrap().tensor;
        let y = conv.forward(GeometricTensor::new(x, ti.clone()).unwrap()).unwrap().tensor;
        let rhs = apply_fibre(rotate_bilinear(y, a), &to, g);
        let err = disk_error(lhs, rhs, 16.0);
        println!("R2Conv k{k} at 45 degrees: relative error {:.3}%", 100.0 * err);
        assert!(err < 0.02, "k{k}: {:.3}%", 100.0 * err);
        // The check can fail: the unrotated output is far off.
        let y2 = conv
            .forward(
                GeometricTensor::new(
                    smooth(2, 49, 4.0, nalgebra::Matrix2::identity(), &dev),
                    ti.clone(),
                )
                .unwrap(),
            )
            .unwrap()
            .tensor;
        let lhs2 = conv
            .forward(GeometricTensor::new(smooth(2, 49, 4.0, a, &dev), ti.clone()).unwrap())
            .unwrap()
            .tensor;
        assert!(disk_error(lhs2, y2, 16.0) > 0.1);
    }
}
