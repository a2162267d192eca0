//! The paper's equivariant encoder ("Equi Enc"): a C_N-steerable ResNet on
//! regular fields. At the paper configuration (C8, 3x76x76) it has 1,331,056 parameters, as
//! escnn builds it:
//!
//! ```text
//! R2Conv(3 trivial -> 8 regular, k5) + ReLU            76 -> 72
//! 2 x ResBlock per stage, widths 8, 16, 32, 64; MaxPool 2, 2, 2, 3 after each stage
//! R2Conv(64 -> 128 regular, k3)                        3 -> 1: 128 x N features
//! ResBlock = R2Conv k3 pad 1, ReLU, R2Conv k3 pad 1, + skip (1x1 R2Conv, no bias, when the
//! widths differ), ReLU.
//! ```
//!
//! Four options not in the paper: with `zero_init_residual` every block starts as its shortcut,
//! so the stem's features reach the head through max pools and 1x1 projections only at
//! initialisation; with `batch_norm` an [`InnerBatchNorm`] follows the stem and each k3
//! convolution, before its ReLU (and before the residual sum); `export()` folds it into the
//! convolution's weights and bias; with `keypoint_fields` the features end with
//! [`RegularKeypoints`] of the stem's map, softmax positions at the stem's resolution that the
//! max pools of the stages do not blur; with `nonlinearity` another pointwise function, e.g.
//! ELU, replaces every ReLU.

use crate::kernels::max_pool2d;
use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::Conv2d;
use burn::tensor::ops::MaxPoolOptions;
use burn::tensor::{Device, Tensor};
use equi_core::Group;

use super::regular_keypoints::{ExportedRegularKeypoints, RegularKeypoints};
use super::{FeatureRepresentation, ImageEncoder};
use crate::error::NnError;
use crate::field_type::FieldType;
use crate::geometric_tensor::GeometricTensor;
use crate::kernels::{forward_conv2d, on_workers, HostWeights, PreparedConvs};
use crate::normalization::InnerBatchNorm;
use crate::pointwise::{Nonlinearity, PointwiseNonlinearity};
use crate::pooling::PointwiseMaxPool;
use crate::r2conv::{R2Conv, R2ConvConfig};

/// Configuration of an [`EquiResNetEncoder`]; the defaults are the paper's.
#[derive(Config, Debug)]
pub struct EquiResNetEncoderConfig {
    /// N of C_N.
    #[config(default = 8)]
    pub group_order: usize,
    /// Image channels (trivial fields).
    #[config(default = 3)]
    pub in_channels: usize,
    /// Square input size in pixels.
    #[config(default = 76)]
    pub input_size: usize,
    /// Regular fields after the k5 stem.
    #[config(default = 8)]
    pub stem_fields: usize,
    /// Regular fields of each stage.
    #[config(default = "vec![8, 16, 32, 64]")]
    pub stage_fields: Vec<usize>,
    /// Max-pool size after each stage.
    #[config(default = "vec![2, 2, 2, 3]")]
    pub pools: Vec<usize>,
    /// Residual blocks per stage.
    #[config(default = 2)]
    pub blocks_per_stage: usize,
    /// Regular fields of the output.
    #[config(default = 128)]
    pub out_fields: usize,
    /// InnerBatchNorm after the stem and every k3 convolution of the blocks (the paper: none).
    #[config(default = false)]
    pub batch_norm: bool,
    /// Start every block's `conv2` at zero (torchvision's `zero_init_residual`), so that each
    /// block begins as its shortcut: `relu(skip(x))` (the paper: He init everywhere).
    #[config(default = false)]
    pub zero_init_residual: bool,
    /// Regular fields of equivariant spatial-softmax keypoints taken from the stem's map and
    /// appended to the features, two regular fields each ([`RegularKeypoints`]; the paper: 0).
    #[config(default = 0)]
    pub keypoint_fields: usize,
    /// The pointwise function after the stem and in the blocks (the paper: ReLU). With ReLU, a
    /// colour to which every stem filter responds negatively at initialisation reaches no
    /// later layer and passes no gradient back; ELU keeps it.
    #[config(default = "Nonlinearity::Relu")]
    pub nonlinearity: Nonlinearity,
}

