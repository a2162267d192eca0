//! A `Conv2d` with its weights laid out once, for inference with fixed weights.
//!
//! [`forward_conv2d`] lays a layer's filters out on every call: Winograd's filter transform
//! (16 values per channel pair, written and then read) is a third of the paper encoder's
//! batch-1 time. [`PreparedConv2d`] does it once. It borrows its `Conv2d`, so the weights
//! cannot change while it lives. Two cases are taken apart from [`forward_conv2d`] on flex f32:
//! - layers that [`winograd::applies`] to and whose output is at least 2x2 (one whole tile):
//!   [`winograd::conv2d_with`], the same bits as the unprepared Winograd path (F(2x2, 3x3)
//!   filters transformed here, F(4x4, 3x3) ones at the first output that takes them);
//! - a kernel that covers its whole unpadded input (output 1x1: the paper encoder's head) is
//!   the product `w [C_out, C_in k_h k_w] x x^T + b`: at batches up to [`MAX_SKINNY_N`], one
//!   read of the weights packed once ([`SkinnyWeights`], in bfloat16 under
//!   [`PreparedConvs::with_host_weights`]), elsewhere burn's matmul;
//! - other layers with outputs of fewer than [`FEW_OUTPUTS`] positions per image (ResNet-18's
//!   last stride-2 layers under Frame Averaging: 3x3) are one product
//!   `w [C_out, C_in k_h k_w] x cols^T` over the patches of every image, with the filters in
//!   their own layout, while their patches stay under [`SMALL_PATCHES`] values: im2col's
//!   product per image would read all the filters for a handful of columns, once per image.
//!   With more positions im2col is faster (its patches are runs of NHWC values).
//!
//! Everything else, and every other backend, is [`forward_conv2d`].
//!
//! [`PreparedConvs::with_host_weights`] packs the head's weights in bfloat16 and, on CPUs with
//! AVX512-BF16, puts the products of the Winograd layers and of the layers [`PatchPairs`]
//! takes (kernels at least 2 wide at stride 1 or 2: the stems, FA8's stride-2 3x3 layers) in
//! bfloat16 pairs, ahead of the cases above. Elsewhere those layers keep their f32 products:
//! the rounding alone would be no faster.

use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Backend, Flex, TensorMetadata};
use burn::nn::conv::Conv2d;
use burn::tensor::ops::ConvOptions;
use burn::tensor::{Shape, Tensor, TensorData};
use rayon::prelude::*;
use std::sync::OnceLock;

use super::conv2d::options_of;
use super::patch_bf16::PatchPairs;
use super::skinny_matmul::{SkinnyWeights, MAX_SKINNY_N};
use super::{forward_conv2d, plain_flex_f32, values_of, winograd, HostWeights};

/// One layer's prepared Winograd filters, bias and options.
#[derive(Debug, Clone)]
pub struct WinogradLayer {
    /// F(2x2, 3x3) filters, f32 or (under [`HostWeights::Bf16`] on AVX512-BF16) bfloat16.
    filters: winograd::Filters,
    /// For f32 products: the F(4x4, 3x3) filters, transformed at the first output that
    /// [`winograd::Tiling::for_output`] gives them (`None` under bfloat16).
    wide: Option<OnceLock<winograd::Filters>>,
    bias: Option<Vec<f32>>,
    options: ConvOptions<2>,
}

impl WinogradLayer {
    /// The filters for an `ho x wo` output of `conv`, the layer these were prepared from.
    fn filters_for(&self, conv: &Conv2d, [ho, wo]: [usize; 2]) -> &winograd::Filters {
        match &self.wide {
            Some(wide) if winograd::Tiling::for_output(ho, wo) == winograd::Tiling::F4x4 => wide
                .get_or_init(|| {
                    let w = flex_f32(conv.weight.val()).expect("a Winograd layer's weights");
                    winograd::Filters::tiled(&w, conv.weight.dims(), winograd::Tiling::F4x4)
                }),
            _ => &self.filters,
        }
    }
}

