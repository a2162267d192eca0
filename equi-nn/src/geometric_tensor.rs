//! GeometricTensor: a feature map `[batch, channels, height, width]` with its FieldType, and the
//! action of a group element on it: `(g . f)(x) = rho(g) f(g^-1 x)`.
//!
//! Rotations by multiples of 90 degrees and the flips are exact pixel permutations; other
//! angles resample bilinearly about the image centre (zero padding), as escnn's tests do.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use burn::tensor::module::conv2d;
use burn::tensor::ops::{ConvOptions, GridSampleOptions, InterpolateMode};
use burn::tensor::{Tensor, TensorData};
use equi_core::{Group, GroupElement};

use crate::error::{NnError, Result};
use crate::field_type::FieldType;
use crate::kernels::{resample_copies, SourceMap};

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
    transform_images(x, group, &[g])
}

/// `x` moved by each of `elements`, stacked element-major: `[E B, C, H', W']`, the
/// concatenation of [`transform_image`] over them (one pass on flex, [`resample_copies`]).
pub fn transform_images(x: Tensor<4>, group: Group, elements: &[GroupElement]) -> Tensor<4> {
    let [_, _, h, w] = x.dims();
    let maps: Option<Vec<Arc<SourceMap>>> =
        elements.iter().map(|&g| cached_source_map(group, g, [h, w])).collect();
    if let Some(moved) = maps.and_then(|m| resample_copies(&x, &m)) {
        return moved;
    }
    Tensor::cat(elements.iter().map(|&g| moved_by_ops(x.clone(), group, g)).collect(), 0)
}

/// The quarter turns of a grid symmetry `g = r^k f^f`, which acts as: mirror x -> -x first, then
/// k quarter turns counter-clockwise.
fn quarter_turns(group: Group, g: GroupElement) -> usize {
    (4.0 * group.angle(g) / (2.0 * std::f64::consts::PI)).round() as usize % 4
}

/// [`transform_image`] of burn's tensor operations.
fn moved_by_ops(x: Tensor<4>, group: Group, g: GroupElement) -> Tensor<4> {
    if is_grid_symmetry(group, g) {
        let mut t = if g.reflection { x.flip([3]) } else { x };
        for _ in 0..quarter_turns(group, g) {
            // A quarter turn counter-clockwise: out[r][c] = in[c][W - 1 - r].
            t = t.swap_dims(2, 3).flip([2]);
        }
        return t;
    }
    let [_, _, h, w] = x.dims();
    bilinear_by_ops(x, sampling_grid(h, w, group.action_matrix(g)))
}

/// [`source_map`], built once per group element and image size (an encoder uses a few).
fn cached_source_map(group: Group, g: GroupElement, size: [usize; 2]) -> Option<Arc<SourceMap>> {
    type Maps = HashMap<(Group, GroupElement, [usize; 2]), Option<Arc<SourceMap>>>;
    static MAPS: OnceLock<Mutex<Maps>> = OnceLock::new();
    let mut maps = MAPS.get_or_init(Default::default).lock().unwrap_or_else(|e| e.into_inner());
    maps.entry((group, g, size)).or_insert_with(|| source_map(group, g, size).map(Arc::new)).clone()
}

/// Where each pixel of an `h x w` image moved by `g` reads from, as [`moved_by_ops`] computes
/// it; `None` for an odd number of quarter turns of a non-square image (its shape changes).
fn source_map(group: Group, g: GroupElement, [h, w]: [usize; 2]) -> Option<SourceMap> {
    if !is_grid_symmetry(group, g) {
        return Some(SourceMap::bilinear(&sampling_grid(h, w, group.action_matrix(g)), [h, w]));
    }
    let quarters = quarter_turns(group, g);
    if quarters % 2 == 1 && h != w {
        return None;
    }
    // Output pixel (r, c) of each step reads pixel `src[r w + c]` of the original.
    let mut src: Vec<u32> = (0..(h * w) as u32).collect();
    if g.reflection {
        src = (0..h * w).map(|p| src[p / w * w + w - 1 - p % w]).collect();
    }
    let (mut rows, mut cols) = (h, w);
    for _ in 0..quarters {
        // out[r][c] = in[c][cols - 1 - r] on a `rows x cols` image; the output is `cols x rows`.
        src = (0..h * w).map(|p| src[p % rows * cols + cols - 1 - p / rows]).collect();
        (rows, cols) = (cols, rows);
    }
    Some(SourceMap::Pixels(src))
}

/// Bilinear resampling `out(x) = in(A^-1 x)` about the image centre, zero outside.
pub fn rotate_bilinear(x: Tensor<4>, a: nalgebra::Matrix2<f64>) -> Tensor<4> {
    let [_, _, h, w] = x.dims();
    let grid = sampling_grid(h, w, a);
    match resample_copies(&x, &[Arc::new(SourceMap::bilinear(&grid, [h, w]))]) {
        Some(turned) => turned,
        None => bilinear_by_ops(x, grid),
    }
}

/// Every image of `x` sampled at the same grid (`[H, W, 2]` flat) by burn's `grid_sample_2d`.
fn bilinear_by_ops(x: Tensor<4>, grid: Vec<f32>) -> Tensor<4> {
    let [n, _, h, w] = x.dims();
    let grid = Tensor::<4>::from_data(TensorData::new(grid, [1, h, w, 2]), &x.device());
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

    #[test]
    fn transform_images_is_burns_operations_bit_for_bit() {
        let device = Device::flex();
        let bits = |t: Tensor<4>| -> Vec<u32> {
            t.into_data().try_to_vec::<f32>().unwrap().iter().map(|v| v.to_bits()).collect()
        };
        for (group, shape) in [
            (Group::dihedral(8).unwrap(), [2, 3, 9, 9]),
            (Group::dihedral(4).unwrap(), [1, 2, 5, 5]),
            (Group::cyclic(8).unwrap(), [2, 1, 6, 8]),
        ] {
            let x = values(shape, 3, 1.0, &device);
            let all = group.elements();
            let square = shape[2] == shape[3];
            // Quarter turns of a non-square image change its shape: one at a time there.
            let batches: Vec<Vec<GroupElement>> =
                if square { vec![all.clone()] } else { all.iter().map(|&g| vec![g]).collect() };
            for elements in batches {
                let ops = elements.iter().map(|&g| moved_by_ops(x.clone(), group, g)).collect();
                let fast = transform_images(x.clone(), group, &elements);
                assert_eq!(bits(fast), bits(Tensor::cat(ops, 0)), "{group} {elements:?}");
            }
        }
    }
}
