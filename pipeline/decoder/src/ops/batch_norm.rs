//! [`BatchNorm`]: Keras-equivalent batch normalisation, with its batch statistics [`BnStats`].

use super::{cpu_slice, tensor, with_data};
use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor, bail};
use rayon::prelude::*;
use std::sync::{Arc, Mutex};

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
