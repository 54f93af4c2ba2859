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

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Storage, Tensor, bail};
use rayon::prelude::*;
use std::sync::{Arc, Mutex};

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

// ----------------------------------------------------------------------------------------
// row kernels

/// `out[t] += sum_j w[j] * xpad[t + j]` for every `t < out.len()`, with `xpad` at least
/// `out.len() + w.len() - 1` long. Blocks of 32 outputs keep four independent vector
/// accumulators in registers (the FMA latency would otherwise bound the loop). `K` > 0 fixes
/// the kernel length at compile time; `K` = 0 takes it from `w`.
#[inline(always)]
fn corr_row<const K: usize>(xpad: &[f32], w: &[f32], out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        let k = if K > 0 { K } else { w.len() };
        if k > 0 && w.len() >= k && xpad.len() + 1 >= out.len() + k && simd::avx2() {
            // SAFETY: the features are present and the lengths were checked just above.
            unsafe { avx::corr_row(xpad, &w[..k], out) };
            return;
        }
    }
    corr_row_scalar::<K>(xpad, w, out)
}

#[inline(always)]
fn corr_row_scalar<const K: usize>(xpad: &[f32], w: &[f32], out: &mut [f32]) {
    let k = if K > 0 { K } else { w.len() };
    let w = &w[..k];
    let n = out.len();
    let xpad = &xpad[..n + k - 1];
    let mut t0 = 0;
    while t0 + 32 <= n {
        let mut acc = [0f32; 32];
        acc.copy_from_slice(&out[t0..t0 + 32]);
        let xs = &xpad[t0..t0 + 32 + k - 1];
        for (j, &wj) in w.iter().enumerate() {
            let xv: &[f32; 32] = xs[j..j + 32].try_into().unwrap();
            for l in 0..32 {
                acc[l] = wj.mul_add(xv[l], acc[l]);
            }
        }
        out[t0..t0 + 32].copy_from_slice(&acc);
        t0 += 32;
    }
    while t0 + 8 <= n {
        let mut acc = [0f32; 8];
        acc.copy_from_slice(&out[t0..t0 + 8]);
        let xs = &xpad[t0..t0 + 8 + k - 1];
        for (j, &wj) in w.iter().enumerate() {
            let xv: &[f32; 8] = xs[j..j + 8].try_into().unwrap();
            for l in 0..8 {
                acc[l] = wj.mul_add(xv[l], acc[l]);
            }
        }
        out[t0..t0 + 8].copy_from_slice(&acc);
        t0 += 8;
    }
    for t in t0..n {
        let mut a = out[t];
        for j in 0..k {
            a = w[j].mul_add(xpad[t + j], a);
        }
        out[t] = a;
    }
}

/// `dw[j] += sum_t g[t] * xpad[t + j]` (the weight gradient of [`corr_row`]), summed over `t`
/// in order. With `K` known the `K` accumulators live in registers.
#[inline(always)]
fn corr_wgrad_row<const K: usize>(g: &[f32], xpad: &[f32], dw: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if K > 0 && dw.len() >= K && xpad.len() + 1 >= g.len() + K && simd::avx2() {
            // SAFETY: the features are present and the lengths were checked just above.
            unsafe {
                match K {
                    64 => return avx::wgrad_row::<8>(g, xpad, &mut dw[..64]),
                    32 => return avx::wgrad_row::<4>(g, xpad, &mut dw[..32]),
                    16 => return avx::wgrad_row::<2>(g, xpad, &mut dw[..16]),
                    _ => {}
                }
            }
        }
    }
    corr_wgrad_row_scalar::<K>(g, xpad, dw)
}

#[inline(always)]
fn corr_wgrad_row_scalar<const K: usize>(g: &[f32], xpad: &[f32], dw: &mut [f32]) {
    if K > 0 {
        let xpad = &xpad[..g.len() + K - 1];
        let mut acc = [0f32; K];
        acc.copy_from_slice(&dw[..K]);
        for (t, &gt) in g.iter().enumerate() {
            let xs: &[f32; K] = xpad[t..t + K].try_into().unwrap();
            for j in 0..K {
                acc[j] = gt.mul_add(xs[j], acc[j]);
            }
        }
        dw[..K].copy_from_slice(&acc);
    } else {
        let k = dw.len();
        for (t, &gt) in g.iter().enumerate() {
            let xs = &xpad[t..t + k];
            for j in 0..k {
                dw[j] = gt.mul_add(xs[j], dw[j]);
            }
        }
    }
}

