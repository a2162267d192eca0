//! Equivariant spatial-softmax keypoints on regular fields of C_N: robomimic's SpatialSoftmax
//! made to commute with rotations.
//!
//! A 1x1 [`R2Conv`] maps the input to `K` regular fields (`K * N` maps); a softmax over the
//! pixels of each map gives its expected position `p = (x, y)`, x along the columns and y along
//! the rows (downwards), both in [-1, 1] about the image centre. Turning the image by `r^g`
//! turns every `p` by `-theta_g` in these coordinates (image rows point down) and moves map `j`
//! of a field to map `j + g`, so the positions are not a regular field. Seen from the frame of
//! their own map, `p'_j = R(theta_j) p_j`, they are: `r^g` only moves `p'_j` to `p'_{j+g}`.
//! Each keypoint field gives two regular fields, its `x'` and its `y'`. `[B, F * N, H, W] ->
//! [B, 2K * N]`, field-major (`x'` of field 0, `y'` of
//! field 0, `x'` of field 1, ...).

use burn::module::Module;
use burn::nn::conv::Conv2d;
use burn::tensor::{Device, Tensor, TensorData};

use super::spatial_softmax::expected_positions;
use crate::error::NnError;
use crate::field_type::FieldType;
use crate::geometric_tensor::GeometricTensor;
use crate::r2conv::{R2Conv, R2ConvConfig};

/// Keypoints of regular fields (see the module docs).
#[derive(Module, Debug)]
pub struct RegularKeypoints {
    /// The 1x1 convolution to the keypoint maps.
    pub conv: R2Conv,
}

impl RegularKeypoints {
    /// Any field type of C_N in, `keypoint_fields` regular keypoint fields out; errors for D_N
    /// (a reflection would also flip `y'`, which these fields do not model).
    pub fn new(in_type: FieldType, keypoint_fields: usize, device: &Device) -> crate::Result<Self> {
        let group = in_type.group();
        if group.has_reflections() {
            return Err(NnError::Config {
                layer: "RegularKeypoints".into(),
                reason: format!("keypoints are defined for C_N only, got {group}"),
            });
        }
        let out = FieldType::regular(group, keypoint_fields);
        Ok(Self { conv: R2ConvConfig::new(in_type, out, 1).init(device)? })
    }

    /// Output features: `2 * keypoint_fields * N`.
    pub fn dim(&self) -> usize {
        2 * self.conv.out_type().size()
    }

    /// `[B, F * N, H, W] -> [B, 2K * N]`.
    pub fn forward(&self, x: GeometricTensor) -> crate::Result<Tensor<2>> {
        let n = self.conv.out_type().group().order();
        Ok(keypoints_in_field_frames(self.conv.forward(x)?.tensor, n))
    }

    /// The plain-burn form: the 1x1 convolution expanded once.
    pub fn export(&self) -> ExportedRegularKeypoints {
        ExportedRegularKeypoints {
            conv: self.conv.export(),
            group_order: self.conv.out_type().group().order(),
        }
    }
}

/// [`RegularKeypoints`] with its convolution as a plain `Conv2d`.
#[derive(Module, Debug)]
pub struct ExportedRegularKeypoints {
    conv: Conv2d,
    group_order: usize,
}

impl ExportedRegularKeypoints {
    /// `[B, F * N, H, W] -> [B, 2K * N]`, the same function as [`RegularKeypoints::forward`].
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        keypoints_in_field_frames(self.conv.forward(x), self.group_order)
    }
}

/// Softmax keypoints of `K * N` maps `[B, K * N, H, W]`, each turned into its map's frame:
/// `[B, 2K * N]` as in the module docs.
fn keypoints_in_field_frames(maps: Tensor<4>, group_order: usize) -> Tensor<2> {
    let [b, c, _, _] = maps.dims();
    let (n, k) = (group_order, c / group_order);
    let device = maps.device();
    // [B, C, 2] -> [B, K, N, 2].
    let p = expected_positions(maps).reshape([b, k, n, 2]);
    let (x, y) = (p.clone().narrow(3, 0, 1), p.narrow(3, 1, 1));
    let angle = |j: usize| std::f32::consts::TAU * j as f32 / n as f32;
    let trig = |f: fn(f32) -> f32| {
        let v: Vec<f32> = (0..n).map(|j| f(angle(j))).collect();
        Tensor::<1>::from_data(TensorData::new(v, [n]), &device).reshape([1, 1, n, 1])
    };
    let (cos, sin) = (trig(f32::cos), trig(f32::sin));
    // R(theta_j) p: x' = cos x - sin y, y' = sin x + cos y.
    let xr = x.clone() * cos.clone() - y.clone() * sin.clone();
    let yr = y * cos + x * sin;
    // [B, K, N, 1] twice -> [B, K, 2, N] -> field-major [B, 2K * N].
    Tensor::cat(vec![xr.swap_dims(2, 3), yr.swap_dims(2, 3)], 2).reshape([b, 2 * k * n])
}

#[cfg(test)]
mod tests {
    use super::*;
    use equi_core::Group;

    #[test]
    fn dihedral_fields_are_refused_by_name() {
        let d4 = FieldType::regular(Group::dihedral(4).unwrap(), 1);
        let e = RegularKeypoints::new(d4, 1, &Device::flex()).unwrap_err().to_string();
        assert!(e.contains("RegularKeypoints") && e.contains("C_N only"), "{e}");
        let c4 = FieldType::regular(Group::cyclic(4).unwrap(), 1);
        assert_eq!(RegularKeypoints::new(c4, 3, &Device::flex()).unwrap().dim(), 24);
    }

    /// A sharp peak at column 3, row 1 of a 5x5 map sits at p = (0.5, -0.5); map `j` of a C4
    /// field reports it as `R(theta_j) p`.
    #[test]
    fn a_sharp_peak_gives_its_position_in_each_maps_frame() {
        let device = Device::flex();
        let (n, side) = (4, 5);
        let mut v = vec![0.0f32; n * side * side];
        for j in 0..n {
            v[j * side * side + side + 3] = 60.0;
        }
        let maps = Tensor::<4>::from_data(TensorData::new(v, [1, n, side, side]), &device);
        let out = keypoints_in_field_frames(maps, n).into_data().try_to_vec::<f32>().unwrap();
        // x' over the four maps, then y': R(0), R(90), R(180), R(270) of (0.5, -0.5).
        let expected = [0.5, 0.5, -0.5, -0.5, -0.5, 0.5, 0.5, -0.5];
        for (i, (a, e)) in out.iter().zip(expected).enumerate() {
            assert!((a - e).abs() < 1e-4, "feature {i}: {a} against {e}");
        }
    }
}
