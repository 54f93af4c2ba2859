//! [`TemporalConv`]: EEGNet's temporal convolutions.

#[cfg(target_arch = "x86_64")]
use super::rows::avx;
use super::rows::{corr_row, corr_wgrad_row};
use super::{cpu_slice, tensor, with_data};
use candle_core::{CpuStorage, CustomOp2, Layout, Result, Shape, Tensor, bail};
use rayon::prelude::*;

/// Depthwise correlation along the last axis with 'same' output length and Keras' padding
/// (`pad_left = (K - 1) / 2`, the extra zero on the right for even K).
///
/// Inputs: `x` of shape (N, G, H, T) and `w` of shape (F, K) with F a multiple of G; output
/// (N, F, H, T) with `out[n, o, h, t] = sum_j w[o, j] * x[n, o / (F / G), h, t + j - pad_left]`
/// (zero outside). EEGNet's first layer is G = 1, F = F1, H = electrodes; the separable
/// conv's depthwise half is G = F = 16, H = 1.
#[derive(Debug, Clone, Copy)]
pub struct TemporalConv {
    /// Whether the backward computes the gradient of `x` (false for the first layer, whose
    /// input is data).
    pub input_grad: bool,
}

#[derive(Clone, Copy)]
struct TcDims {
    n: usize,
    g: usize,
    h: usize,
    t: usize,
    f: usize,
    k: usize,
}

impl TcDims {
    fn per_group(&self) -> usize {
        self.f / self.g
    }
    fn pad_left(&self) -> usize {
        (self.k - 1) / 2
    }
}

fn tc_dims(xs: &[usize], ws: &[usize]) -> Result<TcDims> {
    let (&[n, g, h, t], &[f, k]) = (xs, ws) else {
        bail!("temporal-conv: expected x (N, G, H, T) and w (F, K), got {xs:?} and {ws:?}")
    };
    if g == 0 || f % g != 0 || k == 0 {
        bail!("temporal-conv: F = {f} must be a positive multiple of G = {g}, K = {k} > 0");
    }
    Ok(TcDims { n, g, h, t, f, k })
}

#[inline(always)]
fn tc_fwd_sample_impl<const K: usize>(x: &[f32], w: &[f32], out: &mut [f32], d: TcDims) {
    let (t, k, pl) = (d.t, d.k, d.pad_left());
    let mut xpad = vec![0f32; t + k - 1];
    for gi in 0..d.g {
        for hi in 0..d.h {
            xpad[pl..pl + t].copy_from_slice(&x[(gi * d.h + hi) * t..][..t]);
            let (o0, o1) = (gi * d.per_group(), (gi + 1) * d.per_group());
            let mut o = o0;
            // Two filters at a time share the loads of the input row (same sums per output).
            #[cfg(target_arch = "x86_64")]
            if K > 0 && t >= 32 && simd::avx2() {
                while o + 2 <= o1 {
                    let (a, b) = out.split_at_mut((o + 1) * d.h * t);
                    let ra = &mut a[(o * d.h + hi) * t..][..t];
                    let rb = &mut b[hi * t..][..t];
                    // SAFETY: features checked; xpad is t + k - 1 long, rows t long, w rows k long.
                    unsafe { avx::corr_row2_any(&xpad, &w[o * k..(o + 1) * k], &w[(o + 1) * k..(o + 2) * k], ra, rb) };
                    o += 2;
                }
            }
            while o < o1 {
                corr_row::<K>(&xpad, &w[o * k..(o + 1) * k], &mut out[(o * d.h + hi) * t..][..t]);
                o += 1;
            }
        }
    }
}
simd::avx2_dispatch!(fn tc_fwd_sample<const K: usize>(x: &[f32], w: &[f32], out: &mut [f32], d: TcDims) => tc_fwd_sample_impl);

#[inline(always)]
fn tc_wgrad_sample_impl<const K: usize>(x: &[f32], g: &[f32], dw: &mut [f32], d: TcDims) {
    let (t, k, pl) = (d.t, d.k, d.pad_left());
    let mut xpad = vec![0f32; t + k - 1];
    for gi in 0..d.g {
        for hi in 0..d.h {
            xpad[pl..pl + t].copy_from_slice(&x[(gi * d.h + hi) * t..][..t]);
            let (o0, o1) = (gi * d.per_group(), (gi + 1) * d.per_group());
            let mut o = o0;
            // Two filters at a time share the loads of the input row (same sums per tap).
            #[cfg(target_arch = "x86_64")]
            if (K == 64 || K == 32) && simd::avx2() {
                while o + 2 <= o1 {
                    let (a, b) = dw.split_at_mut((o + 1) * k);
                    // SAFETY: features checked; xpad is t + K - 1 long, g rows t long, dw rows K long.
                    unsafe {
                        avx::wgrad_row2_any::<K>(
                            &g[(o * d.h + hi) * t..][..t],
                            &g[((o + 1) * d.h + hi) * t..][..t],
                            &xpad,
                            &mut a[o * k..(o + 1) * k],
                            &mut b[..k],
                        )
                    };
                    o += 2;
                }
            }
            while o < o1 {
                corr_wgrad_row::<K>(&g[(o * d.h + hi) * t..][..t], &xpad, &mut dw[o * k..(o + 1) * k]);
                o += 1;
            }
        }
    }
}
simd::avx2_dispatch!(fn tc_wgrad_sample<const K: usize>(x: &[f32], g: &[f32], dw: &mut [f32], d: TcDims) => tc_wgrad_sample_impl);