/// AVX2 + FMA versions of the row kernels. Each vector lane does exactly the fused
/// multiply-adds of the scalar code in the same order, so the results are bit-identical to it.
#[cfg(target_arch = "x86_64")]
mod avx {
    use std::arch::x86_64::*;

    /// See `corr_row`. Caller: `xpad.len() >= out.len() + w.len() - 1`, `w` non-empty.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn corr_row(xpad: &[f32], w: &[f32], out: &mut [f32]) {
        let (k, n) = (w.len(), out.len());
        let (xp, wp, op) = (xpad.as_ptr(), w.as_ptr(), out.as_mut_ptr());
        let mut t0 = 0;
        unsafe {
            while t0 + 32 <= n {
                let mut a0 = _mm256_loadu_ps(op.add(t0));
                let mut a1 = _mm256_loadu_ps(op.add(t0 + 8));
                let mut a2 = _mm256_loadu_ps(op.add(t0 + 16));
                let mut a3 = _mm256_loadu_ps(op.add(t0 + 24));
                for j in 0..k {
                    let wv = _mm256_set1_ps(*wp.add(j));
                    let p = xp.add(t0 + j);
                    a0 = _mm256_fmadd_ps(wv, _mm256_loadu_ps(p), a0);
                    a1 = _mm256_fmadd_ps(wv, _mm256_loadu_ps(p.add(8)), a1);
                    a2 = _mm256_fmadd_ps(wv, _mm256_loadu_ps(p.add(16)), a2);
                    a3 = _mm256_fmadd_ps(wv, _mm256_loadu_ps(p.add(24)), a3);
                }
                _mm256_storeu_ps(op.add(t0), a0);
                _mm256_storeu_ps(op.add(t0 + 8), a1);
                _mm256_storeu_ps(op.add(t0 + 16), a2);
                _mm256_storeu_ps(op.add(t0 + 24), a3);
                t0 += 32;
            }
            while t0 + 8 <= n {
                let mut a0 = _mm256_loadu_ps(op.add(t0));
                for j in 0..k {
                    a0 = _mm256_fmadd_ps(_mm256_set1_ps(*wp.add(j)), _mm256_loadu_ps(xp.add(t0 + j)), a0);
                }
                _mm256_storeu_ps(op.add(t0), a0);
                t0 += 8;
            }
            for t in t0..n {
                let mut a = *op.add(t);
                for j in 0..k {
                    a = (*wp.add(j)).mul_add(*xp.add(t + j), a);
                }
                *op.add(t) = a;
            }
        }
    }

    /// Two filters over one input row: like two calls of `corr_row`, sharing the loads.
    /// Caller: `wa.len() == wb.len() >= 1`, `xpad.len() >= out.len() + wa.len() - 1`, outputs
    /// of equal length.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn corr_row2(xpad: &[f32], wa: &[f32], wb: &[f32], oa: &mut [f32], ob: &mut [f32]) {
        let (k, n) = (wa.len().min(wb.len()), oa.len().min(ob.len()));
        let (xp, pa, pb) = (xpad.as_ptr(), oa.as_mut_ptr(), ob.as_mut_ptr());
        let mut t0 = 0;
        unsafe {
            while t0 + 32 <= n {
                let mut a0 = _mm256_loadu_ps(pa.add(t0));
                let mut a1 = _mm256_loadu_ps(pa.add(t0 + 8));
                let mut a2 = _mm256_loadu_ps(pa.add(t0 + 16));
                let mut a3 = _mm256_loadu_ps(pa.add(t0 + 24));
                let mut b0 = _mm256_loadu_ps(pb.add(t0));
                let mut b1 = _mm256_loadu_ps(pb.add(t0 + 8));
                let mut b2 = _mm256_loadu_ps(pb.add(t0 + 16));
                let mut b3 = _mm256_loadu_ps(pb.add(t0 + 24));
                for j in 0..k {
                    let wva = _mm256_set1_ps(*wa.get_unchecked(j));
                    let wvb = _mm256_set1_ps(*wb.get_unchecked(j));
                    let p = xp.add(t0 + j);
                    let (x0, x1, x2, x3) = (
                        _mm256_loadu_ps(p),
                        _mm256_loadu_ps(p.add(8)),
                        _mm256_loadu_ps(p.add(16)),
                        _mm256_loadu_ps(p.add(24)),
                    );
                    a0 = _mm256_fmadd_ps(wva, x0, a0);
                    a1 = _mm256_fmadd_ps(wva, x1, a1);
                    a2 = _mm256_fmadd_ps(wva, x2, a2);
                    a3 = _mm256_fmadd_ps(wva, x3, a3);
                    b0 = _mm256_fmadd_ps(wvb, x0, b0);
                    b1 = _mm256_fmadd_ps(wvb, x1, b1);
                    b2 = _mm256_fmadd_ps(wvb, x2, b2);
                    b3 = _mm256_fmadd_ps(wvb, x3, b3);
                }
                _mm256_storeu_ps(pa.add(t0), a0);
                _mm256_storeu_ps(pa.add(t0 + 8), a1);
                _mm256_storeu_ps(pa.add(t0 + 16), a2);
                _mm256_storeu_ps(pa.add(t0 + 24), a3);
                _mm256_storeu_ps(pb.add(t0), b0);
                _mm256_storeu_ps(pb.add(t0 + 8), b1);
                _mm256_storeu_ps(pb.add(t0 + 16), b2);
                _mm256_storeu_ps(pb.add(t0 + 24), b3);
                t0 += 32;
            }
        }
        if t0 < n {
            // The tail (t not a multiple of 32) the single-filter way, same sums.
            let w_len = k;
            unsafe {
                corr_row(&xpad[t0..], &wa[..w_len], &mut oa[t0..n]);
                corr_row(&xpad[t0..], &wb[..w_len], &mut ob[t0..n]);
            }
        }
    }

    /// Weight gradients of two filters over one input row, K a multiple of 32: taps in
    /// groups of 32 (4 x 2 vector accumulators), each tap summed over `t` in order as in
    /// `wgrad_row`. Caller: `xpad.len() >= ga.len() + K - 1`, `gb.len() == ga.len()`, `dwa`
    /// and `dwb` K long.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn wgrad_row2<const K: usize>(ga: &[f32], gb: &[f32], xpad: &[f32], dwa: &mut [f32], dwb: &mut [f32]) {
        let n = ga.len().min(gb.len());
        let (xp, pa, pb) = (xpad.as_ptr(), dwa.as_mut_ptr(), dwb.as_mut_ptr());
        unsafe {
            for h0 in (0..K).step_by(32) {
                let mut a = [_mm256_setzero_ps(); 4];
                let mut b = [_mm256_setzero_ps(); 4];
                for q in 0..4 {
                    a[q] = _mm256_loadu_ps(pa.add(h0 + 8 * q));
                    b[q] = _mm256_loadu_ps(pb.add(h0 + 8 * q));
                }
                for t in 0..n {
                    let gva = _mm256_set1_ps(*ga.get_unchecked(t));
                    let gvb = _mm256_set1_ps(*gb.get_unchecked(t));
                    let p = xp.add(t + h0);
                    for q in 0..4 {
                        let x = _mm256_loadu_ps(p.add(8 * q));
                        a[q] = _mm256_fmadd_ps(gva, x, a[q]);
                        b[q] = _mm256_fmadd_ps(gvb, x, b[q]);
                    }
                }
                for q in 0..4 {
                    _mm256_storeu_ps(pa.add(h0 + 8 * q), a[q]);
                    _mm256_storeu_ps(pb.add(h0 + 8 * q), b[q]);
                }
            }
        }
    }

    /// `corr_row2` with 512-bit vectors where the CPU has them and the row is long enough.
    /// Caller: as `corr_row2`, with AVX2 + FMA present.
    pub unsafe fn corr_row2_any(xpad: &[f32], wa: &[f32], wb: &[f32], oa: &mut [f32], ob: &mut [f32]) {
        unsafe {
            if oa.len() >= 64 && simd::avx512() {
                corr_row2_512(xpad, wa, wb, oa, ob)
            } else {
                corr_row2(xpad, wa, wb, oa, ob)
            }
        }
    }

    /// `wgrad_row2` with 512-bit vectors where the CPU has them and K is a multiple of 64.
    pub unsafe fn wgrad_row2_any<const K: usize>(
        ga: &[f32],
        gb: &[f32],
        xpad: &[f32],
        dwa: &mut [f32],
        dwb: &mut [f32],
    ) {
        unsafe {
            if K.is_multiple_of(64) && simd::avx512() {
                wgrad_row2_512::<K>(ga, gb, xpad, dwa, dwb)
            } else {
                wgrad_row2::<K>(ga, gb, xpad, dwa, dwb)
            }
        }
    }

    /// `corr_row2` with 512-bit vectors (64 outputs per block); the tail the 256-bit way.
    /// Same fused multiply-adds per output in the same order, so the same bits.
    #[target_feature(enable = "avx512f,avx2,fma")]
    pub unsafe fn corr_row2_512(xpad: &[f32], wa: &[f32], wb: &[f32], oa: &mut [f32], ob: &mut [f32]) {
        let (k, n) = (wa.len().min(wb.len()), oa.len().min(ob.len()));
        let (xp, pa, pb) = (xpad.as_ptr(), oa.as_mut_ptr(), ob.as_mut_ptr());
        let mut t0 = 0;
        unsafe {
            while t0 + 64 <= n {
                let mut a = [_mm512_setzero_ps(); 4];
                let mut b = [_mm512_setzero_ps(); 4];
                for q in 0..4 {
                    a[q] = _mm512_loadu_ps(pa.add(t0 + 16 * q));
                    b[q] = _mm512_loadu_ps(pb.add(t0 + 16 * q));
                }
                for j in 0..k {
                    let wva = _mm512_set1_ps(*wa.get_unchecked(j));
                    let wvb = _mm512_set1_ps(*wb.get_unchecked(j));
                    let p = xp.add(t0 + j);
                    for q in 0..4 {
                        let x = _mm512_loadu_ps(p.add(16 * q));
                        a[q] = _mm512_fmadd_ps(wva, x, a[q]);
                        b[q] = _mm512_fmadd_ps(wvb, x, b[q]);
                    }
                }
                for q in 0..4 {
                    _mm512_storeu_ps(pa.add(t0 + 16 * q), a[q]);
                    _mm512_storeu_ps(pb.add(t0 + 16 * q), b[q]);
                }
                t0 += 64;
            }
        }
        if t0 < n {
            unsafe { corr_row2(&xpad[t0..], &wa[..k], &wb[..k], &mut oa[t0..n], &mut ob[t0..n]) };
        }
    }

    /// `wgrad_row2` with 512-bit vectors, K a multiple of 64 (taps in groups of 64).
    #[target_feature(enable = "avx512f,avx2,fma")]
    pub unsafe fn wgrad_row2_512<const K: usize>(
        ga: &[f32],
        gb: &[f32],
        xpad: &[f32],
        dwa: &mut [f32],
        dwb: &mut [f32],
    ) {
        let n = ga.len().min(gb.len());
        let (xp, pa, pb) = (xpad.as_ptr(), dwa.as_mut_ptr(), dwb.as_mut_ptr());
        unsafe {
            for h0 in (0..K).step_by(64) {
                let mut a = [_mm512_setzero_ps(); 4];
                let mut b = [_mm512_setzero_ps(); 4];
                for q in 0..4 {
                    a[q] = _mm512_loadu_ps(pa.add(h0 + 16 * q));
                    b[q] = _mm512_loadu_ps(pb.add(h0 + 16 * q));
                }
                for t in 0..n {
                    let gva = _mm512_set1_ps(*ga.get_unchecked(t));
                    let gvb = _mm512_set1_ps(*gb.get_unchecked(t));
                    let p = xp.add(t + h0);
                    for q in 0..4 {
                        let x = _mm512_loadu_ps(p.add(16 * q));
                        a[q] = _mm512_fmadd_ps(gva, x, a[q]);
                        b[q] = _mm512_fmadd_ps(gvb, x, b[q]);
                    }
                }
                for q in 0..4 {
                    _mm512_storeu_ps(pa.add(h0 + 16 * q), a[q]);
                    _mm512_storeu_ps(pb.add(h0 + 16 * q), b[q]);
                }
            }
        }
    }

    /// See `corr_wgrad_row`, for K = 8 * Q. Caller: `xpad.len() >= g.len() + 8 Q - 1`,
    /// `dw.len() == 8 Q`.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn wgrad_row<const Q: usize>(g: &[f32], xpad: &[f32], dw: &mut [f32]) {
        let (xp, dp) = (xpad.as_ptr(), dw.as_mut_ptr());
        unsafe {
            let mut acc = [_mm256_setzero_ps(); Q];
            for (q, a) in acc.iter_mut().enumerate() {
                *a = _mm256_loadu_ps(dp.add(8 * q));
            }
            for (t, &gt) in g.iter().enumerate() {
                let gv = _mm256_set1_ps(gt);
                let p = xp.add(t);
                for (q, a) in acc.iter_mut().enumerate() {
                    *a = _mm256_fmadd_ps(gv, _mm256_loadu_ps(p.add(8 * q)), *a);
                }
            }
            for (q, a) in acc.iter().enumerate() {
                _mm256_storeu_ps(dp.add(8 * q), *a);
            }
        }
    }
}

