//! Pooling: PointwiseMaxPool (spatial max per channel, on permutation fields) and GroupPooling
//! (max over each field's channels: an invariant, trivial field per input field).

use burn::module::Module;
use burn::tensor::module::max_pool2d;
use burn::tensor::ops::MaxPoolOptions;

use crate::error::{NnError, Result};
use crate::field_type::FieldType;
use crate::geometric_tensor::GeometricTensor;

fn check_type(layer: &str, expected: &FieldType, x: &GeometricTensor) -> Result<()> {
    if x.field_type != *expected {
        return Err(NnError::FieldTypeMismatch {
            layer: layer.into(),
            expected: expected.to_string(),
            actual: x.field_type.to_string(),
        });
    }
    Ok(())
}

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
        check_type(&layer, &self.field_type, &x)?;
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
        check_type("GroupPooling", &self.field_type, &x)?;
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
