//! Pointwise nonlinearities on permutation fields (trivial, regular): they commute with
//! channel permutations, so they keep equivariance; on other fields they are refused.

use burn::config::Config;
use burn::module::Module;
use burn::tensor::activation::relu;
use burn::tensor::Tensor;

use crate::field_type::FieldType;
use crate::geometric_tensor::GeometricTensor;

/// Which pointwise function.
#[derive(Config, Copy, Debug, PartialEq)]
pub enum Nonlinearity {
    /// `max(x, 0)`.
    Relu,
    /// `x` for x > 0, `alpha (e^x - 1)` otherwise.
    Elu(f64),
}

impl Nonlinearity {
    /// The function applied to every element.
    pub fn apply<const D: usize>(self, x: Tensor<D>) -> Tensor<D> {
        match self {
            Self::Relu => relu(x),
            Self::Elu(alpha) => crate::kernels::elu(x, alpha),
        }
    }
}

/// A pointwise nonlinearity bound to a field type (escnn's `ReLU` / `ELU`).
#[derive(Module, Debug)]
pub struct PointwiseNonlinearity {
    #[module(skip)]
    field_type: FieldType,
    #[module(skip)]
    kind: Nonlinearity,
}

impl PointwiseNonlinearity {
    /// Errors if a field of `field_type` is not a permutation representation.
    pub fn new(field_type: FieldType, kind: Nonlinearity) -> crate::Result<Self> {
        field_type.check_pointwise(&format!("{kind:?} on {field_type}"), &format!("{kind:?}"))?;
        Ok(Self { field_type, kind })
    }

    /// The function it applies.
    pub fn kind(&self) -> Nonlinearity {
        self.kind
    }

    /// `[B, C, H, W] -> [B, C, H, W]`.
    pub fn forward(&self, x: GeometricTensor) -> crate::Result<GeometricTensor> {
        x.expect_type(&format!("{:?}", self.kind), &self.field_type)?;
        Ok(GeometricTensor { tensor: self.kind.apply(x.tensor), field_type: x.field_type })
    }
}