/// `y[t] += a * x[t]`.
#[inline(always)]
fn axpy(a: f32, x: &[f32], y: &mut [f32]) {
    for (yv, &xv) in y.iter_mut().zip(x) {
        *yv = a.mul_add(xv, *yv);
    }
}

/// `sum_t a[t] * b[t]` with eight lane accumulators (fixed order: lanes, then the lanes added
/// left to right, then the tail).
#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0f32; 8];
    let chunks = n / 8;
    for i in 0..chunks {
        let av: &[f32; 8] = a[i * 8..i * 8 + 8].try_into().unwrap();
        let bv: &[f32; 8] = b[i * 8..i * 8 + 8].try_into().unwrap();
        for l in 0..8 {
            acc[l] = av[l].mul_add(bv[l], acc[l]);
        }
    }
    let mut s = ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]));
    for i in chunks * 8..n {
        s = a[i].mul_add(b[i], s);
    }
    s
}

// ----------------------------------------------------------------------------------------
// TemporalConv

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

// ----------------------------------------------------------------------------------------
// ChannelMix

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

// ----------------------------------------------------------------------------------------
// BatchNorm

/// Batch statistics of one training forward, per channel: saved for the backward and for
/// the running averages.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BnStats {
    pub mean: Vec<f64>,
    /// Biased variance (divided by the count), as Keras uses for both normalising and the
    /// moving average.
    pub var: Vec<f64>,
    pub inv_std: Vec<f64>,
}