/// One residual block on regular fields.
#[derive(Module, Debug)]
pub struct EquiResBlock {
    /// First k3 convolution (padding 1).
    pub conv1: R2Conv,
    /// Second k3 convolution (padding 1).
    pub conv2: R2Conv,
    /// 1x1 projection without bias when the widths differ.
    pub skip: Option<R2Conv>,
    /// Batch norm after `conv1` and after `conv2`, when configured.
    pub norms: Option<[InnerBatchNorm; 2]>,
    /// The configured nonlinearity, after `conv1` and after the sum.
    nonlin_mid: PointwiseNonlinearity,
    nonlin_out: PointwiseNonlinearity,
}

impl EquiResBlock {
    fn new(
        group: Group,
        fields_in: usize,
        fields_out: usize,
        batch_norm: bool,
        zero_init_residual: bool,
        nonlinearity: Nonlinearity,
        device: &Device,
    ) -> crate::Result<Self> {
        let (ti, to) =
            (FieldType::regular(group, fields_in), FieldType::regular(group, fields_out));
        let skip = if fields_in != fields_out {
            Some(R2ConvConfig::new(ti.clone(), to.clone(), 1).with_bias(false).init(device)?)
        } else {
            None
        };
        let norms = if batch_norm {
            Some([
                InnerBatchNorm::new(to.clone(), device)?,
                InnerBatchNorm::new(to.clone(), device)?,
            ])
        } else {
            None
        };
        Ok(Self {
            norms,
            conv1: R2ConvConfig::new(ti, to.clone(), 3).with_padding(1).init(device)?,
            conv2: R2ConvConfig::new(to.clone(), to.clone(), 3)
                .with_padding(1)
                .with_weight_gain(if zero_init_residual { 0.0 } else { 1.0 })
                .init(device)?,
            skip,
            nonlin_mid: PointwiseNonlinearity::new(to.clone(), nonlinearity)?,
            nonlin_out: PointwiseNonlinearity::new(to, nonlinearity)?,
        })
    }

    /// `σ(bn2(conv2(σ(bn1(conv1(x))))) + skip(x))` with σ the configured nonlinearity (the
    /// paper's ReLU), the norms only when configured.
    pub fn forward(&self, x: GeometricTensor) -> crate::Result<GeometricTensor> {
        let shortcut = match &self.skip {
            Some(s) => s.forward(x.clone())?.tensor,
            None => x.tensor.clone(),
        };
        let norm = |i: usize, t: GeometricTensor| match &self.norms {
            Some(n) => n[i].forward(t),
            None => Ok(t),
        };
        let h = norm(0, self.conv1.forward(x)?)?;
        let h = norm(1, self.conv2.forward(self.nonlin_mid.forward(h)?)?)?;
        let sum = GeometricTensor { tensor: h.tensor + shortcut, field_type: h.field_type };
        self.nonlin_out.forward(sum)
    }
}

/// The paper's C_N equivariant ResNet encoder (see the module docs).
#[derive(Module, Debug)]
pub struct EquiResNetEncoder {
    /// k5 stem, trivial -> regular.
    pub stem: R2Conv,
    /// Batch norm after the stem, when configured.
    pub stem_norm: Option<InnerBatchNorm>,
    /// Residual blocks, stage by stage.
    pub blocks: Vec<EquiResBlock>,
    /// Spatial max pools, one per stage.
    pools: Vec<PointwiseMaxPool>,
    /// k3 head to the output fields.
    pub head: R2Conv,
    /// Keypoints of the stem's map, when configured.
    pub keypoints: Option<RegularKeypoints>,
    /// The configured nonlinearity after the stem.
    stem_nonlin: PointwiseNonlinearity,
    blocks_per_stage: usize,
    in_channels: usize,
    input_size: usize,
    group_order: usize,
    /// Regular fields of the features: the head's and the keypoints'.
    out_fields: usize,
}

impl EquiResNetEncoderConfig {
    /// The small preset used on CPU: C8, widths 4-8-8-16, 32 output fields.
    pub fn cpu() -> Self {
        Self::new().with_stem_fields(4).with_stage_fields(vec![4, 8, 8, 16]).with_out_fields(32)
    }

