//! R2Conv: the G-steerable convolution between two field types (escnn's `R2Conv`).
//!
//! The filter is `K = sum_b w_b B_b` over the steerable basis of every (output field, input
//! field) pair, so `K(g x) = rho_out(g) K(x) rho_in(g)^-1` and the layer is equivariant. Weights
//! are stored per (output run, input run) block of equal representations, `[fields_out *
//! fields_in, basis dim]`, and expanded with one matrix product per block. `export()` returns
//! the expanded filter as a plain burn `Conv2d` (the inference form: expanded once).

use std::sync::Arc;

use crate::kernels::conv2d;
use burn::module::{Module, Param};
use burn::nn::conv::Conv2d;
use burn::nn::PaddingConfig2d;
use burn::tensor::ops::ConvOptions;
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use equi_core::basis::{generalized_he_std, BasisConfig, KernelBasis};
use equi_core::{EquiError, IrrepId};

use crate::error::{NnError, Result};
use crate::field_type::FieldType;
use crate::geometric_tensor::GeometricTensor;

/// Configuration of an [`R2Conv`].
#[derive(Clone, Debug)]
pub struct R2ConvConfig {
    /// Input field type.
    pub in_type: FieldType,
    /// Output field type.
    pub out_type: FieldType,
    /// Kernel size k (k x k).
    pub kernel_size: usize,
    /// Stride.
    pub stride: usize,
    /// Zero padding on every side.
    pub padding: usize,
    /// Dilation.
    pub dilation: usize,
    /// A learnable bias on the trivial irreps of the output (escnn's default: true).
    pub bias: bool,
    /// Basis sampling parameters (escnn's defaults).
    pub basis: BasisConfig,
    /// Factor on the generalized He standard deviation of the initial weights (1; 0 starts the
    /// layer at zero, e.g. the last convolution of a residual branch).
    pub weight_gain: f64,
}

impl R2ConvConfig {
    /// `in_type -> out_type` with a `k x k` kernel, stride 1, no padding, bias.
    pub fn new(in_type: FieldType, out_type: FieldType, kernel_size: usize) -> Self {
        Self {
            in_type,
            out_type,
            kernel_size,
            stride: 1,
            padding: 0,
            dilation: 1,
            bias: true,
            basis: BasisConfig::default(),
            weight_gain: 1.0,
        }
    }

    /// With a stride.
    pub fn with_stride(mut self, stride: usize) -> Self {
        self.stride = stride;
        self
    }

    /// With zero padding.
    pub fn with_padding(mut self, padding: usize) -> Self {
        self.padding = padding;
        self
    }

    /// With a dilation (also applied to the basis grid).
    pub fn with_dilation(mut self, dilation: usize) -> Self {
        self.dilation = dilation;
        self.basis.dilation = dilation;
        self
    }

    /// With or without bias.
    pub fn with_bias(mut self, bias: bool) -> Self {
        self.bias = bias;
        self
    }

    /// With a factor on the initial weights' standard deviation.
    pub fn with_weight_gain(mut self, gain: f64) -> Self {
        self.weight_gain = gain;
        self
    }

    /// With basis sampling parameters.
    pub fn with_basis(mut self, basis: BasisConfig) -> Self {
        self.basis = basis;
        self
    }

    fn name(&self) -> String {
        format!("R2Conv({} -> {}, k{})", self.in_type, self.out_type, self.kernel_size)
    }

