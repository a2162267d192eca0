//! Frame Averaging: make ANY image -> features module C_N-equivariant (or invariant) without
//! touching it (the paper's "Pretrain + FA"):
//!
//! `Psi(x) = 1/|G| sum_g rho_out(g) Phi(g^-1 x)`.
//!
//! The N rotated copies `g^-1 x` go through the wrapped module as one batch (quarter turns are
//! exact pixel permutations, other angles bilinear with zero padding about the centre).
//! Output modes: `Invariant` (rho_out trivial: the mean), `Regular` (features of copy k read
//! as regular fields, field-major, cyclically rolled by +k, then averaged) and `Stacked`
//! (`Psi(x)_g = Phi(g^-1 x)`: a regular field per feature, built from any module).

use burn::module::Module;
use burn::tensor::Tensor;
use equi_core::{Group, GroupElement};

use crate::encoder::{FeatureRepresentation, ImageEncoder};
use crate::error::{NnError, Result};
use crate::geometric_tensor::transform_images;

/// How the per-copy features are combined.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameAveragingMode {
    /// The mean over the copies: invariant features.
    Invariant,
    /// Copy k's features as regular fields rolled by +k, averaged: equivariant.
    Regular,
    /// All copies side by side, one regular field per feature: equivariant.
    Stacked,
}

/// The Frame Averaging wrapper of an [`ImageEncoder`] for C_N.
#[derive(Module, Debug)]
pub struct FrameAveraging<M> {
    /// The wrapped module.
    pub inner: M,
    group_order: usize,
    #[module(skip)]
    mode: FrameAveragingMode,
}

impl<M: ImageEncoder> FrameAveraging<M> {
    /// Wraps `inner` for C_N; `Regular` needs a feature count divisible by N.
    pub fn new(inner: M, group_order: usize, mode: FrameAveragingMode) -> Result<Self> {
        Group::cyclic(group_order)?;
        let dim = inner.output().dim();
        if mode == FrameAveragingMode::Regular && !dim.is_multiple_of(group_order) {
            return Err(NnError::Config {
                layer: "FrameAveraging".into(),
                reason: format!("regular mode needs features divisible by N = {group_order}, the module gives {dim}"),
            });
        }
        Ok(Self { inner, group_order, mode })
    }

    /// The N copies `r^-k x`, stacked copy-major: `[N * B, C, H, W]`.
    pub fn copies(&self, x: Tensor<4>) -> Tensor<4> {
        let group = Group::cyclic(self.group_order).expect("checked in new");
        let elements: Vec<GroupElement> =
            (0..self.group_order).map(|k| group.inverse(GroupElement::rotation(k))).collect();
        transform_images(x, group, &elements)
    }
}

impl<M: ImageEncoder> FrameAveraging<M> {
    /// [`encode`](ImageEncoder::encode) with `inner` in place of the wrapped module: a form of
    /// it that computes the same function (its weights prepared for inference).
    pub fn encode_with(&self, inner: &impl ImageEncoder, images: Tensor<4>) -> Result<Tensor<2>> {
        let n = self.group_order;
        let b = images.dims()[0];
        let phi = inner.encode(self.copies(images))?;
        let d = phi.dims()[1];
        let per_copy = phi.reshape([n, b, d]);
        Ok(match self.mode {
            FrameAveragingMode::Invariant => per_copy.mean_dim(0).reshape([b, d]),
            FrameAveragingMode::Regular => {
                let fields = d / n;
                let rolled: Vec<Tensor<3>> = (0..n)
                    .map(|k| {
                        let f = per_copy.clone().narrow(0, k, 1).reshape([b, fields, n]);
                        // rho(r^k) on a regular field: v'[j + k] = v[j].
                        if k == 0 {
                            f
                        } else {
                            f.roll_dim(k as i64, 2)
                        }
                    })
                    .collect();
                Tensor::stack::<4>(rolled, 0).mean_dim(0).reshape([b, d])
            }
            FrameAveragingMode::Stacked => per_copy.permute([1, 2, 0]).reshape([b, d * n]),
        })
    }
}

impl<M: ImageEncoder> ImageEncoder for FrameAveraging<M> {
    /// `[B, C, H, W] -> [B, D]` (`[B, D * N]` in stacked mode).
    fn encode(&self, images: Tensor<4>) -> Result<Tensor<2>> {
        self.encode_with(&self.inner, images)
    }

    fn output(&self) -> FeatureRepresentation {
        let d = self.inner.output().dim();
        let n = self.group_order;
        match self.mode {
            FrameAveragingMode::Invariant => FeatureRepresentation::Plain { dim: d },
            FrameAveragingMode::Regular => {
                FeatureRepresentation::Regular { group_order: n, fields: d / n }
            }
            FrameAveragingMode::Stacked => {
                FeatureRepresentation::Regular { group_order: n, fields: d }
            }
        }
    }
}