/// Keras' BatchNormalization over axis 1 of (N, F, H, W) inputs: `y = gamma * (x - mean) /
/// sqrt(var + eps) + beta` with the batch's statistics in training and the running ones in
/// inference. Inputs: `x`, `gamma` (F), `beta` (F).
#[derive(Debug, Clone)]
pub struct BatchNorm {
    pub eps: f64,
    /// `None`: training (batch statistics, saved in `saved`); `Some((mean, var))`: inference
    /// with these running statistics (no backward).
    pub running: Option<(Vec<f32>, Vec<f32>)>,
    pub saved: Arc<Mutex<BnStats>>,
}

/// Sum of a slice in f64 with eight lanes (fixed order: lanes, then the lanes pairwise,
/// then the tail).
#[inline(always)]
fn sum_f64(x: &[f32]) -> f64 {
    let mut acc = [0f64; 8];
    let chunks = x.len() / 8;
    for i in 0..chunks {
        let v: &[f32; 8] = x[i * 8..i * 8 + 8].try_into().unwrap();
        for l in 0..8 {
            acc[l] += v[l] as f64;
        }
    }
    let mut s = ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]));
    for &v in &x[chunks * 8..] {
        s += v as f64;
    }
    s
}

/// `sum (x - m)^2` in f64, lanes as [`sum_f64`].
#[inline(always)]
fn sum_sq_dev(x: &[f32], m: f64) -> f64 {
    let mut acc = [0f64; 8];
    let chunks = x.len() / 8;
    for i in 0..chunks {
        let v: &[f32; 8] = x[i * 8..i * 8 + 8].try_into().unwrap();
        for l in 0..8 {
            let d = v[l] as f64 - m;
            acc[l] = d.mul_add(d, acc[l]);
        }
    }
    let mut s = ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]));
    for &v in &x[chunks * 8..] {
        let d = v as f64 - m;
        s = d.mul_add(d, s);
    }
    s
}