    fn check(&self) -> crate::Result<usize> {
        let bad = |reason: String| NnError::Config { layer: "EquiResNetEncoder".into(), reason };
        if self.stage_fields.len() != self.pools.len() || self.stage_fields.is_empty() {
            return Err(bad(format!(
                "{} stages but {} pool sizes: give one pool size per stage",
                self.stage_fields.len(),
                self.pools.len()
            )));
        }
        if self.input_size < 5 {
            return Err(bad(format!("input {0}x{0} is smaller than the k5 stem", self.input_size)));
        }
        let mut size = self.input_size - 4;
        for (i, &p) in self.pools.iter().enumerate() {
            if p == 0 || !size.is_multiple_of(p) {
                return Err(bad(format!(
                    "stage {i} feature map {size}x{size} is not a multiple of its pool size {p}: \
                     pick an input size so that every pool divides (the paper: 76)"
                )));
            }
            size /= p;
        }
        if size < 3 {
            return Err(bad(format!(
                "the head's k3 conv needs at least 3x3, the last stage gives {size}x{size}"
            )));
        }
        Ok(size - 2)
    }

    /// Builds the encoder; errors on sizes that do not pool evenly or shrink below the head.
    pub fn init(&self, device: &Device) -> crate::Result<EquiResNetEncoder> {
        self.check()?;
        let group = Group::cyclic(self.group_order).map_err(NnError::from)?;
        let stem_out = FieldType::regular(group, self.stem_fields);
        let stem =
            R2ConvConfig::new(FieldType::trivial(group, self.in_channels), stem_out.clone(), 5)
                .init(device)?;
        let mut blocks = vec![];
        let mut pools = vec![];
        let mut width = self.stem_fields;
        for (&fields, &pool) in self.stage_fields.iter().zip(&self.pools) {
            for _ in 0..self.blocks_per_stage.max(1) {
                blocks.push(EquiResBlock::new(
                    group,
                    width,
                    fields,
                    self.batch_norm,
                    self.zero_init_residual,
                    self.nonlinearity,
                    device,
                )?);
                width = fields;
            }
            pools.push(PointwiseMaxPool::new(FieldType::regular(group, fields), pool)?);
        }
        let head = R2ConvConfig::new(
            FieldType::regular(group, width),
            FieldType::regular(group, self.out_fields),
            3,
        )
        .init(device)?;
        let stem_norm = if self.batch_norm {
            Some(InnerBatchNorm::new(stem_out.clone(), device)?)
        } else {
            None
        };
        let keypoints = match self.keypoint_fields {
            0 => None,
            k => Some(RegularKeypoints::new(stem_out.clone(), k, device)?),
        };
        Ok(EquiResNetEncoder {
            keypoints,
            stem,
            stem_norm,
            blocks,
            pools,
            head,
            stem_nonlin: PointwiseNonlinearity::new(stem_out, self.nonlinearity)?,
            blocks_per_stage: self.blocks_per_stage.max(1),
            in_channels: self.in_channels,
            input_size: self.input_size,
            group_order: self.group_order,
            out_fields: self.out_fields + 2 * self.keypoint_fields,
        })
    }
}

/// Errors unless `images` is `[batch, in_channels, input_size, input_size]`.
fn check_images(
    layer: &str,
    images: &Tensor<4>,
    in_channels: usize,
    input_size: usize,
) -> crate::Result<()> {
    let d = images.dims();
    if d[1] != in_channels || d[2] != input_size || d[3] != input_size {
        return Err(NnError::Shape {
            layer: layer.into(),
            reason: format!(
                "images {d:?}, expected [batch, {in_channels}, {input_size}, {input_size}]"
            ),
        });
    }
    Ok(())
}

impl EquiResNetEncoder {
    fn check_input(&self, images: &Tensor<4>) -> crate::Result<()> {
        check_images("EquiResNetEncoder", images, self.in_channels, self.input_size)
    }

