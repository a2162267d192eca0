//! The precision of the weights that a prepared layer keeps on the host for inference.

use burn::config::Config;

/// The precision of the host copy of a layer's weights that CPU inference reads: the U-Net's
/// few-column products at batch 1, the encoders' head, and where the CPU has AVX512-BF16 the
/// encoders' Winograd and paired patch layers. Training, other layers and other devices use
/// the f32 tensors.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum HostWeights {
    /// The weights as trained.
    F32,
    /// Each weight rounded to the nearest bfloat16 (8 significant bits): half the bytes read.
    /// On AVX512-BF16 the convolutions' products round their (transformed) inputs too and
    /// multiply in bfloat16 pairs. Elsewhere the convolutions keep their f32 products (the
    /// rounding alone would be no faster), and the bandwidth-bound products (the U-Net's, the
    /// head's) gain from the halved bytes.
    Bf16,
}
