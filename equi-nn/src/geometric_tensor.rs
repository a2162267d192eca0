//! GeometricTensor: a feature map `[batch, channels, height, width]` with its FieldType, and the
//! action of a group element on it: `(g . f)(x) = rho(g) f(g^-1 x)`.
//!
//! Rotations by multiples of 90 degrees and the flips are exact pixel permutations; other
//! angles resample bilinearly about the image centre (zero padding), as escnn's tests do.

use burn::tensor::module::conv2d;
use burn::tensor::ops::{ConvOptions, GridSampleOptions, InterpolateMode};
use burn::tensor::{Tensor, TensorData};
use equi_core::{Group, GroupElement};

use crate::error::{NnError, Result};
use crate::field_type::FieldType;

/// A burn tensor `[batch, field_type.size(), height, width]` and the type of its fields.
#[derive(Clone, Debug)]
pub struct GeometricTensor {
    /// The feature map, NCHW.
    pub tensor: Tensor<4>,
    /// How its channels transform.
    pub field_type: FieldType,
}

impl GeometricTensor {
    /// Wraps `tensor`, checking that its channel count is the field type's size.
    pub fn new(tensor: Tensor<4>, field_type: FieldType) -> Result<Self> {
        let dims = tensor.dims();
        if dims[1] != field_type.size() {
            return Err(NnError::Shape {
                layer: "GeometricTensor".into(),
                reason: format!(
                    "tensor {dims:?} has {} channels but {field_type} needs {}",
                    dims[1],
                    field_type.size()
                ),
            });
        }
        Ok(Self { tensor, field_type })
    }

    /// Errors unless the tensor has field type `expected` (the input check of every layer).
    pub fn expect_type(&self, layer: &str, expected: &FieldType) -> Result<()> {
        if self.field_type != *expected {
            return Err(NnError::FieldTypeMismatch {
                layer: layer.into(),
                expected: expected.to_string(),
                actual: self.field_type.to_string(),
            });
        }
        Ok(())
    }

    /// `g . self`: fibres transformed by `rho(g)`, pixels moved by `g`.
    pub fn transform(&self, g: GroupElement) -> Result<Self> {
        let group = self.field_type.group();
        if !group.contains(g) {
            return Err(NnError::Config {
                layer: "GeometricTensor::transform".into(),
                reason: format!("{g:?} is not in {group}"),
            });
        }
        let spatial = transform_image(self.tensor.clone(), group, g);
        Ok(Self {
            tensor: apply_fibre(spatial, &self.field_type, g),
            field_type: self.field_type.clone(),
        })
    }
}

/// `rho(g)` on the channel axis (a 1x1 convolution with the field type's matrix).
pub fn apply_fibre(x: Tensor<4>, field_type: &FieldType, g: GroupElement) -> Tensor<4> {
    let m = field_type.matrix(g);
    let c = m.nrows();
    // Row-major [out, in]: nalgebra is column-major, so transpose before taking the slice.
    let data: Vec<f32> = m.transpose().iter().map(|&v| v as f32).collect();
    let w = Tensor::<4>::from_data(TensorData::new(data, [c, c, 1, 1]), &x.device());
    conv2d(x, w, None, ConvOptions::new([1, 1], [0, 0], [1, 1], 1))
}

/// Whether `g` maps the square pixel grid onto itself (quarter turns and the flips).
pub fn is_grid_symmetry(group: Group, g: GroupElement) -> bool {
    group.action_matrix(g).iter().all(|v| (v - v.round()).abs() < 1e-12)
}

/// The image moved by `g`: `out(x) = in(g^-1 x)` (x = col - c, y = c - row).
pub fn transform_image(x: Tensor<4>, group: Group, g: GroupElement) -> Tensor<4> {
    if is_grid_symmetry(group, g) {
        // g = r^k f^f acts as: mirror x -> -x first, then k quarter turns.
        let mut t = if g.reflection { x.flip([3]) } else { x };
        let quarter = (4.0 * group.angle(g) / (2.0 * std::f64::consts::PI)).round() as usize % 4;
        for _ in 0..quarter {
            // A quarter turn counter-clockwise: out[r][c] = in[c][W - 1 - r].
            t = t.swap_dims(2, 3).flip([2]);
        }
        return t;
    }
    rotate_bilinear(x, group.action_matrix(g))
}

