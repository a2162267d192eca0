//! ResNet with BasicBlocks (ResNet-18 and other depths) in torchvision's layout and parameter
//! names (`conv1`, `bn1`, `layer1.0.conv1`, `layer2.0.downsample.0`, `fc`), so a torchvision
//! state_dict (`torch.save(model.state_dict())`) loads through burn's `PytorchStore`.
//!
//! Normalisation: BatchNorm (statistics loaded from the file) or GroupNorm with C/16 groups,
//! freshly initialised with the conv weights kept, as Diffusion Policy and the paper do.

use std::path::Path;

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};

use crate::kernels::{forward_conv2d, on_workers, PreparedConvs};

/// A convolution's forward: `forward_conv2d` or a prepared layer's.
type Conv<'c> = dyn Fn(&Conv2d, Tensor<4>) -> Tensor<4> + 'c;
use crate::kernels::max_pool2d;
use burn::nn::{
    BatchNorm, BatchNormConfig, GroupNorm, GroupNormConfig, Linear, LinearConfig, PaddingConfig2d,
};
use burn::store::{ModuleSnapshot, PytorchStore};
use burn::tensor::activation::relu;
use burn::tensor::ops::MaxPoolOptions;
use burn::tensor::{Device, Tensor};

use crate::error::NnError;

/// Which normalisation the blocks use.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum NormKind {
    /// BatchNorm2d, as torchvision.
    Batch,
    /// GroupNorm with C/16 groups (at least 1), as Diffusion Policy.
    Group,
}

/// A normalisation layer of either kind.
#[derive(Module, Debug)]
pub enum Norm {
    /// BatchNorm.
    Batch(BatchNorm),
    /// GroupNorm.
    Group(GroupNorm),
}

impl Norm {
    fn new(kind: NormKind, c: usize, device: &Device) -> Self {
        match kind {
            NormKind::Batch => Norm::Batch(BatchNormConfig::new(c).init(device)),
            NormKind::Group => Norm::Group(GroupNormConfig::new((c / 16).max(1), c).init(device)),
        }
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        match self {
            Norm::Batch(n) => n.forward(x),
            Norm::Group(n) => crate::kernels::group_norm(n, x),
        }
    }
}