/// `(sum g, sum g (x - m))` in f64, lanes as [`sum_f64`].
#[inline(always)]
fn sum_g_gx(g: &[f32], x: &[f32], m: f64) -> (f64, f64) {
    let n = g.len().min(x.len());
    let (mut a1, mut a2) = ([0f64; 8], [0f64; 8]);
    let chunks = n / 8;
    for i in 0..chunks {
        let gv: &[f32; 8] = g[i * 8..i * 8 + 8].try_into().unwrap();
        let xv: &[f32; 8] = x[i * 8..i * 8 + 8].try_into().unwrap();
        for l in 0..8 {
            a1[l] += gv[l] as f64;
            a2[l] = (gv[l] as f64).mul_add(xv[l] as f64 - m, a2[l]);
        }
    }
    let red = |a: [f64; 8]| ((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7]));
    let (mut s1, mut s2) = (red(a1), red(a2));
    for i in chunks * 8..n {
        s1 += g[i] as f64;
        s2 = (g[i] as f64).mul_add(x[i] as f64 - m, s2);
    }
    (s1, s2)
}

/// Mean and biased variance of channel `c` over all samples (two passes, samples in order).
#[inline(always)]
fn channel_moments_impl<const U: usize>(x: &[f32], n: usize, per: usize, c: usize, hw: usize, out: &mut [f64; 2]) {
    let count = (n * hw).max(1) as f64;
    let mut s = 0f64;
    for i in 0..n {
        s += sum_f64(&x[i * per + c * hw..][..hw]);
    }
    let mean = s / count;
    let mut q = 0f64;
    for i in 0..n {
        q += sum_sq_dev(&x[i * per + c * hw..][..hw], mean);
    }
    *out = [mean, q / count];
}
simd::avx2_dispatch!(fn channel_moments<const U: usize>(x: &[f32], n: usize, per: usize, c: usize, hw: usize, out: &mut [f64; 2]) => channel_moments_impl);

