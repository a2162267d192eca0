//! Several resamplings of one image batch in one pass on flex: the copies that Frame Averaging
//! and the group actions build, each a pixel permutation or a bilinear grid sample.
//!
//! burn-flex's `grid_sample_2d` walks every output pixel on one thread and, per channel, turns
//! its grid point into the four taps and weights again; a quarter turn built of `swap_dims` and
//! `flip` is copied strided when the copies are concatenated. Here each copy's taps are found
//! once (callers keep its [`SourceMap`]) and applied to every plane, the planes split over the
//! threads. The bilinear
//! arithmetic is burn-flex's, step for step (f64 weights and sums, one rounding to f32), so the
//! result is its `grid_sample_2d` (align_corners, zero padding) bit for bit; a permutation is a
//! copy. Tracked autodiff tensors, other backends and dtypes are left to burn's operations.

use burn::tensor::{DType, Device, Tensor, TensorData};
use rayon::prelude::*;
use std::sync::Arc;

/// Where each output pixel of one copy reads from, for a plane of `H x W` pixels (row-major).
#[derive(Clone, Debug, PartialEq)]
pub enum SourceMap {
    /// Output pixel `p` is input pixel `sources[p]`.
    Pixels(Vec<u32>),
    /// Bilinear taps of grid-sample points (see [`SourceMap::bilinear`]).
    Bilinear(Vec<Taps>),
}

/// The four bilinear taps of one output pixel, `(x0, y0), (x0, y1), (x1, y0), (x1, y1)`: each an
/// input pixel index, whether it lies inside the image (a tap outside reads 0), and its weight.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Taps {
    index: [u32; 4],
    inside: [bool; 4],
    weight: [f64; 4],
}

impl SourceMap {
    /// The taps of a grid-sample grid (`[H, W, 2]` flat: x then y in `[-1, 1]`, corner pixel
    /// centres at +-1) on an `h x w` image, as burn-flex derives them.
    pub fn bilinear(grid: &[f32], [h, w]: [usize; 2]) -> Self {
        assert_eq!(grid.len(), 2 * h * w, "a grid of {h} x {w} points");
        let taps = grid
            .chunks_exact(2)
            .map(|p| {
                let px = (p[0] as f64 + 1.0) * ((w - 1) as f64) / 2.0;
                let py = (p[1] as f64 + 1.0) * ((h - 1) as f64) / 2.0;
                let (x0, y0) = (px.floor() as i64, py.floor() as i64);
                let (xf, yf) = (px - px.floor(), py - py.floor());
                let corners = [(x0, y0), (x0, y0 + 1), (x0 + 1, y0), (x0 + 1, y0 + 1)];
                let inside = corners.map(|(x, y)| x >= 0 && x < w as i64 && y >= 0 && y < h as i64);
                let index =
                    corners.map(|(x, y)| (y.max(0) as usize * w + x.max(0) as usize) as u32);
                let weight = [(1.0 - xf) * (1.0 - yf), (1.0 - xf) * yf, xf * (1.0 - yf), xf * yf];
                Taps { index, inside, weight }
            })
            .collect();
        Self::Bilinear(taps)
    }

    fn len(&self) -> usize {
        match self {
            Self::Pixels(s) => s.len(),
            Self::Bilinear(t) => t.len(),
        }
    }

    /// One output plane from one input plane.
    fn apply(&self, input: &[f32], output: &mut [f32]) {
        match self {
            Self::Pixels(sources) => {
                for (o, &s) in output.iter_mut().zip(sources) {
                    *o = input[s as usize];
                }
            }
            Self::Bilinear(taps) => {
                for (o, t) in output.iter_mut().zip(taps) {
                    let read = |k: usize| {
                        if t.inside[k] {
                            input[t.index[k] as usize] as f64
                        } else {
                            0.0
                        }
                    };
                    *o = (read(0) * t.weight[0]
                        + read(1) * t.weight[1]
                        + read(2) * t.weight[2]
                        + read(3) * t.weight[3]) as f32;
                }
            }
        }
    }
}