    /// Builds the layer: bases (cached in equi-core), generalized He weights (times
    /// `weight_gain`), zero bias.
    pub fn init(&self, device: &Device) -> Result<R2Conv> {
        let name = self.name();
        let bad = |reason: String| NnError::Config { layer: name.clone(), reason };
        if self.in_type.group() != self.out_type.group() {
            return Err(bad(format!(
                "input on {} but output on {}",
                self.in_type.group(),
                self.out_type.group()
            )));
        }
        if self.stride == 0 || self.dilation == 0 {
            return Err(bad("stride and dilation must be >= 1".into()));
        }
        let (in_runs, out_runs) = (self.in_type.runs(), self.out_type.runs());
        let k = self.kernel_size;
        // Layer-wide position of each output field's first irrep (escnn's out_irreps_position).
        let mut irrep_offset = vec![0; self.out_type.len() + 1];
        for (f, r) in self.out_type.representations().iter().enumerate() {
            irrep_offset[f + 1] = irrep_offset[f] + r.irreps().len();
        }
        let mut blocks = vec![];
        let mut bases = vec![];
        let mut he: Vec<(IrrepId, usize)> = vec![];
        let mut shapes = vec![];
        for (oi, ro) in out_runs.iter().enumerate() {
            for (ii, ri) in in_runs.iter().enumerate() {
                let basis = match KernelBasis::r2(&ri.rep, &ro.rep, k, &self.basis) {
                    Ok(b) => Some(b),
                    Err(EquiError::EmptyBasis { .. }) => None,
                    Err(e) => return Err(e.into()),
                };
                let weight = basis.as_ref().map(|b| {
                    for fo in 0..ro.fields {
                        for _ in 0..ri.fields {
                            for el in b.elements() {
                                he.push((
                                    el.in_irrep,
                                    irrep_offset[ro.first_field + fo] + el.out_irrep_index,
                                ));
                            }
                        }
                    }
                    let data: Vec<f32> = b.data().iter().map(|&v| v as f32).collect();
                    let n = data.len() / b.dim();
                    bases.push(Tensor::<2>::from_data(TensorData::new(data, [b.dim(), n]), device));
                    shapes.push([ro.fields * ri.fields, b.dim()]);
                    shapes.len() - 1
                });
                blocks.push(Block { out_run: oi, in_run: ii, weight });
            }
        }
        if shapes.is_empty() {
            return Err(EquiError::EmptyBasis {
                rep_in: self.in_type.to_string(),
                rep_out: self.out_type.to_string(),
                kernel_size: k,
                hint: "no pair of input and output fields admits an equivariant kernel".into(),
            }
            .into());
        }
        let stds = generalized_he_std(&he);
        let mut weights = vec![];
        let mut offset = 0;
        for shape in shapes {
            let n = shape[0] * shape[1];
            let std: Vec<f32> =
                stds[offset..offset + n].iter().map(|&s| (s * self.weight_gain) as f32).collect();
            offset += n;
            let std = Tensor::<2>::from_data(TensorData::new(std, shape), device);
            let w = Tensor::<2>::random(shape, Distribution::Normal(0.0, 1.0), device) * std;
            weights.push(Param::from_tensor(w));
        }
        let mut bias = vec![];
        let mut bias_expansions = vec![];
        let mut run_bias = vec![];
        for ro in &out_runs {
            let e = ro.rep.bias_expansion();
            if !self.bias || e.ncols() == 0 {
                run_bias.push(None);
                continue;
            }
            // E^T, row-major [trivial irreps, size].
            let et: Vec<f32> = e.iter().map(|&v| v as f32).collect();
            bias_expansions
                .push(Tensor::<2>::from_data(TensorData::new(et, [e.ncols(), e.nrows()]), device));
            bias.push(Param::from_tensor(Tensor::<2>::zeros([ro.fields, e.ncols()], device)));
            run_bias.push(Some(bias.len() - 1));
        }
        let layout = Layout {
            name,
            in_type: self.in_type.clone(),
            out_type: self.out_type.clone(),
            in_runs: in_runs.iter().map(|r| (r.fields, r.rep.size())).collect(),
            out_runs: out_runs.iter().map(|r| (r.fields, r.rep.size())).collect(),
            run_bias,
            blocks,
            kernel_size: k,
            stride: self.stride,
            padding: self.padding,
            dilation: self.dilation,
        };
        Ok(R2Conv { weights, bases, bias, bias_expansions, layout: Arc::new(layout) })
    }
}

#[derive(Clone, Debug)]
struct Block {
    out_run: usize,
    in_run: usize,
    /// Index into `weights`/`bases`; `None` when the pair admits no kernel (a zero block).
    weight: Option<usize>,
}

#[derive(Debug)]
struct Layout {
    name: String,
    in_type: FieldType,
    out_type: FieldType,
    in_runs: Vec<(usize, usize)>,
    out_runs: Vec<(usize, usize)>,
    run_bias: Vec<Option<usize>>,
    blocks: Vec<Block>,
    kernel_size: usize,
    stride: usize,
    padding: usize,
    dilation: usize,
}

