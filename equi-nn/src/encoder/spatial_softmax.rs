//! robomimic's SpatialSoftmax: a 1x1 conv to K keypoint maps, a softmax over the pixels of each,
//! and the expected (x, y) position, x along the columns and y along the rows, both in [-1, 1].
//! `[B, C, H, W] -> [B, 2K]`, laid out x0, y0, x1, y1, ...

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::activation::softmax;
use burn::tensor::{Device, Tensor, TensorData};

/// SpatialSoftmax keypoints (see the module docs).
#[derive(Module, Debug)]
pub struct SpatialSoftmax {
    /// The 1x1 conv to the keypoint maps.
    pub conv: Conv2d,
}

impl SpatialSoftmax {
    /// `channels` in, `keypoints` maps.
    pub fn new(channels: usize, keypoints: usize, device: &Device) -> Self {
        Self { conv: Conv2dConfig::new([channels, keypoints], [1, 1]).init(device) }
    }

    /// `[B, C, H, W] -> [B, 2K]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let maps = self.conv.forward(x);
        let [b, k, _, _] = maps.dims();
        expected_positions(maps).reshape([b, 2 * k])
    }
}

/// The softmax-weighted mean pixel position of each map, `[B, K, H, W] -> [B, K, 2]`: x along
/// the columns, y along the rows, both in [-1, 1] about the image centre.
pub(crate) fn expected_positions(maps: Tensor<4>) -> Tensor<3> {
    let [b, k, h, w] = maps.dims();
    let att = softmax(maps.reshape([b, k, h * w]), 2);
    let lin = |n: usize| {
        (0..n).map(move |i| if n == 1 { 0.0 } else { -1.0 + 2.0 * i as f32 / (n - 1) as f32 })
    };
    let px: Vec<f32> = (0..h).flat_map(|_| lin(w)).collect();
    let py: Vec<f32> = lin(h).flat_map(|y| std::iter::repeat_n(y, w)).collect();
    let pos = Tensor::<2>::from_data(TensorData::new([px, py].concat(), [2, h * w]), &att.device());
    // [B, K, HW] x [HW, 2] -> [B, K, 2].
    att.matmul(pos.transpose().unsqueeze_dim::<3>(0))
}