/// [`winograd::conv2d_with`] as a flex operation.
#[backend_extension(Flex)]
pub trait PreparedConvBackend: Backend {
    /// `[B, C_in, H, W] -> [B, C_out, H', W']` with `filters` and `bias`.
    fn conv2d_winograd_prepared(
        x: FloatTensor<Self>,
        filters: &winograd::Filters,
        bias: Option<&[f32]>,
        options: &ConvOptions<2>,
    ) -> FloatTensor<Self> {
        let xs = x.shape().dims::<4>();
        let ws = filters.shape();
        let device = x.device();
        let y = winograd::conv2d_with(&values_of::<Self>(&x), xs, filters, bias, options);
        let [ho, wo] = super::tiled_conv::out_hw(xs, ws, options);
        Self::float_from_data(TensorData::new(y, Shape::new([xs[0], ws[0], ho, wo])), &device)
    }
}

impl PreparedConvBackend for Flex {}

/// Output positions per image below which a layer that Winograd does not take is one product
/// over the whole batch (the `frame_averaging` bench's layers: at 3x3 outputs 0.71 against
/// 1.7 ms, at 5x5 0.59 against 0.53).
pub const FEW_OUTPUTS: usize = 16;

/// Patch values (batch x output positions x `C_in k_h k_w`) up to which that product runs
/// (4 MiB).
pub const SMALL_PATCHES: usize = 1 << 20;

/// The flex operation of the batch-wide product (see the module docs).
#[backend_extension(Flex)]
pub trait PatchProductBackend: Backend {
    /// `[B, C_in, H, W] -> [B, C_out, H', W']` for `w [C_out, C_in, k_h, k_w]` (row-major).
    fn conv2d_patch_product(
        x: FloatTensor<Self>,
        w: &[f32],
        ws: [usize; 4],
        bias: Option<&[f32]>,
        options: &ConvOptions<2>,
    ) -> FloatTensor<Self> {
        let xs = x.shape().dims::<4>();
        let device = x.device();
        let y = patch_product(&values_of::<Self>(&x), xs, w, ws, bias, options);
        let [ho, wo] = super::tiled_conv::out_hw(xs, ws, options);
        Self::float_from_data(TensorData::new(y, Shape::new([xs[0], ws[0], ho, wo])), &device)
    }
}

impl PatchProductBackend for Flex {}

/// [`PatchPairs::conv2d`] as a flex operation.
#[backend_extension(Flex)]
pub trait PatchPairsBackend: Backend {
    /// `[B, C_in, H, W] -> [B, C_out, H', W']` with `layer`'s paired filters and bias.
    fn conv2d_patch_pairs(x: FloatTensor<Self>, layer: &PatchPairs) -> FloatTensor<Self> {
        let xs = x.shape().dims::<4>();
        let ws = layer.shape();
        let device = x.device();
        let y = layer.conv2d(&values_of::<Self>(&x), xs);
        let [ho, wo] = super::tiled_conv::out_hw(xs, ws, layer.options());
        Self::float_from_data(TensorData::new(y, Shape::new([xs[0], ws[0], ho, wo])), &device)
    }
}

impl PatchPairsBackend for Flex {}

/// `conv2d(x, w) + bias` as one product over the patches of every image: `cols [B H' W',
/// C_in k_h k_w]` (in the filters' own order), `w x cols^T -> [C_out, B H' W']`, then each
/// image's block moved to `[B, C_out, H', W']`.
fn patch_product(
    x: &[f32],
    xs: [usize; 4],
    w: &[f32],
    ws: [usize; 4],
    bias: Option<&[f32]>,
    options: &ConvOptions<2>,
) -> Vec<f32> {
    let [batch, c_in, h, wd] = xs;
    let [c_out, _, kh, kw] = ws;
    let [ho, wo] = super::tiled_conv::out_hw(xs, ws, options);
    let (s, d) = (options.stride, options.dilation);
    let p = [options.padding[0].0 as isize, options.padding[1].0 as isize];
    let (spatial, k) = (ho * wo, c_in * kh * kw);
    let n = batch * spatial;
    let mut cols = vec![0f32; n * k];
    cols.par_chunks_mut(k).enumerate().for_each(|(col, row)| {
        let (b, q) = (col / spatial, col % spatial);
        let (oy, ox) = (q / wo, q % wo);
        for (c, taps) in row.chunks_exact_mut(kh * kw).enumerate() {
            let plane = &x[(b * c_in + c) * h * wd..][..h * wd];
            for i in 0..kh {
                let iy = (oy * s[0] + i * d[0]) as isize - p[0];
                if iy < 0 || iy >= h as isize {
                    continue;
                }
                for j in 0..kw {
                    let ix = (ox * s[1] + j * d[1]) as isize - p[1];
                    if ix >= 0 && ix < wd as isize {
                        taps[i * kw + j] = plane[iy as usize * wd + ix as usize];
                    }
                }
            }
        }
    });
    let mut product = vec![0f32; c_out * n];
    // SAFETY: `product` holds C_out rows of n values, n apart, and nothing else uses it.
    unsafe { super::tiled_conv::gemm(w, &cols, c_out, k, n, product.as_mut_ptr(), n) };
    super::tiled_conv::images_of(&product, batch, c_out, spatial, bias)
}

