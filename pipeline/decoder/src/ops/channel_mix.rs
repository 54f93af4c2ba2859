//! [`ChannelMix`]: EEGNet's depthwise spatial conv and the pointwise half of its separable conv.

use super::rows::{axpy, dot};
use super::{cpu_slice, tensor, with_data};
use candle_core::{CpuStorage, CustomOp2, Layout, Result, Shape, Tensor, bail};
use rayon::prelude::*;

/// Linear map over the H rows of each input map, at every time step: `x` (N, G, H, T),
/// `w` (O, H) with O a multiple of G; output (N, O, 1, T) with
/// `out[n, o, 0, t] = sum_h w[o, h] * x[n, o / (O / G), h, t]`.
/// EEGNet's depthwise spatial conv is G = F1, H = electrodes, O = F1 * D; the pointwise conv
/// of the separable block is G = 1, H = O = 16 (after viewing (N, 16, 1, T) as (N, 1, 16, T)).
#[derive(Debug, Clone, Copy)]
pub struct ChannelMix {
    /// Whether the backward computes the gradient of `x`.
    pub input_grad: bool,
}

#[derive(Clone, Copy)]
struct CmDims {
    n: usize,
    g: usize,
    h: usize,
    t: usize,
    o: usize,
}

fn cm_dims(xs: &[usize], ws: &[usize]) -> Result<CmDims> {
    let (&[n, g, h, t], &[o, h2]) = (xs, ws) else {
        bail!("channel-mix: expected x (N, G, H, T) and w (O, H), got {xs:?} and {ws:?}")
    };
    if h != h2 || g == 0 || o % g != 0 {
        bail!("channel-mix: x {xs:?} and w {ws:?} do not fit");
    }
    Ok(CmDims { n, g, h, t, o })
}

#[inline(always)]
fn cm_fwd_sample_impl<const U: usize>(x: &[f32], w: &[f32], out: &mut [f32], d: CmDims) {
    let per = d.o / d.g;
    for o in 0..d.o {
        let gi = o / per;
        let row = &mut out[o * d.t..(o + 1) * d.t];
        for hi in 0..d.h {
            axpy(w[o * d.h + hi], &x[(gi * d.h + hi) * d.t..][..d.t], row);
        }
    }
}
simd::avx2_dispatch!(fn cm_fwd_sample<const U: usize>(x: &[f32], w: &[f32], out: &mut [f32], d: CmDims) => cm_fwd_sample_impl);

#[inline(always)]
fn cm_bwd_sample_impl<const U: usize>(x: &[f32], g: &[f32], w: &[f32], dw: &mut [f32], dx: &mut [f32], d: CmDims) {
    let per = d.o / d.g;
    for o in 0..d.o {
        let gi = o / per;
        let grow = &g[o * d.t..(o + 1) * d.t];
        for hi in 0..d.h {
            dw[o * d.h + hi] = dot(grow, &x[(gi * d.h + hi) * d.t..][..d.t]);
        }
    }
    if !dx.is_empty() {
        for gi in 0..d.g {
            for hi in 0..d.h {
                let row = &mut dx[(gi * d.h + hi) * d.t..][..d.t];
                for o in gi * per..(gi + 1) * per {
                    axpy(w[o * d.h + hi], &g[o * d.t..(o + 1) * d.t], row);
                }
            }
        }
    }
}
simd::avx2_dispatch!(fn cm_bwd_sample<const U: usize>(x: &[f32], g: &[f32], w: &[f32], dw: &mut [f32], dx: &mut [f32], d: CmDims) => cm_bwd_sample_impl);

impl ChannelMix {
    /// Applies the op (with its backward) to `x` (N, G, H, T) and `w` (O, H).
    pub fn apply(self, x: &Tensor, w: &Tensor) -> Result<Tensor> {
        x.contiguous()?.apply_op2(&w.contiguous()?, self)
    }
}

impl CustomOp2 for ChannelMix {
    fn name(&self) -> &'static str {
        "eegnet-channel-mix"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let d = cm_dims(l1.dims(), l2.dims())?;
        let x = cpu_slice(s1, l1, self.name())?;
        let w = cpu_slice(s2, l2, self.name())?;
        let (per_in, per_out) = (d.g * d.h * d.t, d.o * d.t);
        let mut out = vec![0f32; d.n * per_out];
        out.par_chunks_mut(per_out.max(1))
            .zip(x.par_chunks(per_in.max(1)))
            .for_each(|(o, xs)| cm_fwd_sample::<0>(xs, w, o, d));
        Ok((CpuStorage::F32(out), Shape::from_dims(&[d.n, d.o, 1, d.t])))
    }

    fn bwd(&self, x: &Tensor, w: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let d = cm_dims(x.dims(), w.dims())?;
        let (per_in, per_out, wn) = (d.g * d.h * d.t, d.o * d.t, d.o * d.h);
        let xn = if self.input_grad { per_in } else { 0 };
        let (dw, dx) = with_data(x, self.name(), |xd| {
            with_data(grad, self.name(), |gd| {
                with_data(w, self.name(), |wd| {
                    let mut parts = vec![0f32; d.n * wn];
                    let mut dx = vec![0f32; d.n * xn];
                    let dx_chunks: Vec<&mut [f32]> = if xn > 0 {
                        dx.chunks_mut(xn).collect()
                    } else {
                        (0..d.n).map(|_| <&mut [f32]>::default()).collect()
                    };
                    parts
                        .par_chunks_mut(wn.max(1))
                        .zip(dx_chunks)
                        .zip(xd.par_chunks(per_in.max(1)).zip(gd.par_chunks(per_out.max(1))))
                        .for_each(|((p, dxs), (xs, gs))| cm_bwd_sample::<0>(xs, gs, wd, p, dxs, d));
                    let mut dw = vec![0f32; wn];
                    for p in parts.chunks(wn.max(1)) {
                        for (a, &b) in dw.iter_mut().zip(p) {
                            *a += b;
                        }
                    }
                    Ok((dw, if xn > 0 { Some(dx) } else { None }))
                })
            })
        })?;
        let dw = tensor(dw, &[d.o, d.h])?;
        let dx = dx.map(|v| tensor(v, &[d.n, d.g, d.h, d.t])).transpose()?;
        Ok((dx, Some(dw)))
    }
}
