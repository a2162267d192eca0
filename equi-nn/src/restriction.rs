//! Restriction of a feature map from C_N (D_N) to the subgroup C_M (D_M), M dividing N: the
//! same channels, seen as fields of the subgroup (escnn's `RestrictionModule`).

use burn::module::Module;

use crate::error::Result;
use crate::field_type::FieldType;
use crate::geometric_tensor::GeometricTensor;

/// Relabels a GeometricTensor of C_N as one of C_M.
#[derive(Module, Debug)]
pub struct RestrictionModule {
    #[module(skip)]
    in_type: FieldType,
    #[module(skip)]
    out_type: FieldType,
}

impl RestrictionModule {
    /// Errors unless M divides N.
    pub fn new(in_type: FieldType, m: usize) -> Result<Self> {
        let out_type = in_type.restrict(m)?;
        Ok(Self { in_type, out_type })
    }

    /// The subgroup's field type.
    pub fn out_type(&self) -> &FieldType {
        &self.out_type
    }

    /// The identity on the tensor, with the restricted field type.
    pub fn forward(&self, x: GeometricTensor) -> Result<GeometricTensor> {
        x.expect_type("RestrictionModule", &self.in_type)?;
        Ok(GeometricTensor { tensor: x.tensor, field_type: self.out_type.clone() })
    }
}
