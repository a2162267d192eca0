//! LinearNormalizer (Diffusion Policy): per-feature `y = x * scale + offset`, fitted on data.
//!
//! Range maps `[min, max]` to `[-1, 1]` (a feature with range below 1e-4 is centred instead of
//! scaled, as DP does); Gaussian maps to zero mean and unit variance; Identity leaves the
//! feature alone (rotation 6D, quaternions). The statistics are burn `RunningState`s: saved in
//! the checkpoint, never trained.

use burn::config::Config;
use burn::module::{Module, RunningState};
use burn::tensor::{Device, Tensor, TensorData};

use crate::error::DiffusionError;

/// How one feature is normalised.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum NormalizerMode {
    /// `[min, max] -> [-1, 1]`.
    Range,
    /// Zero mean, unit variance.
    Gaussian,
    /// Unchanged.
    Identity,
}

/// A fitted per-feature affine map (see the module docs).
#[derive(Module, Debug)]
pub struct LinearNormalizer {
    /// `[features]`.
    pub scale: RunningState<Tensor<1>>,
    /// `[features]`.
    pub offset: RunningState<Tensor<1>>,
}

impl LinearNormalizer {
    /// Fits on `data` (`[samples, features]`, row-major) with one mode per feature.
    pub fn fit(
        data: &[f32],
        features: usize,
        modes: &[NormalizerMode],
        device: &Device,
    ) -> crate::Result<Self> {
        let bad =
            |reason: String| DiffusionError::Shape { what: "LinearNormalizer::fit".into(), reason };
        if features == 0 || modes.len() != features {
            return Err(bad(format!("{} modes for {features} features", modes.len())));
        }
        if data.is_empty() || !data.len().is_multiple_of(features) {
            return Err(bad(format!(
                "{} values are not a non-empty multiple of {features} features",
                data.len()
            )));
        }
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(bad(format!(
                "non-finite value {} at sample {}, feature {}",
                data[i],
                i / features,
                i % features
            )));
        }
        let n = (data.len() / features) as f64;
        let (mut scale, mut offset) = (vec![1f32; features], vec![0f32; features]);
        for (f, mode) in modes.iter().enumerate() {
            let col = data.iter().skip(f).step_by(features).map(|&v| v as f64);
            match mode {
                NormalizerMode::Identity => {}
                NormalizerMode::Range => {
                    let (lo, hi) = col
                        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
                    if hi - lo < 1e-4 {
                        offset[f] = (-lo) as f32; // centred: (out_max + out_min) / 2 - min
                    } else {
                        let s = 2.0 / (hi - lo);
                        scale[f] = s as f32;
                        offset[f] = (-1.0 - s * lo) as f32;
                    }
                }
                NormalizerMode::Gaussian => {
                    let vals: Vec<f64> = col.collect();
                    let mean = vals.iter().sum::<f64>() / n;
                    let std =
                        (vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt().max(1e-4);
                    scale[f] = (1.0 / std) as f32;
                    offset[f] = (-mean / std) as f32;
                }
            }
        }
        let t = |v: Vec<f32>| {
            RunningState::new(Tensor::from_data(TensorData::new(v, [features]), device))
        };
        Ok(Self { scale: t(scale), offset: t(offset) })
    }

    /// The number of features.
    pub fn features(&self) -> usize {
        self.scale.value().dims()[0]
    }

    fn check<const D: usize>(&self, x: &Tensor<D>) -> crate::Result<()> {
        let last = x.dims()[D - 1];
        if last != self.features() {
            return Err(DiffusionError::Shape {
                what: "LinearNormalizer".into(),
                reason: format!(
                    "input {:?} has {last} features, the normalizer {}",
                    x.dims(),
                    self.features()
                ),
            });
        }
        Ok(())
    }

    fn broadcast<const D: usize>(&self, v: Tensor<1>) -> Tensor<D> {
        let mut shape = [1usize; D];
        shape[D - 1] = self.features();
        v.reshape(shape)
    }

    /// `x * scale + offset` over the last axis.
    pub fn normalize<const D: usize>(&self, x: Tensor<D>) -> crate::Result<Tensor<D>> {
        self.check(&x)?;
        Ok(x * self.broadcast(self.scale.value()) + self.broadcast(self.offset.value()))
    }

    /// `(y - offset) / scale` over the last axis.
    pub fn unnormalize<const D: usize>(&self, y: Tensor<D>) -> crate::Result<Tensor<D>> {
        self.check(&y)?;
        Ok((y - self.broadcast(self.offset.value())) / self.broadcast(self.scale.value()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn range_gaussian_identity_and_round_trip() {
        let d = Device::flex();
        // Feature 0 in [2, 6], feature 1 constant, feature 2 Gaussian-ish, feature 3 identity.
        let data = [2.0, 5.0, 1.0, 0.3, 6.0, 5.0, 3.0, -0.2, 4.0, 5.0, 2.0, 0.9];
        use NormalizerMode::*;
        let n = LinearNormalizer::fit(&data, 4, &[Range, Range, Gaussian, Identity], &d).unwrap();
        let x = Tensor::<2>::from_data(TensorData::new(data.to_vec(), [3, 4]), &d);
        let y = n.normalize(x.clone()).unwrap();
        let v: Vec<f32> = y.clone().into_data().try_to_vec().unwrap();
        assert_eq!([v[0], v[4], v[8]], [-1.0, 1.0, 0.0]);
        assert_eq!([v[1], v[5]], [0.0, 0.0]);
        let g: Vec<f32> = [v[2], v[6], v[10]].to_vec();
        assert!((g.iter().sum::<f32>()).abs() < 1e-5);
        assert_eq!([v[3], v[7], v[11]], [0.3, -0.2, 0.9]);
        let back = n.unnormalize(y).unwrap();
        assert!((back - x).abs().max().into_scalar::<f32>() < 1e-5);
        assert!(LinearNormalizer::fit(&data, 4, &[Range; 3], &d).is_err());
        let e = LinearNormalizer::fit(&[1.0, f32::NAN], 2, &[Range; 2], &d).unwrap_err();
        assert!(e.to_string().contains("sample 0, feature 1"), "{e}");
        assert!(n.normalize(Tensor::<2>::zeros([1, 3], &d)).is_err());
    }
}
