//! CLIP's AttentionPool2d: the mean token attends to all pixels (plus a learned positional
//! embedding) with multi-head attention; the pooled token is projected to the output.
//!
//! `[B, C, H, W] -> [B, out]`; tokens `[mean, x_1 .. x_HW] + pos`, `q = W_q t_0`, `k = W_k t`,
//! `v = W_v t`, per head `softmax(q k^T / sqrt(C / heads)) v`, then `c_proj`. Computed per head as
//! `W_v (sum_l a_l t_l) + b_v` with `a = softmax((W_k^T q) . t_l / sqrt(C / heads))` (the key
//! bias adds one logit to every token, and the weights sum to 1), so that the keys and values of
//! the tokens are never formed: a fifth of the multiplications on a 3x3 map.

use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::softmax;
use burn::tensor::{Device, Distribution, Tensor};

use crate::error::NnError;

/// Configuration of an [`AttentionPool2d`].
#[derive(Config, Debug)]
pub struct AttentionPool2dConfig {
    /// Side of the square input map (3 for a 76x76 ResNet-18 input).
    pub spatial_dim: usize,
    /// Channels C.
    pub embed_dim: usize,
    /// Attention heads (C must be divisible by it).
    pub num_heads: usize,
    /// Output features (default: C).
    pub output_dim: Option<usize>,
}

/// CLIP-style attention pooling (see the module docs).
#[derive(Module, Debug)]
pub struct AttentionPool2d {
    /// `[HW + 1, C]`, initialised `N(0, 1) / sqrt(C)`.
    pub positional_embedding: Param<Tensor<2>>,
    /// Query projection.
    pub q_proj: Linear,
    /// Key projection.
    pub k_proj: Linear,
    /// Value projection.
    pub v_proj: Linear,
    /// Output projection.
    pub c_proj: Linear,
    num_heads: usize,
}

impl AttentionPool2dConfig {
    /// Builds the layer.
    pub fn init(&self, device: &Device) -> crate::Result<AttentionPool2d> {
        let c = self.embed_dim;
        if self.num_heads == 0 || !c.is_multiple_of(self.num_heads) || self.spatial_dim == 0 {
            return Err(NnError::Config {
                layer: "AttentionPool2d".into(),
                reason: format!(
                    "embed_dim {c} must be a multiple of num_heads {} (and spatial_dim {} >= 1)",
                    self.num_heads, self.spatial_dim
                ),
            });
        }
        let l = self.spatial_dim * self.spatial_dim + 1;
        let pos =
            Tensor::random([l, c], Distribution::Normal(0.0, 1.0), device) / (c as f64).sqrt();
        Ok(AttentionPool2d {
            positional_embedding: Param::from_tensor(pos),
            q_proj: LinearConfig::new(c, c).init(device),
            k_proj: LinearConfig::new(c, c).init(device),
            v_proj: LinearConfig::new(c, c).init(device),
            c_proj: LinearConfig::new(c, self.output_dim.unwrap_or(c)).init(device),
            num_heads: self.num_heads,
        })
    }
}

impl AttentionPool2d {
    /// `[B, C, H, W] -> [B, out]`; errors unless `H W + 1` matches the positional embedding.
    pub fn forward(&self, x: Tensor<4>) -> crate::Result<Tensor<2>> {
        let [b, c, h, w] = x.dims();
        let [l, ce] = self.positional_embedding.dims();
        if ce != c || h * w + 1 != l {
            return Err(NnError::Shape {
                layer: "AttentionPool2d".into(),
                reason: format!(
                    "input {:?} needs {} channels and {} pixels",
                    [b, c, h, w],
                    ce,
                    l - 1
                ),
            });
        }
        let tokens = x.reshape([b, c, h * w]).swap_dims(1, 2); // [B, HW, C]
        let mean = tokens.clone().mean_dim(1); // [B, 1, C]
        let t =
            Tensor::cat(vec![mean, tokens], 1) + self.positional_embedding.val().unsqueeze_dim(0);
        let (nh, dh) = (self.num_heads, c / self.num_heads);
        // q [B, C] -> [heads, B, dh], scaled.
        let q = self.q_proj.forward(t.clone().narrow(1, 0, 1).reshape([b, c]));
        let q = q.reshape([b, nh, dh]).swap_dims(0, 1) / (dh as f64).sqrt();
        // Per head, q.(W_k t + b_k) = (W_k^T q).t + q.b_k, and q.b_k is the same for every token:
        // W_k^T per head [heads, dh, C], u [B, heads, C], the attention weights [B, heads, L].
        let wk = self.k_proj.weight.val().reshape([c, nh, dh]).permute([1, 2, 0]);
        let u = q.matmul(wk).swap_dims(0, 1);
        let att = softmax(u.matmul(t.clone().swap_dims(1, 2)), 2);
        // They sum to 1: sum_l a_l (W_v t_l + b_v) = W_v (sum_l a_l t_l) + b_v, with the pooled
        // tokens [heads, B, C], W_v per head [heads, C, dh] and the heads' outputs [heads, B, dh].
        let pooled = att.matmul(t).swap_dims(0, 1);
        let wv = self.v_proj.weight.val().reshape([c, nh, dh]).swap_dims(0, 1);
        let mut o = pooled.matmul(wv);
        if let Some(bias) = &self.v_proj.bias {
            o = o + bias.val().reshape([nh, 1, dh]);
        }
        let o = o.swap_dims(0, 1).reshape([b, 1, c]);
        Ok(self.c_proj.forward(o).reshape([b as i64, -1]))
    }
}