/// Backward sums of channel `c`: `(sum g, sum g (x - mean))`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn channel_bwd_sums_impl<const U: usize>(
    x: &[f32],
    g: &[f32],
    n: usize,
    per: usize,
    c: usize,
    hw: usize,
    mean: f64,
    out: &mut [f64; 2],
) {
    let (mut s1, mut s2) = (0f64, 0f64);
    for i in 0..n {
        let (a, b) = sum_g_gx(&g[i * per + c * hw..][..hw], &x[i * per + c * hw..][..hw], mean);
        s1 += a;
        s2 += b;
    }
    *out = [s1, s2];
}
simd::avx2_dispatch!(fn channel_bwd_sums<const U: usize>(x: &[f32], g: &[f32], n: usize, per: usize, c: usize, hw: usize, mean: f64, out: &mut [f64; 2]) => channel_bwd_sums_impl);

/// One sample: `y = a_c x + b_c` per channel.
#[inline(always)]
fn affine_sample_impl<const U: usize>(xs: &[f32], ys: &mut [f32], a: &[f32], b: &[f32], hw: usize) {
    for c in 0..a.len().min(b.len()) {
        let (ac, bc) = (a[c], b[c]);
        for (yv, &xv) in ys[c * hw..(c + 1) * hw].iter_mut().zip(&xs[c * hw..(c + 1) * hw]) {
            *yv = ac.mul_add(xv, bc);
        }
    }
}
simd::avx2_dispatch!(fn affine_sample<const U: usize>(xs: &[f32], ys: &mut [f32], a: &[f32], b: &[f32], hw: usize) => affine_sample_impl);

