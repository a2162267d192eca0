//! Pooling: PointwiseMaxPool (spatial max per channel, on permutation fields) and GroupPooling
//! (max over each field's channels: an invariant, trivial field per input field).

use crate::kernels::max_pool2d;
use burn::module::Module;
use burn::tensor::ops::MaxPoolOptions;

use crate::error::{NnError, Result};
use crate::field_type::FieldType;
use crate::geometric_tensor::GeometricTensor;

/// Spatial max pooling `k x k`, stride k, on permutation fields (escnn's `PointwiseMaxPool`).
///
/// Exactly equivariant to quarter turns and flips when the input size is a multiple of k,
/// which `forward` checks.
#[derive(Module, Debug)]
pub struct PointwiseMaxPool {
    #[module(skip)]
    field_type: FieldType,
    kernel_size: usize,
}

impl PointwiseMaxPool {
    /// Errors on non-permutation fields or `kernel_size == 0`.
    pub fn new(field_type: FieldType, kernel_size: usize) -> Result<Self> {
        let layer = format!("PointwiseMaxPool(k{kernel_size})");
        if kernel_size == 0 {
            return Err(NnError::Config { layer, reason: "kernel size 0".into() });
        }
        field_type.check_pointwise(&layer, "max pool")?;
        Ok(Self { field_type, kernel_size })
    }

    /// `[B, C, H, W] -> [B, C, H / k, W / k]`; errors unless k divides H and W.
    pub fn forward(&self, x: GeometricTensor) -> Result<GeometricTensor> {
        let k = self.kernel_size;
        let layer = format!("PointwiseMaxPool(k{k})");
        x.expect_type(&layer, &self.field_type)?;
        let [_, _, h, w] = x.tensor.dims();
        if !h.is_multiple_of(k) || !w.is_multiple_of(k) || h == 0 || w == 0 {
            return Err(NnError::Shape {
                layer,
                reason: format!("input {h}x{w} is not a non-zero multiple of {k}: the pooling windows would not be symmetric"),
            });
        }
        let tensor = max_pool2d(x.tensor, MaxPoolOptions::new([k, k]));
        Ok(GeometricTensor { tensor, field_type: x.field_type })
    }
}

/// Max over the channels of each field: `n` fields in, `n` trivial fields out (invariant).
#[derive(Module, Debug)]
pub struct GroupPooling {
    #[module(skip)]
    field_type: FieldType,
    #[module(skip)]
    out_type: FieldType,
}

impl GroupPooling {
    /// Errors on non-permutation fields.
    pub fn new(field_type: FieldType) -> Result<Self> {
        field_type.check_pointwise("GroupPooling", "max over the field")?;
        let out_type = FieldType::trivial(field_type.group(), field_type.len());
        Ok(Self { field_type, out_type })
    }

    /// The output field type (one trivial field per input field).
    pub fn out_type(&self) -> &FieldType {
        &self.out_type
    }

    /// `[B, C, H, W] -> [B, fields, H, W]`.
    pub fn forward(&self, x: GeometricTensor) -> Result<GeometricTensor> {
        x.expect_type("GroupPooling", &self.field_type)?;
        let [b, _, h, w] = x.tensor.dims();
        let mut parts = vec![];
        for run in self.field_type.runs() {
            let size = run.rep.size();
            let t = x.tensor.clone().narrow(1, run.first_channel, run.fields * size);
            parts.push(
                t.reshape([b, run.fields, size, h, w]).max_dim(2).reshape([b, run.fields, h, w]),
            );
        }
        let tensor = burn::tensor::Tensor::cat(parts, 1);
        Ok(GeometricTensor { tensor, field_type: self.out_type.clone() })
    }
}

impl PointwiseMaxPool {
    /// The pooling window size.
    pub fn kernel_size(&self) -> usize {
        self.kernel_size
    }
}

/// Antialiased pooling (escnn's `PointwiseAvgPoolAntialiased` / `PointwiseMaxPoolAntialiased`):
/// an optional `k x k` max pool with stride 1, then a Gaussian blur (sigma, width
/// `2 round(3 sigma) + 1`, same padding) applied channel by channel with stride `stride`.
#[derive(Module, Debug)]
pub struct AntialiasedPool {
    /// The blur filter `[C, 1, w, w]` (constant).
    blur: burn::tensor::Tensor<4>,
    #[module(skip)]
    field_type: FieldType,
    max_kernel: Option<usize>,
    stride: usize,
}

impl AntialiasedPool {
    /// Average pooling: blur and subsample.
    pub fn avg(
        field_type: FieldType,
        sigma: f64,
        stride: usize,
        device: &burn::tensor::Device,
    ) -> Result<Self> {
        Self::build(field_type, sigma, stride, None, device)
    }

    /// Max pooling: `k x k` max with stride 1, then blur and subsample.
    pub fn max(
        field_type: FieldType,
        kernel: usize,
        sigma: f64,
        stride: usize,
        device: &burn::tensor::Device,
    ) -> Result<Self> {
        Self::build(field_type, sigma, stride, Some(kernel), device)
    }

    fn build(
        field_type: FieldType,
        sigma: f64,
        stride: usize,
        max_kernel: Option<usize>,
        device: &burn::tensor::Device,
    ) -> Result<Self> {
        let layer = "AntialiasedPool";
        if !(sigma > 0.0 && sigma.is_finite()) || stride == 0 || max_kernel == Some(0) {
            return Err(NnError::Config { layer: layer.into(), reason: format!("sigma {sigma}, stride {stride}, kernel {max_kernel:?}: sigma > 0, stride and kernel >= 1") });
        }
        field_type.check_pointwise(layer, "pooling")?;
        let half = (3.0 * sigma).round() as i64;
        let w = (2 * half + 1) as usize;
        let g: Vec<f64> =
            (-half..=half).map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp()).collect();
        let total: f64 = g.iter().sum::<f64>().powi(2);
        let c = field_type.size();
        let mut data = Vec::with_capacity(c * w * w);
        for _ in 0..c {
            for a in &g {
                for b in &g {
                    data.push((a * b / total) as f32);
                }
            }
        }
        let blur = burn::tensor::Tensor::from_data(
            burn::tensor::TensorData::new(data, [c, 1, w, w]),
            device,
        );
        Ok(Self { blur, field_type, max_kernel, stride })
    }

    /// `[B, C, H, W] -> [B, C, H', W']`.
    pub fn forward(&self, x: GeometricTensor) -> Result<GeometricTensor> {
        x.expect_type("AntialiasedPool", &self.field_type)?;
        let mut t = x.tensor;
        if let Some(k) = self.max_kernel {
            let [_, _, h, w] = t.dims();
            if h < k || w < k {
                return Err(NnError::Shape {
                    layer: "AntialiasedPool".into(),
                    reason: format!("input {h}x{w} is smaller than the max-pool kernel {k}"),
                });
            }
            t = max_pool2d(t, MaxPoolOptions::new([k, k]).with_stride([1, 1]));
        }
        let [c, _, w, _] = self.blur.dims();
        let opts =
            burn::tensor::ops::ConvOptions::new([self.stride; 2], [(w - 1) / 2; 2], [1, 1], c);
        let tensor = burn::tensor::module::conv2d(t, self.blur.clone(), None, opts);
        Ok(GeometricTensor { tensor, field_type: x.field_type })
    }
}
