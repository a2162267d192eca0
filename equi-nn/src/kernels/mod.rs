//! CPU fast paths: backend operations that compute what burn's own operations compute (each
//! tested against burn's), with fewer passes, copies or threads left idle. The layers call them
//! through the functions re-exported here and hold the math; these files hold the speed. On wgpu,
//! and for dtypes other than f32, each falls back to burn's operation.
//!
//! - [`conv2d`](mod@conv2d): convolution with a backward of matrix products; [`winograd`]: its
//!   3x3 stride-1 forward (and input gradient) in 4/9 of the multiplications; [`tiled_conv`]:
//!   the other forwards without im2col's full copy; [`prepared_conv`]: a layer's forward with
//!   its weights laid out once, for inference, in f32 or bfloat16 ([`HostWeights`]), with
//!   [`patch_bf16`] for the bfloat16 layers outside Winograd and `bf16_pairs` the products
//!   both share;
//!   [`weight_grad`](mod@weight_grad): the weight gradient's products over patches built on
//!   the host.
//! - [`skinny_matmul`]: `W x` for a few columns `x`, `W` packed once into row panels (f32 or
//!   bfloat16): the head of a prepared encoder, and the U-Net's products at batch 1.
//! - [`group_norm`](mod@group_norm): GroupNorm forward and backward in one pass each.
//! - [`elu`](mod@elu): ELU as one pass, differentiated by [`slope_op`].
//! - [`max_pool`]: max pooling in two vectorised passes, without the argmax; its backward finds
//!   each window's maximum again.
//! - [`resample`]: the copies of an image batch under several pixel permutations or bilinear
//!   grid samples, in one pass.
//! - [`heap`]: [`keep_freed_memory`], the allocator setting that keeps tensor buffers off
//!   fresh pages; a program calls it once at start. `scratch`: per-thread work buffers that
//!   the Winograd paths reuse from call to call.
//! - [`workers`]: [`on_workers`], a whole forward on the thread pool, so that its parallel
//!   steps are not each handed over from the caller's thread (the prepared encoders use it).

use burn::backend::tensor::FloatTensor;
use burn::backend::Backend;
use burn::tensor::Device;

pub(crate) mod bf16_pairs;
pub mod conv2d;
pub mod elu;
pub mod group_norm;
pub mod heap;
pub mod host_weights;
pub mod max_pool;
pub mod patch_bf16;
pub mod prepared_conv;
pub mod resample;
pub(crate) mod scratch;
pub mod skinny_matmul;
pub mod slope;
pub mod tiled_conv;
pub mod weight_grad;
pub mod winograd;
pub mod workers;

#[cfg(test)]
pub(crate) mod testing;

pub use conv2d::{conv2d, forward_conv2d};
pub use elu::elu;
pub use group_norm::group_norm;
pub use heap::keep_freed_memory;
pub use host_weights::HostWeights;
pub use max_pool::max_pool2d;
pub use prepared_conv::{PreparedConv2d, PreparedConvs};
pub use resample::{resample_copies, SourceMap};
pub use slope::slope_op;
pub use workers::on_workers;

/// Whether `device` is a CPU backend (flex or ndarray, with or without autodiff), where host
/// products and this module's backward apply.
pub fn is_cpu(device: &Device) -> bool {
    *device == Device::flex() || *device == Device::ndarray()
}

/// A raw pointer that rayon's jobs may share; each job writes its own elements.
#[derive(Clone, Copy)]
struct Shared(*mut f32);
// SAFETY: the jobs that share one write disjoint elements (see each use).
unsafe impl Send for Shared {}
unsafe impl Sync for Shared {}

impl Shared {
    /// The pointer (a method, so that closures capture the whole `Shared`).
    fn at(self, offset: usize) -> *mut f32 {
        // SAFETY: callers stay inside the allocation the pointer came from.
        unsafe { self.0.add(offset) }
    }
}

/// Whether `t` is an f32 tensor on flex without autodiff (device equality ignores autodiff).
pub(crate) fn plain_flex_f32<const D: usize>(t: &burn::tensor::Tensor<D>) -> bool {
    let device = t.device();
    device == Device::flex() && !device.is_autodiff() && t.dtype() == burn::tensor::DType::F32
}

/// An f32 flex tensor's values in place (no copy): `None` for other backends and dtypes and for
/// strided layouts.
pub fn flex_values<B: Backend>(t: &FloatTensor<B>) -> Option<&[f32]> {
    (t as &dyn std::any::Any).downcast_ref::<burn::backend::flex::FlexTensor>()?.as_slice::<f32>()
}

/// [`flex_values`] where it applies, else a host copy ([`host`]).
pub fn values_of<B: Backend>(t: &FloatTensor<B>) -> std::borrow::Cow<'_, [f32]> {
    match flex_values::<B>(t) {
        Some(v) => std::borrow::Cow::Borrowed(v),
        None => std::borrow::Cow::Owned(host::<B>(t.clone())),
    }
}

/// An f32 CPU tensor's values on the host (for the CPU backend extensions: this one and
/// `diffusion`'s fused Mish).
pub fn host<B: Backend>(t: FloatTensor<B>) -> Vec<f32> {
    burn::tensor::read_sync(B::float_into_data(t))
        .expect("a CPU tensor reads back")
        .into_vec::<f32>()
        .expect("the fused CPU operations are only called on f32 tensors")
}