/// A G-steerable convolution (see the module docs).
#[derive(Module, Debug)]
pub struct R2Conv {
    /// Basis coefficients per block, `[fields_out * fields_in, basis dim]`.
    pub weights: Vec<Param<Tensor<2>>>,
    /// Sampled bases per block, `[basis dim, out size * in size * k * k]` (constant).
    bases: Vec<Tensor<2>>,
    /// Bias per output run with trivial irreps, `[fields, trivial irreps per field]`.
    pub bias: Vec<Param<Tensor<2>>>,
    /// Bias expansions `E^T`, `[trivial irreps, rep size]` (constant).
    bias_expansions: Vec<Tensor<2>>,
    #[module(skip)]
    layout: Arc<Layout>,
}

impl R2Conv {
    /// The input field type.
    pub fn in_type(&self) -> &FieldType {
        &self.layout.in_type
    }

    /// The output field type.
    pub fn out_type(&self) -> &FieldType {
        &self.layout.out_type
    }

    /// The dense filter `[C_out, C_in, k, k]` and bias `[C_out]` (differentiable in the weights).
    pub fn expand(&self) -> (Tensor<4>, Option<Tensor<1>>) {
        let l = &self.layout;
        let k = l.kernel_size;
        let device = self.weights[0].val().device();
        let mut rows = vec![];
        for (oi, &(no, o)) in l.out_runs.iter().enumerate() {
            let mut parts = vec![];
            for b in l.blocks.iter().filter(|b| b.out_run == oi) {
                let (ni, i) = l.in_runs[b.in_run];
                parts.push(match b.weight {
                    Some(w) => self.weights[w]
                        .val()
                        .matmul(self.bases[w].clone())
                        .reshape([no, ni, o, i, k, k])
                        .permute([0, 2, 1, 3, 4, 5])
                        .reshape([no * o, ni * i, k, k]),
                    None => Tensor::zeros([no * o, ni * i, k, k], &device),
                });
            }
            rows.push(Tensor::cat(parts, 1));
        }
        let filter = Tensor::cat(rows, 0);
        if self.bias.is_empty() {
            return (filter, None);
        }
        let bias = l
            .out_runs
            .iter()
            .zip(&l.run_bias)
            .map(|(&(n, size), b)| match b {
                Some(j) => {
                    self.bias[*j].val().matmul(self.bias_expansions[*j].clone()).reshape([n * size])
                }
                None => Tensor::zeros([n * size], &device),
            })
            .collect();
        (filter, Some(Tensor::cat(bias, 0)))
    }

    fn options(&self) -> ConvOptions<2> {
        let l = &self.layout;
        ConvOptions::new([l.stride; 2], [l.padding; 2], [l.dilation; 2], 1)
    }

    /// Checks the input's field type and that the output is at least 1x1.
    fn check(&self, x: &GeometricTensor) -> Result<()> {
        let l = &self.layout;
        x.expect_type(&l.name, &l.in_type)?;
        let [_, _, h, w] = x.tensor.dims();
        let span = l.dilation * (l.kernel_size - 1) + 1;
        if h + 2 * l.padding < span || w + 2 * l.padding < span {
            return Err(NnError::Shape {
                layer: l.name.clone(),
                reason: format!(
                    "input {h}x{w} with padding {} is smaller than the dilated kernel ({span}x{span}): the output would be empty",
                    l.padding
                ),
            });
        }
        Ok(())
    }

    /// `[B, C_in, H, W] -> [B, C_out, H', W']`, equivariant: `f(g . x) = g . f(x)`.
    pub fn forward(&self, x: GeometricTensor) -> Result<GeometricTensor> {
        self.check(&x)?;
        let (filter, bias) = self.expand();
        let y = conv2d(x.tensor, filter, bias, self.options());
        Ok(GeometricTensor { tensor: y, field_type: self.layout.out_type.clone() })
    }

    /// The layer as a plain burn `Conv2d` with the filter expanded once (identical output).
    pub fn export(&self) -> Conv2d {
        let l = &self.layout;
        let (filter, bias) = self.expand();
        let p = l.padding;
        Conv2d {
            weight: Param::from_tensor(filter.detach()),
            bias: bias.map(|b| Param::from_tensor(b.detach())),
            stride: [l.stride; 2],
            kernel_size: [l.kernel_size; 2],
            dilation: [l.dilation; 2],
            groups: 1,
            padding: PaddingConfig2d::Explicit(p, p, p, p),
        }
    }
}
