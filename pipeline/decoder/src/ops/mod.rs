//! EEGNet's hot layers as candle custom ops: a hand-written CPU forward kernel and a
//! hand-written backward, plugged into candle's autograd with `Tensor::apply_op2/3`.
//!
//! Why: candle's stock `conv2d` backward always computes the input gradient with
//! `conv_transpose2d` (the temporal conv's input is data, so that work is wasted) and every
//! stock op allocates; on EEGNet that is 15x slower than PyTorch (ANCHORS.md). Here:
//!
//! - [`TemporalConv`]: a depthwise 1-D correlation along time with Keras' asymmetric 'same'
//!   padding. It is EEGNet's first layer (one input map, F1 filters of 64 taps applied to
//!   every electrode row) and the depthwise half of the separable conv (one 16-tap filter per
//!   map). The input gradient is computed only when asked (`input_grad`), so the first
//!   layer's backward is the weight gradient alone.
//! - [`ChannelMix`]: a per-time-step linear map over the rows of a map group: the depthwise
//!   spatial conv (C electrodes -> D maps per temporal filter) and the pointwise half of the
//!   separable conv (16 maps -> 16 maps, seen as one group of 16 rows).
//! - [`BatchNorm`]: Keras-equivalent batch normalisation over (N, H, W) per channel, saving
//!   the batch statistics for its backward and for the running averages.
//!
//! Determinism: every output element is computed by one thread in a fixed order, and every
//! reduction over samples (weight gradients, batch statistics) is done as one partial per
//! sample (or per channel) added in sample order, so results are bit-identical run to run
//! and independent of the number of rayon threads. Kernels use `f32::mul_add` everywhere
//! and are compiled twice, with and without AVX2+FMA (selected at run time by the `simd` crate,
//! which `MAKE_PAPER_SIMD` can lower): `mul_add` is a
//! fused operation on both paths, so they give the same bits; on the plain path it is merely
//! slower (a libm call).
//!
//! One file per op ([`TemporalConv`], [`ChannelMix`], [`BatchNorm`]); the row kernels the
//! first two share, with their AVX2 and AVX-512 versions, are in `rows`.

use candle_core::{CpuStorage, Layout, Result, Storage, Tensor, bail};

mod batch_norm;
mod channel_mix;
mod rows;
mod temporal_conv;

pub use batch_norm::{BatchNorm, BnStats};
pub use channel_mix::ChannelMix;
pub use temporal_conv::TemporalConv;

// ----------------------------------------------------------------------------------------
// plumbing

fn cpu_slice<'a>(s: &'a CpuStorage, l: &Layout, op: &str) -> Result<&'a [f32]> {
    let data = match s {
        CpuStorage::F32(v) => v.as_slice(),
        _ => bail!("{op}: only f32 tensors are supported"),
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => bail!("{op}: input must be contiguous"),
    }
}

/// Gives `f` the contiguous f32 data of a CPU tensor (copying only if it is a strided view).
fn with_data<R>(t: &Tensor, op: &str, f: impl FnOnce(&[f32]) -> Result<R>) -> Result<R> {
    let t = t.contiguous()?;
    let (s, l) = t.storage_and_layout();
    match &*s {
        Storage::Cpu(c) => f(cpu_slice(c, l, op)?),
        _ => bail!("{op}: only the CPU device is supported"),
    }
}

fn tensor(v: Vec<f32>, dims: &[usize]) -> Result<Tensor> {
    Tensor::from_vec(v, dims, &candle_core::Device::Cpu)
}