/// `conv`'s forward with its weights laid out once (see the module docs).
#[derive(Debug)]
pub struct PreparedConv2d<'a> {
    conv: &'a Conv2d,
    winograd: Option<WinogradLayer>,
    /// The filters and bias on the host, for the batch-wide patch product.
    host: Option<(Vec<f32>, Option<Vec<f32>>)>,
    /// Under [`HostWeights::Bf16`], for a layer outside Winograd that [`PatchPairs::applies`]
    /// to: its filters in bfloat16 pairs, built by the first forward that takes that path (the
    /// head, whose kernel covers its input, never does).
    pairs: Option<OnceLock<PatchPairs>>,
    /// For a kernel that covers its input: its weights packed for the product with a few
    /// columns, and its bias, built by the first forward that takes that path (`None` off flex
    /// f32).
    head: OnceLock<Option<(SkinnyWeights, Option<Vec<f32>>)>>,
    /// The precision of the head's packed weights.
    head_weights: HostWeights,
}

/// An f32 flex tensor's values (`None` elsewhere).
fn flex_f32<const D: usize>(t: Tensor<D>) -> Option<Vec<f32>> {
    plain_flex_f32(&t).then(|| t.into_data().try_to_vec::<f32>().expect("an f32 tensor's values"))
}

impl<'a> PreparedConv2d<'a> {
    /// Lays out `conv`'s weights for the cases its shape allows (see the module docs).
    pub fn new(conv: &'a Conv2d) -> Self {
        let weight = conv.weight.val();
        let ws = weight.dims();
        let winograd = options_of(conv)
            // The widest input the filters allow: whether Winograd applies then depends on the
            // filters and options alone; `forward` checks the actual input.
            .filter(|o| winograd::applies([1, ws[1], 8, 8], ws, o))
            .and_then(|options| {
                let w = flex_f32(weight)?;
                let bias = conv.bias.as_ref().map(|b| flex_f32(b.val()));
                Some(WinogradLayer {
                    filters: winograd::Filters::tiled(&w, ws, winograd::Tiling::F2x2),
                    wide: Some(OnceLock::new()),
                    bias: bias.map(|b| b.expect("a flex layer's bias is on flex")),
                    options,
                })
            });
        let host = match (&winograd, options_of(conv)) {
            (None, Some(_)) => flex_f32(conv.weight.val())
                .map(|w| (w, conv.bias.as_ref().and_then(|b| flex_f32(b.val())))),
            _ => None,
        };
        Self {
            conv,
            winograd,
            host,
            pairs: None,
            head: OnceLock::new(),
            head_weights: HostWeights::F32,
        }
    }

    /// Rounds this layer's products to bfloat16: on CPUs with AVX512-BF16 the Winograd filters
    /// ([`winograd::Filters::bf16`]), or, for another layer that [`PatchPairs::applies`] to,
    /// its paired filters at their first use; on every CPU, for a kernel that covers its whole
    /// input, its packed weights.
    fn round_to_bf16(&mut self) {
        self.head_weights = HostWeights::Bf16;
        if let Some(layer) = self.winograd.as_mut() {
            let w = flex_f32(self.conv.weight.val()).expect("a Winograd layer's weights");
            if let Some(filters) = winograd::Filters::bf16(&w, layer.filters.shape()) {
                layer.filters = filters;
                layer.wide = None;
            }
            return;
        }
        let ws = self.conv.weight.dims();
        let applies = options_of(self.conv).is_some_and(|o| PatchPairs::applies(ws, &o));
        if self.host.is_some() && applies {
            self.pairs = Some(OnceLock::new());
        }
    }