/// `x` (`[B, C, H, W]`) resampled by each map, stacked map-major: `[M B, C, H, W]`. `None`
/// where this path does not apply (see the module docs), or a map is not of `H x W` pixels.
pub fn resample_copies(x: &Tensor<4>, maps: &[Arc<SourceMap>]) -> Option<Tensor<4>> {
    let device = x.device();
    let [b, c, h, w] = x.dims();
    let plane = h * w;
    if device != Device::flex()
        || x.dtype() != DType::F32
        || x.is_tracked()
        || maps.iter().any(|m| m.len() != plane)
    {
        return None;
    }
    let input = x.clone().into_data().try_to_vec::<f32>().expect("an f32 tensor's values");
    let planes = b * c;
    let mut out = vec![0f32; maps.len() * planes * plane];
    if plane > 0 {
        out.par_chunks_mut(plane).enumerate().for_each(|(i, o)| {
            let p = i % planes;
            maps[i / planes].apply(&input[p * plane..(p + 1) * plane], o)
        });
    }
    Some(Tensor::from_data(TensorData::new(out, [maps.len() * b, c, h, w]), &device))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::testing::{differing_bits, values};
    use burn::tensor::ops::{GridSampleOptions, InterpolateMode};

    fn vec(t: Tensor<4>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    /// A grid of points spread over and past the image (so that some taps fall outside), with
    /// exact pixel centres and the corners among them.
    fn grid([h, w]: [usize; 2], seed: u64) -> Vec<f32> {
        let mut g = crate::kernels::testing::host_values(2 * h * w, seed, 1.3);
        g[..4].copy_from_slice(&[-1.0, -1.0, 1.0, 1.0]);
        g[4..6].copy_from_slice(&[0.0, 2.0 / (h as f32 - 1.0) - 1.0]);
        g
    }

    #[test]
    fn bilinear_copies_are_burns_grid_sample_bit_for_bit() {
        let device = Device::flex();
        let (b, c, h, w) = (2, 3, 7, 9);
        let x = values([b, c, h, w], 5, 2.0, &device);
        let grids = [grid([h, w], 1), grid([h, w], 2)];
        let maps: Vec<_> = grids.iter().map(|g| Arc::new(SourceMap::bilinear(g, [h, w]))).collect();
        let ours = vec(resample_copies(&x, &maps).unwrap());
        let burns: Vec<f32> = grids
            .iter()
            .flat_map(|g| {
                let grid =
                    Tensor::<4>::from_data(TensorData::new(g.clone(), [1, h, w, 2]), &device);
                let options =
                    GridSampleOptions::new(InterpolateMode::Bilinear).with_align_corners(true);
                vec(x.clone().grid_sample_2d(grid.repeat_dim(0, b), options))
            })
            .collect();
        assert_eq!(ours.len(), 2 * b * c * h * w);
        assert_eq!(differing_bits(&ours, &burns), 0);
        // Some taps fell outside: the zero padding was exercised.
        assert!(burns.iter().filter(|v| **v == 0.0).count() > 0);
    }

    #[test]
    fn pixel_maps_copy_and_other_cases_are_left_to_burn() {
        let device = Device::flex();
        let x = values([1, 2, 2, 3], 7, 1.0, &device);
        let reversed = Arc::new(SourceMap::Pixels((0..6).rev().collect()));
        let y = vec(resample_copies(&x, std::slice::from_ref(&reversed)).unwrap());
        let xs = vec(x.clone());
        let expected: Vec<f32> = xs.chunks(6).flat_map(|p| p.iter().rev().copied()).collect();
        assert_eq!(y, expected);
        // A map of the wrong size, a tracked tensor and another backend are not taken.
        assert!(resample_copies(&x, &[Arc::new(SourceMap::Pixels(vec![0; 5]))]).is_none());
        let tracked = values([1, 2, 2, 3], 7, 1.0, &device.clone().autodiff()).require_grad();
        assert!(resample_copies(&tracked, std::slice::from_ref(&reversed)).is_none());
        let untracked = values([1, 2, 2, 3], 7, 1.0, &device.clone().autodiff());
        assert_eq!(vec(resample_copies(&untracked, std::slice::from_ref(&reversed)).unwrap()), y);
        let nd = values([1, 2, 2, 3], 7, 1.0, &Device::ndarray());
        assert!(resample_copies(&nd, &[reversed]).is_none());
    }
}