/// One sample of the input gradient: `dx = ga_c g + (c1_c x + c0_c)`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn bn_dx_sample_impl<const U: usize>(
    xs: &[f32],
    gs: &[f32],
    o: &mut [f32],
    ga: &[f32],
    c1: &[f32],
    c0: &[f32],
    hw: usize,
) {
    for c in 0..ga.len() {
        let r = c * hw..(c + 1) * hw;
        let (a, k1, k0) = (ga[c], c1[c], c0[c]);
        for ((ov, &xv), &gv) in o[r.clone()].iter_mut().zip(&xs[r.clone()]).zip(&gs[r]) {
            *ov = a.mul_add(gv, k1.mul_add(xv, k0));
        }
    }
}
simd::avx2_dispatch!(fn bn_dx_sample<const U: usize>(xs: &[f32], gs: &[f32], o: &mut [f32], ga: &[f32], c1: &[f32], c0: &[f32], hw: usize) => bn_dx_sample_impl);

/// `y = a * x + b` per channel block.
fn affine_per_channel(x: &[f32], a: &[f32], b: &[f32], f: usize, hw: usize) -> Vec<f32> {
    let mut y = vec![0f32; x.len()];
    y.par_chunks_mut((f * hw).max(1))
        .zip(x.par_chunks((f * hw).max(1)))
        .for_each(|(ys, xs)| affine_sample::<0>(xs, ys, a, b, hw));
    y
}

fn bn_dims(xs: &[usize], gs: &[usize], bs: &[usize]) -> Result<(usize, usize, usize)> {
    let &[n, f, h, w] = xs else { bail!("batch-norm: expected (N, F, H, W), got {xs:?}") };
    if gs != [f] || bs != [f] {
        bail!("batch-norm: gamma {gs:?} / beta {bs:?} must be [{f}]");
    }
    Ok((n, f, h * w))
}

impl BatchNorm {
    /// A training-mode op; its batch statistics land in the returned handle.
    pub fn train(eps: f64) -> (BatchNorm, Arc<Mutex<BnStats>>) {
        let saved = Arc::new(Mutex::new(BnStats::default()));
        (BatchNorm { eps, running: None, saved: saved.clone() }, saved)
    }

    /// An inference-mode op with running statistics.
    pub fn eval(eps: f64, mean: Vec<f32>, var: Vec<f32>) -> BatchNorm {
        BatchNorm { eps, running: Some((mean, var)), saved: Arc::new(Mutex::new(BnStats::default())) }
    }

    pub fn apply(self, x: &Tensor, gamma: &Tensor, beta: &Tensor) -> Result<Tensor> {
        x.contiguous()?.apply_op3(&gamma.contiguous()?, &beta.contiguous()?, self)
    }
}

/// Per-channel statistics: one pass for the mean, one for the centred squares (two-pass is
/// exact enough in f64 and independent of the data's offset).
fn channel_stats(x: &[f32], n: usize, f: usize, hw: usize, eps: f64) -> BnStats {
    let per = f * hw;
    let cols: Vec<(f64, f64)> = (0..f)
        .into_par_iter()
        .map(|c| {
            let mut m = [0f64; 2];
            channel_moments::<0>(x, n, per, c, hw, &mut m);
            (m[0], m[1])
        })
        .collect();
    BnStats {
        mean: cols.iter().map(|c| c.0).collect(),
        var: cols.iter().map(|c| c.1).collect(),
        inv_std: cols.iter().map(|c| 1.0 / (c.1 + eps).sqrt()).collect(),
    }
}