    /// `[B, C_in, H, W] -> [B, C_out, H', W']`, the function of `conv.forward`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let (xs, weight) = (x.dims(), self.conv.weight.val());
        let ws = weight.dims();
        let Some(options) = options_of(self.conv).filter(|_| plain_flex_f32(&x)) else {
            return forward_conv2d(self.conv, x);
        };
        let [ho, wo] = super::tiled_conv::out_hw(xs, ws, &options);
        if let Some(layer) = &self.winograd {
            if winograd::applies(xs, ws, &options) && ho >= 2 && wo >= 2 {
                return Tensor::from_dispatch(
                    <burn::backend::Dispatch as PreparedConvBackend>::conv2d_winograd_prepared(
                        x.into_dispatch(),
                        layer.filters_for(self.conv, [ho, wo]),
                        layer.bias.as_deref(),
                        &layer.options,
                    ),
                );
            }
        }
        let unpadded = options.padding == [(0, 0); 2] && options.groups == 1;
        if unpadded && [xs[2], xs[3]] == [ws[2], ws[3]] {
            // The kernel covers the input: one product (output [B, C_out, 1, 1]).
            let [b, c_out] = [xs[0], ws[0]];
            let k = ws[1] * ws[2] * ws[3];
            if (1..=MAX_SKINNY_N).contains(&b) && xs[1] == ws[1] {
                if let Some((w, bias)) = self.head.get_or_init(|| self.packed_head()) {
                    return head_product(x, w, bias.as_deref());
                }
            }
            let y = x.reshape([b, k]).matmul(weight.reshape([c_out, k]).transpose());
            let y = match &self.conv.bias {
                Some(bias) => y + bias.val().reshape([1, c_out]),
                None => y,
            };
            return y.reshape([b, c_out, 1, 1]);
        }
        // An empty batch or another channel count goes to burn's convolution (and its error).
        if let Some(pairs) = self.pairs.as_ref().filter(|_| xs[0] > 0 && xs[1] == ws[1]) {
            let (w, bias) = self.host.as_ref().expect("pairs are only set beside host filters");
            let pairs = pairs.get_or_init(|| PatchPairs::new(w, ws, bias.as_deref(), &options));
            return Tensor::from_dispatch(
                <burn::backend::Dispatch as PatchPairsBackend>::conv2d_patch_pairs(
                    x.into_dispatch(),
                    pairs,
                ),
            );
        }
        if let Some((w, bias)) = &self.host {
            let patches = xs[0] * ho * wo * ws[1] * ws[2] * ws[3];
            let symmetric = options.padding.iter().all(|&(a, b)| a == b);
            let few = ho * wo < FEW_OUTPUTS && patches <= SMALL_PATCHES;
            if options.groups == 1 && symmetric && few {
                return Tensor::from_dispatch(
                    <burn::backend::Dispatch as PatchProductBackend>::conv2d_patch_product(
                        x.into_dispatch(),
                        w,
                        ws,
                        bias.as_deref(),
                        &options,
                    ),
                );
            }
        }
        forward_conv2d(self.conv, x)
    }
}

impl PreparedConv2d<'_> {
    /// The layer's weights `[C_out, C_in k_h k_w]` packed in [`Self::head_weights`], and its
    /// bias (`None` off flex f32).
    fn packed_head(&self) -> Option<(SkinnyWeights, Option<Vec<f32>>)> {
        let [c_out, c_in, kh, kw] = self.conv.weight.dims();
        let w = flex_f32(self.conv.weight.val())?;
        let bias = match &self.conv.bias {
            Some(b) => Some(flex_f32(b.val())?),
            None => None,
        };
        Some((SkinnyWeights::pack(&w, c_out, c_in * kh * kw, self.head_weights), bias))
    }
}

/// `x [B, C_in, k_h, k_w] -> [B, C_out, 1, 1]`: `w x^T + bias` with `x` on flex f32 and `B`
/// at most [`MAX_SKINNY_N`].
fn head_product(x: Tensor<4>, w: &SkinnyWeights, bias: Option<&[f32]>) -> Tensor<4> {
    let [b, c, kh, kw] = x.dims();
    let k = c * kh * kw;
    let device = x.device();
    let xv = x.into_data().try_to_vec::<f32>().expect("a flex f32 tensor's values");
    // [B, K] -> [K, B], the product's columns.
    let cols: Vec<f32> = (0..k * b).map(|i| xv[(i % b) * k + i / b]).collect();
    let y = w.matmul(&cols, b);
    let c_out = w.rows();
    let out: Vec<f32> = (0..b * c_out)
        .map(|i| y[(i % c_out) * b + i / c_out] + bias.map_or(0.0, |bias| bias[i % c_out]))
        .collect();
    Tensor::from_data(TensorData::new(out, [b, c_out, 1, 1]), &device)
}