    /// The feature maps after the stem's nonlinearity and after each stage's pool, `[B, fields_i * N,
    /// h_i, w_i]` (a diagnostic of what each depth still represents).
    pub fn stage_maps(&self, images: Tensor<4>) -> crate::Result<Vec<GeometricTensor>> {
        self.check_input(&images)?;
        let x = GeometricTensor::new(images, self.stem.in_type().clone())?;
        let mut x = self.stem.forward(x)?;
        if let Some(n) = &self.stem_norm {
            x = n.forward(x)?;
        }
        x = self.stem_nonlin.forward(x)?;
        let mut maps = vec![x.clone()];
        for (i, block) in self.blocks.iter().enumerate() {
            x = block.forward(x)?;
            if (i + 1) % self.blocks_per_stage == 0 {
                x = self.pools[i / self.blocks_per_stage].forward(x)?;
                maps.push(x.clone());
            }
        }
        Ok(maps)
    }

    /// `[B, C, H, W] -> [B, out_fields * N, h, w]` before the final spatial max.
    pub fn forward_map(&self, images: Tensor<4>) -> crate::Result<GeometricTensor> {
        let last = self.stage_maps(images)?.pop().expect("the stem map is always there");
        self.head.forward(last)
    }

    /// The plain-burn inference form: every filter expanded once into a `Conv2d` (batch norms
    /// folded in with their running statistics).
    pub fn export(&self) -> ExportedEquiResNet {
        let fold = |conv: &R2Conv, norm: Option<&InnerBatchNorm>| match norm {
            Some(n) => n.fold_into(conv.export()).expect("a norm follows its own convolution"),
            None => conv.export(),
        };
        ExportedEquiResNet {
            stem: fold(&self.stem, self.stem_norm.as_ref()),
            blocks: self
                .blocks
                .iter()
                .map(|b| ExportedBlock {
                    conv1: fold(&b.conv1, b.norms.as_ref().map(|n| &n[0])),
                    conv2: fold(&b.conv2, b.norms.as_ref().map(|n| &n[1])),
                    skip: b.skip.as_ref().map(R2Conv::export),
                })
                .collect(),
            pools: self.pools.iter().map(|p| p.kernel_size()).collect(),
            head: self.head.export(),
            keypoints: self.keypoints.as_ref().map(RegularKeypoints::export),
            blocks_per_stage: self.blocks_per_stage,
            nonlinearity: self.stem_nonlin.kind(),
            in_channels: self.in_channels,
            input_size: self.input_size,
            group_order: self.group_order,
            out_fields: self.out_fields,
        }
    }
}

impl ImageEncoder for EquiResNetEncoder {
    /// `[B, C, H, W] -> [B, (out_fields + 2 * keypoint_fields) * N]`: the head's features (a
    /// global spatial max if the head leaves more than 1x1), then the stem's keypoints.
    fn encode(&self, images: Tensor<4>) -> crate::Result<Tensor<2>> {
        let mut maps = self.stage_maps(images)?;
        let y = self.head.forward(maps.pop().expect("the stem map is always there"))?.tensor;
        let [b, c, _, _] = y.dims();
        let y = y.max_dims(&[2, 3]).reshape([b, c]);
        Ok(match &self.keypoints {
            Some(k) => Tensor::cat(vec![y, k.forward(maps.swap_remove(0))?], 1),
            None => y,
        })
    }

    fn output(&self) -> FeatureRepresentation {
        FeatureRepresentation::Regular { group_order: self.group_order, fields: self.out_fields }
    }
}

/// One exported residual block.
#[derive(Module, Debug)]
pub struct ExportedBlock {
    conv1: Conv2d,
    conv2: Conv2d,
    skip: Option<Conv2d>,
}

/// [`EquiResNetEncoder`] as plain burn modules (no basis expansion at run time), run through
/// the CPU kernels' convolutions ([`forward_conv2d`]).
#[derive(Module, Debug)]
pub struct ExportedEquiResNet {
    stem: Conv2d,
    blocks: Vec<ExportedBlock>,
    pools: Vec<usize>,
    head: Conv2d,
    keypoints: Option<ExportedRegularKeypoints>,
    blocks_per_stage: usize,
    #[module(skip)]
    nonlinearity: Nonlinearity,
    in_channels: usize,
    input_size: usize,
    group_order: usize,
    out_fields: usize,
}

impl ExportedEquiResNet {
    /// `[B, C, H, W] -> [B, features]`, the same function as the equivariant encoder.
    pub fn forward(&self, images: Tensor<4>) -> Tensor<2> {
        self.forward_with(images, &|conv, x| forward_conv2d(conv, x))
    }