/// Bilinear resampling `out(x) = in(A^-1 x)` about the image centre, zero outside.
pub fn rotate_bilinear(x: Tensor<4>, a: nalgebra::Matrix2<f64>) -> Tensor<4> {
    let [n, _, h, w] = x.dims();
    let grid =
        Tensor::<4>::from_data(TensorData::new(sampling_grid(h, w, a), [1, h, w, 2]), &x.device());
    sample_bilinear(x, grid.repeat_dim(0, n))
}

/// Each image `i` of `x` (`[N, C, H, W]`) turned counter-clockwise by `angles[i]` radians about
/// its centre: [`rotate_bilinear`] with one rotation per image.
pub fn rotate_each(x: Tensor<4>, angles: &[f64]) -> Result<Tensor<4>> {
    let [n, _, h, w] = x.dims();
    if angles.len() != n {
        return Err(NnError::Shape {
            layer: "rotate_each".into(),
            reason: format!("{} angles for a batch of {n} images", angles.len()),
        });
    }
    let grid: Vec<f32> = angles
        .iter()
        .flat_map(|&t| sampling_grid(h, w, nalgebra::Rotation2::new(t).into_inner()))
        .collect();
    let grid = Tensor::<4>::from_data(TensorData::new(grid, [n, h, w, 2]), &x.device());
    Ok(sample_bilinear(x, grid))
}

/// The `[H, W, 2]` grid (flat) of source points `A^-1 x` in grid-sample coordinates.
fn sampling_grid(h: usize, w: usize, a: nalgebra::Matrix2<f64>) -> Vec<f32> {
    let inv = a.try_inverse().expect("an orthogonal matrix");
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let mut grid = Vec::with_capacity(h * w * 2);
    for row in 0..h {
        for col in 0..w {
            let p = inv * nalgebra::Vector2::new(col as f64 - cx, cy - row as f64);
            let (sc, sr) = (p.x + cx, cy - p.y);
            // align_corners = true: -1 and 1 are the centres of the corner pixels.
            grid.push((2.0 * sc / (w as f64 - 1.0).max(1.0) - 1.0) as f32);
            grid.push((2.0 * sr / (h as f64 - 1.0).max(1.0) - 1.0) as f32);
        }
    }
    grid
}

fn sample_bilinear(x: Tensor<4>, grid: Tensor<4>) -> Tensor<4> {
    x.grid_sample_2d(
        grid,
        GridSampleOptions::new(InterpolateMode::Bilinear).with_align_corners(true),
    )
}

#[cfg(test)]
mod tests {
    use std::f64::consts::FRAC_PI_2;

    use burn::tensor::Device;

    use super::*;
    use crate::kernels::testing::values;

    #[test]
    fn rotate_each_turns_each_image_by_its_own_angle() {
        let device = Device::default();
        let x = values([3, 2, 7, 7], 1, 1.0, &device);
        let turned = rotate_each(x.clone(), &[FRAC_PI_2, 0.0, 0.9]).unwrap();
        let image = |t: &Tensor<4>, i: usize| t.clone().narrow(0, i, 1);
        let g = GroupElement::rotation(1);
        let exact = transform_image(image(&x, 0), Group::cyclic(4).unwrap(), g);
        let err = |a: Tensor<4>, b: Tensor<4>| (a - b).abs().max().into_scalar::<f32>();
        // A quarter turn samples the grid points themselves: the pixel permutation, to rounding.
        assert!(err(image(&turned, 0), exact) < 1e-5);
        assert!(err(image(&turned, 1), image(&x, 1)) < 1e-5);
        let one = rotate_bilinear(image(&x, 2), nalgebra::Rotation2::new(0.9).into_inner());
        assert_eq!(err(image(&turned, 2), one), 0.0);
        let wrong = rotate_each(x, &[0.0; 2]).unwrap_err().to_string();
        assert!(wrong.contains("2 angles for a batch of 3"), "{wrong}");
    }
}