/// The prepared forms of a module's convolutions, found by the layer they were prepared from
/// (a module's forward runs with `|conv, x| prepared.forward(conv, x)` in place of
/// [`forward_conv2d`]).
#[derive(Debug)]
pub struct PreparedConvs<'a> {
    convs: Vec<PreparedConv2d<'a>>,
}

impl<'a> PreparedConvs<'a> {
    /// Prepares each of `convs`.
    pub fn new(convs: impl IntoIterator<Item = &'a Conv2d>) -> Self {
        Self { convs: convs.into_iter().map(PreparedConv2d::new).collect() }
    }

    /// The same layers with their products in `precision`: for [`HostWeights::Bf16`], on CPUs
    /// with AVX512-BF16 the Winograd layers' ([`winograd::Filters::bf16`]) and those of the
    /// other layers that [`PatchPairs::applies`] to, and on every CPU the weights of a head
    /// whose kernel covers its input; 1x1 kernels stay f32. [`HostWeights::F32`] leaves every
    /// layer as it is.
    pub fn with_host_weights(mut self, precision: HostWeights) -> Self {
        if precision == HostWeights::Bf16 {
            self.convs.iter_mut().for_each(PreparedConv2d::round_to_bf16);
        }
        self
    }

    /// `conv`'s prepared forward; [`forward_conv2d`] for a layer that was not prepared.
    pub fn forward(&self, conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
        match self.convs.iter().find(|p| std::ptr::eq(p.conv, conv)) {
            Some(p) => p.forward(x),
            None => forward_conv2d(conv, x),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::testing::{differing_bits, max_rel, values};
    use burn::nn::conv::Conv2dConfig;
    use burn::nn::PaddingConfig2d;
    use burn::tensor::Device;

    fn host(t: Tensor<4>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    /// The prepared forward against `forward_conv2d`: the same bits where Winograd or im2col
    /// runs (their code, their filters), within f32 rounding where a product over the batch
    /// replaces them.
    #[test]
    fn computes_the_layers_forward() {
        let device = Device::flex();
        // (input, output channels, kernel, stride, padding): Winograd (12 and 9 px in F(2x2,
        // 3x3) tiles, 20 px in F(4x4, 3x3) ones), a 1x1 output (the paper's head, 3x3 on 3x3 unpadded, at batch 1 and 3: the
        // packed product's columns), a 3x3 output (Winograd
        // on two partial tiles), a 5x5 stem and a 1x1 shortcut (im2col), ResNet-18's last
        // stride-2 3x3 and 1x1 layers under Frame Averaging and a padded 3x3 output (one
        // product over the batch), its 10x10 stride-2 shortcut and a 7x6 output (im2col).
        let cases = [
            ([1, 64, 12, 12], 64, 3, 1, 1),
            ([2, 128, 9, 9], 64, 3, 1, 1),
            ([1, 64, 20, 20], 72, 3, 1, 1),
            ([1, 96, 3, 3], 80, 3, 1, 0),
            ([3, 96, 3, 3], 80, 3, 1, 0),
            ([3, 64, 5, 5], 64, 3, 1, 0),
            ([1, 3, 16, 16], 16, 5, 1, 0),
            ([1, 64, 9, 9], 128, 1, 1, 0),
            ([8, 256, 5, 5], 512, 3, 2, 1),
            ([8, 256, 5, 5], 512, 1, 2, 0),
            ([2, 5, 5, 6], 7, 3, 2, 1),
            ([8, 64, 19, 19], 128, 1, 2, 0),
            ([3, 5, 11, 10], 7, 3, 2, 2),
        ];
        for (xs, c_out, k, st, p) in cases {
            let conv = Conv2dConfig::new([xs[1], c_out], [k, k])
                .with_stride([st, st])
                .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
                .init(&device);
            let x = values(xs, 7, 1.0, &device);
            let expected = host(forward_conv2d(&conv, x.clone()));
            let prepared = PreparedConv2d::new(&conv);
            let got = host(prepared.forward(x));
            assert_eq!(got.len(), expected.len(), "{xs:?} k{k}");
            let winograd = k == 3 && st == 1 && xs[1] >= 64 && c_out >= 64;
            let [ho, wo] = [xs[2], xs[3]].map(|n| (n + 2 * p - k) / st + 1);
            let whole = [xs[2], xs[3]] == [k, k] && p == 0;
            if !whole && (winograd || ho * wo >= FEW_OUTPUTS) {
                assert_eq!(differing_bits(&got, &expected), 0, "{xs:?} k{k} s{st} p{p}");
            } else {
                let e = max_rel(&got, &expected);
                assert!(e < 1e-5, "{xs:?} k{k} s{st} p{p}: {e:.2e}");
            }
            assert_eq!(prepared.winograd.is_some(), winograd);
            if let Some(layer) = &prepared.winograd {
                let wide = layer.wide.as_ref().and_then(OnceLock::get).is_some();
                let f4 = winograd::Tiling::for_output(ho, wo) == winograd::Tiling::F4x4;
                assert_eq!(wide, f4, "{xs:?}: F(4x4, 3x3) filters built");
            }
        }
    }

    /// With bfloat16 products the Winograd layers and the paired patch layers (on AVX512-BF16)
    /// move by the rounding of their operands (8 significant bits) and the head by that of its
    /// weights, no further; 1x1 kernels, and elsewhere the Winograd and patch layers, keep
    /// their f32 products.
    #[test]
    fn bf16_products_stay_within_their_rounding() {
        let device = Device::flex();
        let paired = crate::kernels::bf16_pairs::has_bf16();
        // (input, output channels, kernel, stride, padding, rounded): Winograd at the paper's
        // widths (a 24 px, the 18 and 9 px maps) and an odd channel count (3.6e-3 to 4.5e-3 of
        // the largest output); the C8 stem (5x5), FA8's 7x7 stem and a stride-2 3x3 layer
        // where the CPU pairs them; a 1x1 shortcut; the head at batch 1 and 2 (its weights).
        let cases = [
            ([1, 64, 24, 24], 64, 3, 1, 1, paired),
            ([1, 256, 18, 18], 256, 3, 1, 1, paired),
            ([1, 512, 9, 9], 512, 3, 1, 1, paired),
            ([2, 65, 7, 7], 67, 3, 1, 1, paired),
            ([1, 3, 16, 16], 16, 5, 1, 0, paired),
            ([2, 3, 24, 24], 64, 7, 2, 3, paired),
            ([2, 64, 10, 10], 128, 3, 2, 1, paired),
            ([2, 64, 10, 10], 128, 1, 2, 0, false),
            ([1, 96, 3, 3], 80, 3, 1, 0, true),
            ([2, 512, 3, 3], 1024, 3, 1, 0, true),
        ];
        for (xs, c_out, k, s, p, rounded) in cases {
            let conv = Conv2dConfig::new([xs[1], c_out], [k, k])
                .with_stride([s, s])
                .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
                .init(&device);
            let x = values(xs, 9, 1.0, &device);
            let expected = host(forward_conv2d(&conv, x.clone()));
            let prepared = PreparedConvs::new([&conv]).with_host_weights(HostWeights::Bf16);
            let got = host(prepared.forward(&conv, x));
            let e = max_rel(&got, &expected);
            let tolerance = if rounded { 1e-2 } else { 1e-5 };
            assert!(e <= tolerance, "{xs:?} -> {c_out} k{k}: {e:.2e} against {tolerance:.1e}");
            assert_eq!(e > 1e-5, rounded, "{xs:?} k{k}: {e:.2e}, rounded only where bf16 applies");
        }
    }

    /// On the autodiff device the prepared layer is the plain forward, gradients included.
    #[test]
    fn autodiff_inputs_take_the_plain_forward() {
        let device = Device::flex().autodiff();
        let conv = Conv2dConfig::new([64, 64], [3, 3])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init(&device);
        let x = values([1, 64, 6, 6], 8, 1.0, &device).require_grad();
        let prepared = PreparedConv2d::new(&conv);
        assert!(prepared.winograd.is_none());
        let y = prepared.forward(x.clone());
        let grads = y.sum().backward();
        assert_eq!(x.grad(&grads).unwrap().dims(), [1, 64, 6, 6]);
    }
}