    /// The encoder with every convolution's weights laid out once ([`PreparedConv2d`](crate::kernels::PreparedConv2d)), for
    /// inference on fixed weights: the same function as [`forward`](Self::forward).
    pub fn prepare(&self) -> PreparedEquiResNet<'_> {
        let mut convs = vec![&self.stem, &self.head];
        for b in &self.blocks {
            convs.extend([&b.conv1, &b.conv2].into_iter().chain(&b.skip));
        }
        PreparedEquiResNet { exported: self, convs: PreparedConvs::new(convs) }
    }

    /// [`ImageEncoder::output`] of the encoder it was exported from.
    fn representation(&self) -> FeatureRepresentation {
        FeatureRepresentation::Regular { group_order: self.group_order, fields: self.out_fields }
    }

    /// [`forward`](Self::forward) with `conv(layer, x)` for each of its convolutions, on the
    /// thread pool's workers ([`on_workers`]).
    fn forward_with(
        &self,
        images: Tensor<4>,
        conv: &(dyn Fn(&Conv2d, Tensor<4>) -> Tensor<4> + Sync),
    ) -> Tensor<2> {
        on_workers(|| self.forward_on_worker(images, conv))
    }

    fn forward_on_worker(
        &self,
        images: Tensor<4>,
        conv: &(dyn Fn(&Conv2d, Tensor<4>) -> Tensor<4> + Sync),
    ) -> Tensor<2> {
        let f = |x| self.nonlinearity.apply(x);
        let mut x = f(conv(&self.stem, images));
        let keypoints = self.keypoints.as_ref().map(|k| k.forward(x.clone()));
        for (i, b) in self.blocks.iter().enumerate() {
            let shortcut = match &b.skip {
                Some(s) => conv(s, x.clone()),
                None => x.clone(),
            };
            x = f(conv(&b.conv2, f(conv(&b.conv1, x))) + shortcut);
            if (i + 1) % self.blocks_per_stage == 0 {
                let k = self.pools[i / self.blocks_per_stage];
                x = max_pool2d(x, MaxPoolOptions::new([k, k]));
            }
        }
        let y = conv(&self.head, x);
        let [b, c, _, _] = y.dims();
        let y = y.max_dims(&[2, 3]).reshape([b, c]);
        match keypoints {
            Some(k) => Tensor::cat(vec![y, k], 1),
            None => y,
        }
    }
}

/// [`ExportedEquiResNet`] with its convolutions prepared ([`ExportedEquiResNet::prepare`]); it
/// borrows the exported encoder, whose weights therefore stay as they were prepared.
#[derive(Debug)]
pub struct PreparedEquiResNet<'a> {
    exported: &'a ExportedEquiResNet,
    convs: PreparedConvs<'a>,
}

impl PreparedEquiResNet<'_> {
    /// `[B, C, H, W] -> [B, features]`, the function of [`ExportedEquiResNet::forward`].
    pub fn forward(&self, images: Tensor<4>) -> Tensor<2> {
        self.exported.forward_with(images, &|conv, x| self.convs.forward(conv, x))
    }

    /// The same encoder with its Winograd layers' products in `precision`
    /// ([`PreparedConvs::with_host_weights`]).
    pub fn with_host_weights(self, precision: HostWeights) -> Self {
        Self { convs: self.convs.with_host_weights(precision), ..self }
    }
}

impl ImageEncoder for ExportedEquiResNet {
    /// [`forward`](Self::forward) after the input check of the encoder it was exported from.
    fn encode(&self, images: Tensor<4>) -> crate::Result<Tensor<2>> {
        check_images("ExportedEquiResNet", &images, self.in_channels, self.input_size)?;
        Ok(self.forward(images))
    }

    fn output(&self) -> FeatureRepresentation {
        self.representation()
    }
}

impl ImageEncoder for PreparedEquiResNet<'_> {
    /// [`forward`](Self::forward) after the input check of the encoder it was exported from.
    fn encode(&self, images: Tensor<4>) -> crate::Result<Tensor<2>> {
        let e = self.exported;
        check_images("PreparedEquiResNet", &images, e.in_channels, e.input_size)?;
        Ok(self.forward(images))
    }

    fn output(&self) -> FeatureRepresentation {
        self.exported.representation()
    }
}