fn conv(cin: usize, cout: usize, k: usize, stride: usize, pad: usize, device: &Device) -> Conv2d {
    Conv2dConfig::new([cin, cout], [k, k])
        .with_stride([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
        .with_bias(false)
        .init(device)
}

/// torchvision's BasicBlock.
#[derive(Module, Debug)]
pub struct BasicBlock {
    /// 3x3, stride s.
    pub conv1: Conv2d,
    /// Norm after conv1.
    pub bn1: Norm,
    /// 3x3.
    pub conv2: Conv2d,
    /// Norm after conv2.
    pub bn2: Norm,
    /// 1x1 projection and norm when the shape changes (`downsample.0`, `downsample.1`).
    pub downsample: Option<Downsample>,
}

/// The projection shortcut of a BasicBlock.
#[derive(Module, Debug)]
pub struct Downsample {
    /// 1x1, stride s.
    pub conv: Conv2d,
    /// Norm.
    pub bn: Norm,
}

impl BasicBlock {
    fn new(cin: usize, cout: usize, stride: usize, norm: NormKind, device: &Device) -> Self {
        let downsample = (stride != 1 || cin != cout).then(|| Downsample {
            conv: conv(cin, cout, 1, stride, 0, device),
            bn: Norm::new(norm, cout, device),
        });
        Self {
            conv1: conv(cin, cout, 3, stride, 1, device),
            bn1: Norm::new(norm, cout, device),
            conv2: conv(cout, cout, 3, 1, 1, device),
            bn2: Norm::new(norm, cout, device),
            downsample,
        }
    }

    /// The block with `conv(layer, x)` for each of its convolutions.
    fn forward_with(&self, x: Tensor<4>, conv: &Conv) -> Tensor<4> {
        let shortcut = match &self.downsample {
            Some(d) => d.bn.forward(conv(&d.conv, x.clone())),
            None => x.clone(),
        };
        let h = relu(self.bn1.forward(conv(&self.conv1, x)));
        relu(self.bn2.forward(conv(&self.conv2, h)) + shortcut)
    }
}

/// Configuration of a [`ResNet`]; the defaults are torchvision's ResNet-18.
#[derive(Config, Debug)]
pub struct ResNetConfig {
    /// Image channels.
    #[config(default = 3)]
    pub in_channels: usize,
    /// Channels of the first stage (64 in torchvision; each stage doubles it).
    #[config(default = 64)]
    pub width: usize,
    /// BasicBlocks in each of the four stages (`[2, 2, 2, 2]` is ResNet-18).
    #[config(default = "[2, 2, 2, 2]")]
    pub blocks: [usize; 4],
    /// Normalisation.
    #[config(default = "NormKind::Batch")]
    pub norm: NormKind,
    /// Classes of the `fc` head (`None`: trunk only).
    #[config(default = "Some(1000)")]
    pub num_classes: Option<usize>,
}

/// A ResNet with BasicBlocks (see the module docs).
#[derive(Module, Debug)]
pub struct ResNet {
    /// 7x7 stride-2 stem.
    pub conv1: Conv2d,
    /// Stem norm.
    pub bn1: Norm,
    /// Stage 1 (stride 1).
    pub layer1: Vec<BasicBlock>,
    /// Stage 2 (stride 2).
    pub layer2: Vec<BasicBlock>,
    /// Stage 3 (stride 2).
    pub layer3: Vec<BasicBlock>,
    /// Stage 4 (stride 2).
    pub layer4: Vec<BasicBlock>,
    /// Classifier after global average pooling.
    pub fc: Option<Linear>,
}

impl ResNetConfig {
    /// Diffusion Policy's trunk: GroupNorm, no `fc`, the given width and blocks.
    pub fn group_norm_trunk(width: usize, blocks: [usize; 4]) -> Self {
        Self::new()
            .with_width(width)
            .with_blocks(blocks)
            .with_norm(NormKind::Group)
            .with_num_classes(None)
    }

    /// Builds the network.
    pub fn init(&self, device: &Device) -> crate::Result<ResNet> {
        if self.width == 0 || self.blocks.contains(&0) || self.in_channels == 0 {
            return Err(NnError::Config {
                layer: "ResNet".into(),
                reason: format!(
                    "width {}, blocks {:?}, in_channels {}: all must be >= 1",
                    self.width, self.blocks, self.in_channels
                ),
            });
        }
        let mut c = self.width;
        let mut stages = vec![];
        for (i, &n) in self.blocks.iter().enumerate() {
            let cout = self.width << i;
            let stride = if i == 0 { 1 } else { 2 };
            stages.push(
                (0..n)
                    .map(|j| {
                        let b = BasicBlock::new(
                            c,
                            cout,
                            if j == 0 { stride } else { 1 },
                            self.norm,
                            device,
                        );
                        c = cout;
                        b
                    })
                    .collect::<Vec<_>>(),
            );
        }
        let [layer1, layer2, layer3, layer4]: [Vec<BasicBlock>; 4] =
            stages.try_into().expect("four stages");
        Ok(ResNet {
            conv1: conv(self.in_channels, self.width, 7, 2, 3, device),
            bn1: Norm::new(self.norm, self.width, device),
            layer1,
            layer2,
            layer3,
            layer4,
            fc: self.num_classes.map(|k| LinearConfig::new(c, k).init(device)),
        })
    }
}

impl ResNet {
    /// The trunk without pooling or fc: `[B, C, H, W] -> [B, 8 width, H/32, W/32]` (512x3x3
    /// for a 76x76 ResNet-18 input).
    pub fn trunk(&self, x: Tensor<4>) -> Tensor<4> {
        self.trunk_with(x, &|conv, x| forward_conv2d(conv, x))
    }

    /// The trunk's convolutions prepared for inference on fixed weights ([`PreparedConvs`]); it
    /// borrows the network, whose weights therefore stay as they were prepared.
    pub fn prepare(&self) -> PreparedConvs<'_> {
        let blocks = [&self.layer1, &self.layer2, &self.layer3, &self.layer4].into_iter().flatten();
        let convs = blocks.flat_map(|b| {
            [&b.conv1, &b.conv2].into_iter().chain(b.downsample.as_ref().map(|d| &d.conv))
        });
        PreparedConvs::new(std::iter::once(&self.conv1).chain(convs))
    }

    /// [`trunk`](Self::trunk) with the convolutions of [`prepare`](Self::prepare), on the thread
    /// pool's workers ([`on_workers`]).
    pub fn prepared_trunk(&self, prepared: &PreparedConvs, x: Tensor<4>) -> Tensor<4> {
        on_workers(|| self.trunk_with(x, &|conv, x| prepared.forward(conv, x)))
    }

    /// [`trunk`](Self::trunk) with `conv(layer, x)` for each of its convolutions.
    fn trunk_with(&self, x: Tensor<4>, conv: &Conv) -> Tensor<4> {
        let x = relu(self.bn1.forward(conv(&self.conv1, x)));
        let mut x =
            max_pool2d(x, MaxPoolOptions::new([3, 3]).with_stride([2, 2]).with_padding([1, 1]));
        for stage in [&self.layer1, &self.layer2, &self.layer3, &self.layer4] {
            for block in stage {
                x = block.forward_with(x, conv);
            }
        }
        x
    }

    /// The side of the trunk's output map for a square input of `size` (76 -> 3).
    pub fn trunk_size(size: usize) -> usize {
        let down = |s: usize, k: usize, stride: usize, pad: usize| (s + 2 * pad - k) / stride + 1;
        let s = down(down(size, 7, 2, 3), 3, 2, 1);
        (0..3).fold(s, |s, _| down(s, 3, 2, 1))
    }

    /// Logits: trunk, global average pooling, `fc`. Errors if built without `fc`.
    pub fn forward(&self, x: Tensor<4>) -> crate::Result<Tensor<2>> {
        let fc = self.fc.as_ref().ok_or_else(|| NnError::Config {
            layer: "ResNet".into(),
            reason: "built without fc (num_classes None): use trunk()".into(),
        })?;
        let t = self.trunk(x);
        let [b, c, _, _] = t.dims();
        Ok(fc.forward(t.mean_dims(&[2, 3]).reshape([b, c])))
    }

    /// Loads a torchvision state_dict file (`.pth`). With BatchNorm every key must match; with
    /// GroupNorm only the conv (and fc) weights are read and the norms keep their fresh init.
    /// Missing, unexpected and mis-shaped keys are errors that list the keys.
    pub fn load_torchvision(mut self, path: impl AsRef<Path>) -> crate::Result<Self> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let fail = |reason: String| NnError::Load { file: file.clone(), reason };
        if !path.is_file() {
            return Err(fail("no such file".into()));
        }
        let group = matches!(self.bn1, Norm::Group(_));
        let mut store = PytorchStore::from_file(path)
            .with_key_remapping(r"downsample\.0\.", "downsample.conv.")
            .with_key_remapping(r"downsample\.1\.", "downsample.bn.")
            .skip_enum_variants(true)
            .allow_partial(true);
        if group {
            store = store.with_regex(r"(conv\d?|downsample\.conv|fc)\.(weight|bias)$");
        }
        let result = self.load_from(&mut store).map_err(|e| fail(format!("{e}")))?;
        if !result.errors.is_empty() {
            let errs: Vec<String> = result.errors.iter().map(|e| format!("{e}")).collect();
            return Err(fail(format!("mis-shaped or unreadable keys: {}", errs.join("; "))));
        }
        let norm_key =
            |k: &str| k.contains("bn") || k.contains("downsample.1") || k.contains("downsample.bn");
        let missing: Vec<&str> = result
            .missing
            .iter()
            .map(|(k, _)| k.as_str())
            .filter(|k| !(group && norm_key(k)))
            .collect();
        if !missing.is_empty() {
            return Err(fail(format!("missing keys: {}", missing.join(", "))));
        }
        // Keys a torchvision file has that this module does not read on purpose.
        let ignorable = |k: &str| {
            k.ends_with("num_batches_tracked")
                || (group && norm_key(k))
                || (self.fc.is_none() && k.starts_with("fc."))
        };
        let unexpected: Vec<&str> =
            result.unused.iter().map(String::as_str).filter(|k| !ignorable(k)).collect();
        if !unexpected.is_empty() {
            return Err(fail(format!("unexpected keys: {}", unexpected.join(", "))));
        }
        Ok(self)
    }
}