/// Input gradient: a correlation of the output gradient (padded by `K - 1 - pad_left` on the
/// left) with the flipped kernel, summed over the filters of the group.
#[inline(always)]
fn tc_xgrad_sample_impl<const K: usize>(g: &[f32], wflip: &[f32], dx: &mut [f32], d: TcDims) {
    let (t, k) = (d.t, d.k);
    let pl = k - 1 - d.pad_left();
    let mut gpad = vec![0f32; t + k - 1];
    for gi in 0..d.g {
        for hi in 0..d.h {
            let row = &mut dx[(gi * d.h + hi) * t..][..t];
            for o in gi * d.per_group()..(gi + 1) * d.per_group() {
                gpad[pl..pl + t].copy_from_slice(&g[(o * d.h + hi) * t..][..t]);
                corr_row::<K>(&gpad, &wflip[o * k..(o + 1) * k], row);
            }
        }
    }
}
simd::avx2_dispatch!(fn tc_xgrad_sample<const K: usize>(g: &[f32], wflip: &[f32], dx: &mut [f32], d: TcDims) => tc_xgrad_sample_impl);

/// Calls `$f::<K>` with `K` fixed for the kernel lengths EEGNet uses.
macro_rules! by_k {
    ($k:expr, $f:ident($($a:expr),*)) => {
        match $k {
            64 => $f::<64>($($a),*),
            16 => $f::<16>($($a),*),
            32 => $f::<32>($($a),*),
            _ => $f::<0>($($a),*),
        }
    };
}

impl TemporalConv {
    /// Applies the op (with its backward) to `x` (N, G, H, T) and `w` (F, K).
    pub fn apply(self, x: &Tensor, w: &Tensor) -> Result<Tensor> {
        x.contiguous()?.apply_op2(&w.contiguous()?, self)
    }

    fn forward_data(x: &[f32], w: &[f32], d: TcDims) -> Vec<f32> {
        let per_in = d.g * d.h * d.t;
        let per_out = d.f * d.h * d.t;
        let mut out = vec![0f32; d.n * per_out];
        out.par_chunks_mut(per_out.max(1)).zip(x.par_chunks(per_in.max(1))).for_each(|(o, xs)| {
            by_k!(d.k, tc_fwd_sample(xs, w, o, d));
        });
        out
    }
}

impl CustomOp2 for TemporalConv {
    fn name(&self) -> &'static str {
        "eegnet-temporal-conv"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let d = tc_dims(l1.dims(), l2.dims())?;
        let x = cpu_slice(s1, l1, self.name())?;
        let w = cpu_slice(s2, l2, self.name())?;
        let out = Self::forward_data(x, w, d);
        Ok((CpuStorage::F32(out), Shape::from_dims(&[d.n, d.f, d.h, d.t])))
    }

    fn bwd(&self, x: &Tensor, w: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let d = tc_dims(x.dims(), w.dims())?;
        let per_in = d.g * d.h * d.t;
        let per_out = d.f * d.h * d.t;
        let wk = d.f * d.k;
        let (dw, dx) = with_data(x, self.name(), |xd| {
            with_data(grad, self.name(), |gd| {
                // One weight-gradient partial per sample, added in sample order.
                let mut parts = vec![0f32; d.n * wk];
                parts
                    .par_chunks_mut(wk.max(1))
                    .zip(xd.par_chunks(per_in.max(1)).zip(gd.par_chunks(per_out.max(1))))
                    .for_each(|(p, (xs, gs))| by_k!(d.k, tc_wgrad_sample(xs, gs, p, d)));
                let mut dw = vec![0f32; wk];
                for p in parts.chunks(wk.max(1)) {
                    for (a, &b) in dw.iter_mut().zip(p) {
                        *a += b;
                    }
                }
                let dx = if self.input_grad {
                    let wflip = with_data(w, self.name(), |wd| {
                        Ok(wd.chunks(d.k).flat_map(|r| r.iter().rev().copied()).collect::<Vec<f32>>())
                    })?;
                    let mut dx = vec![0f32; d.n * per_in];
                    dx.par_chunks_mut(per_in.max(1))
                        .zip(gd.par_chunks(per_out.max(1)))
                        .for_each(|(o, gs)| by_k!(d.k, tc_xgrad_sample(gs, &wflip, o, d)));
                    Some(dx)
                } else {
                    None
                };
                Ok((dw, dx))
            })
        })?;
        let dw = tensor(dw, &[d.f, d.k])?;
        let dx = dx.map(|v| tensor(v, &[d.n, d.g, d.h, d.t])).transpose()?;
        Ok((dx, Some(dw)))
    }
}
