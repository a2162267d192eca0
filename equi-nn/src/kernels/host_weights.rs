//! The precision of the weights that a prepared layer keeps on the host for inference.

use burn::config::Config;

/// The precision of the host copy of a layer's weights that CPU inference reads: the U-Net's
/// few-column products at batch 1 and the encoders' prepared convolutions (Winograd layers,
/// the head, and where the CPU has AVX512-BF16 the paired patch layers). Training, other
/// layers and other devices use the f32 tensors.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum HostWeights {
    /// The weights as trained.
    F32,
    /// Each weight rounded to the nearest bfloat16 (8 significant bits): half the bytes read.
    /// The convolutions' products round their (transformed) inputs too and multiply in
    /// bfloat16 pairs where the CPU has AVX512-BF16; elsewhere they multiply the same rounded
    /// values in f32 (the same rounding, no faster than `F32`), and only the U-Net's products
    /// gain from the halved bytes.
    Bf16,
}