impl CustomOp3 for BatchNorm {
    fn name(&self) -> &'static str {
        "eegnet-batch-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (n, f, hw) = bn_dims(l1.dims(), l2.dims(), l3.dims())?;
        let x = cpu_slice(s1, l1, self.name())?;
        let gamma = cpu_slice(s2, l2, self.name())?;
        let beta = cpu_slice(s3, l3, self.name())?;
        let (mean, inv_std): (Vec<f64>, Vec<f64>) = match &self.running {
            Some((m, v)) => {
                if m.len() != f || v.len() != f {
                    bail!("batch-norm: running statistics must have {f} channels");
                }
                (m.iter().map(|&v| v as f64).collect(), v.iter().map(|&v| 1.0 / (v as f64 + self.eps).sqrt()).collect())
            }
            None => {
                let st = channel_stats(x, n, f, hw, self.eps);
                let out = (st.mean.clone(), st.inv_std.clone());
                *self.saved.lock().map_err(|_| candle_core::Error::Msg("batch-norm: poisoned state".into()))? = st;
                out
            }
        };
        let a: Vec<f32> = (0..f).map(|c| (gamma[c] as f64 * inv_std[c]) as f32).collect();
        let b: Vec<f32> = (0..f).map(|c| (beta[c] as f64 - mean[c] * gamma[c] as f64 * inv_std[c]) as f32).collect();
        let y = affine_per_channel(x, &a, &b, f, hw);
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        gamma: &Tensor,
        _beta: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        if self.running.is_some() {
            bail!("batch-norm: no backward in inference mode");
        }
        let (n, f, hw) = bn_dims(x.dims(), gamma.dims(), gamma.dims())?;
        let st = self.saved.lock().map_err(|_| candle_core::Error::Msg("batch-norm: poisoned state".into()))?.clone();
        if st.mean.len() != f {
            bail!("batch-norm: backward without a training forward");
        }
        let per = f * hw;
        let count = (n * hw).max(1) as f64;
        let g_host = with_data(gamma, self.name(), |g| Ok(g.to_vec()))?;
        let (dx, dgamma, dbeta) = with_data(x, self.name(), |xd| {
            with_data(grad, self.name(), |gd| {
                // Per channel: sum g and sum g * (x - mean), over samples in order.
                let sums: Vec<(f64, f64)> = (0..f)
                    .into_par_iter()
                    .map(|c| {
                        let mut m = [0f64; 2];
                        channel_bwd_sums::<0>(xd, gd, n, per, c, hw, st.mean[c], &mut m);
                        (m[0], m[1])
                    })
                    .collect();
                let dbeta: Vec<f32> = sums.iter().map(|s| s.0 as f32).collect();
                let dgamma: Vec<f32> = (0..f).map(|c| (sums[c].1 * st.inv_std[c]) as f32).collect();
                // dx = a * (g - sum g / M - xhat * sum(g xhat) / M) = a * g + c1 * x + c0.
                let mut ga = vec![0f32; f];
                let mut c1 = vec![0f32; f];
                let mut c0 = vec![0f32; f];
                for c in 0..f {
                    let a = g_host[c] as f64 * st.inv_std[c];
                    let k1 = -a * st.inv_std[c] * st.inv_std[c] * sums[c].1 / count;
                    ga[c] = a as f32;
                    c1[c] = k1 as f32;
                    c0[c] = (-a * sums[c].0 / count - k1 * st.mean[c]) as f32;
                }
                let mut dx = vec![0f32; xd.len()];
                dx.par_chunks_mut(per.max(1))
                    .zip(xd.par_chunks(per.max(1)).zip(gd.par_chunks(per.max(1))))
                    .for_each(|(o, (xs, gs))| bn_dx_sample::<0>(xs, gs, o, &ga, &c1, &c0, hw));
                Ok((dx, dgamma, dbeta))
            })
        })?;
        Ok((Some(tensor(dx, x.dims())?), Some(tensor(dgamma, &[f])?), Some(tensor(dbeta, &[f])?)))
    }
}
