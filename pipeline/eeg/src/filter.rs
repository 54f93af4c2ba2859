//! Zero-phase FIR filtering exactly as MNE-Python 1.13's `raw.filter(l_freq, h_freq)` with its
//! defaults (`method='fir'`, `fir_design='firwin'`, `fir_window='hamming'`, `phase='zero'`,
//! `filter_length='auto'`, transition bands 'auto', `pad='reflect_limited'`).
//!
//! Design (MNE `_triage_filter_params`, `_firwin_design`): the kernel is built from the
//! gain breakpoints walking down from Nyquist; at every gain step a `firwin` low-pass of the
//! length that step's own transition band needs (`round(3.3 / (trans / fs))`, odd) is added
//! (step up) or subtracted (step down), centred in the full length
//! `ceil(3.3 / min(trans) * fs)`, odd. Application (MNE `_overlap_add_filter`): reflect-limited
//! padding of `N - 1` samples per side, linear convolution (FFT overlap-add here, so 25 min of
//! data filter in milliseconds), cropped so the symmetric kernel introduces no delay.

use crate::EegError;
use realfft::num_complex::Complex;
use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};
use std::sync::Arc;

/// MNE's `_length_factors['hamming']`: filter length in units of 1 / transition bandwidth.
const HAMMING_LENGTH_FACTOR: f64 = 3.3;

/// The process-wide FFT planner: plans (and their twiddle tables) are made once per length
/// and shared by every recording and thread. A plan depends only on the length, so sharing
/// changes no result.
pub(crate) fn plan_fft(len: usize) -> (Arc<dyn RealToComplex<f64>>, Arc<dyn ComplexToReal<f64>>) {
    static PLANNER: std::sync::OnceLock<std::sync::Mutex<RealFftPlanner<f64>>> = std::sync::OnceLock::new();
    let mut p =
        PLANNER.get_or_init(|| std::sync::Mutex::new(RealFftPlanner::new())).lock().unwrap_or_else(|e| e.into_inner());
    (p.plan_fft_forward(len), p.plan_fft_inverse(len))
}

/// A designed FIR filter plus its planned FFTs, reusable across channels.
pub struct FirFilter {
    pub kernel: Vec<f64>,
    n_fft: usize,
    kernel_fft: Vec<Complex<f64>>,
    r2c: Arc<dyn RealToComplex<f64>>,
    c2r: Arc<dyn ComplexToReal<f64>>,
}

/// MNE's automatic transition bandwidths: `l_trans = min(max(0.25 l, 2), l)`,
/// `h_trans = min(max(0.25 h, 2), fs/2 - h)`.
pub fn auto_transitions(sfreq: f64, l_freq: Option<f64>, h_freq: Option<f64>) -> (Option<f64>, Option<f64>) {
    let l = l_freq.map(|l| (0.25 * l).max(2.0).min(l));
    let h = h_freq.map(|h| (0.25 * h).max(2.0).min(sfreq / 2.0 - h));
    (l, h)
}

/// Designs MNE's default FIR band-pass (both edges), high-pass (`h_freq` None) or low-pass
/// (`l_freq` None) for data sampled at `sfreq`.
pub fn design_mne_fir(sfreq: f64, l_freq: Option<f64>, h_freq: Option<f64>) -> Result<Vec<f64>, EegError> {
    let nyq = sfreq / 2.0;
    let bad = |m: String| Err(EegError::Params(m));
    if let (Some(l), Some(h)) = (l_freq, h_freq)
        && l >= h
    {
        return bad(format!("l_freq {l} must be below h_freq {h}"));
    }
    if l_freq.is_some_and(|l| !(l > 0.0 && l < nyq)) || h_freq.is_some_and(|h| !(h > 0.0 && h < nyq)) {
        return bad(format!("filter edges {l_freq:?} / {h_freq:?} must lie in (0, {nyq}) Hz"));
    }
    let (l_trans, h_trans) = auto_transitions(sfreq, l_freq, h_freq);
    // Gain breakpoints (Hz) as MNE's create_filter lays them out.
    let mut freq = Vec::new();
    let mut gain = Vec::new();
    match (l_freq, l_trans) {
        (Some(l), Some(lt)) => {
            let l_stop = l - lt;
            if l_stop != 0.0 {
                freq.push(0.0);
                gain.push(0.0);
            }
            freq.extend([l_stop, l]);
            gain.extend([0.0, 1.0]);
        }
        _ => {
            freq.push(0.0);
            gain.push(1.0);
        }
    }
    match (h_freq, h_trans) {
        (Some(h), Some(ht)) => {
            let h_stop = h + ht;
            freq.extend([h, h_stop]);
            gain.extend([1.0, 0.0]);
            if h_stop != nyq {
                freq.push(nyq);
                gain.push(0.0);
            }
        }
        _ => {
            freq.push(nyq);
            gain.push(1.0);
        }
    }
    let min_trans = l_trans.unwrap_or(f64::INFINITY).min(h_trans.unwrap_or(f64::INFINITY));
    // MNE formats the length as seconds ("3.3s") and converts with ceil; then makes it odd.
    let mut n = ((HAMMING_LENGTH_FACTOR / min_trans) * sfreq).ceil().max(1.0) as usize;
    n += (n - 1) % 2;
    let norm: Vec<f64> = freq.iter().map(|f| f / nyq).collect();
    firwin_design(n, &norm, &gain)
}

/// MNE `_firwin_design`: `freq` normalised to Nyquist = 1, gains 0 or 1, `n` odd.
fn firwin_design(n: usize, freq: &[f64], gain: &[f64]) -> Result<Vec<f64>, EegError> {
    let mut h = vec![0.0; n];
    let (Some(&last_f), Some(&last_g)) = (freq.last(), gain.last()) else {
        return Err(EegError::Params("empty filter specification".into()));
    };
    if last_g == 1.0 {
        h[n / 2] = 1.0;
    }
    let (mut prev_f, mut prev_g) = (last_f, last_g);
    for (&f, &g) in freq.iter().rev().zip(gain.iter().rev()).skip(1) {
        if g != prev_g {
            let transition = (prev_f - f) / 2.0;
            let mut this_n = (HAMMING_LENGTH_FACTOR / transition).round_ties_even() as usize;
            this_n += 1 - this_n % 2;
            if this_n > n {
                return Err(EegError::Params(format!(
                    "transition band needs {this_n} taps, more than the filter's {n}"
                )));
            }
            let lp = firwin_lowpass(this_n, (prev_f + f) / 2.0);
            let offset = (n - this_n) / 2;
            for (dst, src) in h[offset..offset + this_n].iter_mut().zip(&lp) {
                if g == 0.0 { *dst -= src } else { *dst += src }
            }
        }
        prev_f = f;
        prev_g = g;
    }
    Ok(h)
}

/// `scipy.signal.firwin(numtaps, cutoff, window='hamming', pass_zero=True, fs=2)`: windowed sinc,
/// scaled to unit gain at DC. `cutoff` is relative to Nyquist.
pub fn firwin_lowpass(numtaps: usize, cutoff: f64) -> Vec<f64> {
    let alpha = 0.5 * (numtaps as f64 - 1.0);
    let win = hamming(numtaps);
    let mut h: Vec<f64> = (0..numtaps)
        .map(|i| {
            let m = i as f64 - alpha;
            cutoff * sinc(cutoff * m) * win[i]
        })
        .collect();
    let s: f64 = h.iter().sum();
    h.iter_mut().for_each(|x| *x /= s);
    h
}

fn sinc(x: f64) -> f64 {
    if x == 0.0 {
        1.0
    } else {
        let px = std::f64::consts::PI * x;
        px.sin() / px
    }
}

/// Symmetric Hamming window as scipy computes it (`0.54 + 0.46 cos(linspace(-pi, pi, M))`).
fn hamming(m: usize) -> Vec<f64> {
    if m == 1 {
        return vec![1.0];
    }
    let pi = std::f64::consts::PI;
    let step = 2.0 * pi / (m as f64 - 1.0);
    (0..m)
        .map(|i| {
            let fac = if i == m - 1 { pi } else { -pi + i as f64 * step };
            0.54 + 0.46 * fac.cos()
        })
        .collect()
}

/// MNE `_smart_pad(x, (left, right), 'reflect_limited')`: odd reflection about the end
/// samples (`2 x[0] - x[left..1]`), zeros where the signal is shorter than the pad.
pub fn reflect_limited_pad(x: &[f64], left: usize, right: usize) -> Vec<f64> {
    let mut out = Vec::new();
    reflect_limited_pad_into(x, left, right, &mut out);
    out
}

/// [`reflect_limited_pad`] into a reused buffer, from any sample type that widens to f64
/// exactly (the f32 rows of a recording).
pub fn reflect_limited_pad_into<T: Copy + Into<f64>>(x: &[T], left: usize, right: usize, out: &mut Vec<f64>) {
    let n = x.len();
    out.clear();
    out.reserve(n + left + right);
    let (Some(&first), Some(&last)) = (x.first(), x.last()) else {
        out.resize(left + right, 0.0);
        return;
    };
    let (first, last): (f64, f64) = (first.into(), last.into());
    out.resize((left + 1).saturating_sub(n), 0.0);
    for j in (1..=left.min(n - 1)).rev() {
        out.push(2.0 * first - x[j].into());
    }
    out.extend(x.iter().map(|&v| v.into()));
    for j in 1..=right.min(n - 1) {
        out.push(2.0 * last - x[n - 1 - j].into());
    }
    out.resize(out.len() + (right + 1).saturating_sub(n), 0.0);
}

/// [`reflect_limited_pad`] in place: `buf[left..buf.len() - right]` holds the signal, and the
/// `left` and `right` samples around it are overwritten with its padding.
pub fn reflect_limited_pad_in_place(buf: &mut [f64], left: usize, right: usize) {
    let n = buf.len() - left - right;
    if n == 0 {
        buf.fill(0.0);
        return;
    }
    let (first, last) = (buf[left], buf[left + n - 1]);
    let l = left.min(n - 1);
    for j in 1..=l {
        buf[left - j] = 2.0 * first - buf[left + j];
    }
    buf[..left - l].fill(0.0);
    let r = right.min(n - 1);
    let end = left + n - 1;
    for j in 1..=r {
        buf[end + j] = 2.0 * last - buf[end - j];
    }
    buf[end + 1 + r..].fill(0.0);
}

/// Per-thread work buffers of [`FirFilter::apply_into`] (reused across channels, so filtering
/// a recording allocates nothing per channel).
pub struct FirScratch {
    padded: Vec<f64>,
    time: Vec<f64>,
    spec: Vec<Complex<f64>>,
    fft: Vec<Complex<f64>>,
}

impl FirFilter {
    /// Plans FFTs for `kernel` (odd, symmetric).
    pub fn new(kernel: Vec<f64>) -> FirFilter {
        let n_h = kernel.len().max(1);
        let n_fft = (4 * n_h).next_power_of_two().max(4096);
        let (r2c, c2r) = plan_fft(n_fft);
        let mut buf = r2c.make_input_vec();
        buf[..kernel.len()].copy_from_slice(&kernel);
        let mut kernel_fft = r2c.make_output_vec();
        // Lengths come from make_*_vec, so the transform cannot fail.
        let _ = r2c.process(&mut buf, &mut kernel_fft);
        FirFilter { kernel, n_fft, kernel_fft, r2c, c2r }
    }

    /// Work buffers for [`Self::apply_into`].
    pub fn scratch(&self) -> FirScratch {
        let n = self.r2c.get_scratch_len().max(self.c2r.get_scratch_len());
        FirScratch {
            padded: Vec::new(),
            time: self.r2c.make_input_vec(),
            spec: self.r2c.make_output_vec(),
            fft: vec![Complex::default(); n],
        }
    }

    /// MNE's zero-phase application with reflect-limited edges; output has `x.len()` samples.
    pub fn apply(&self, x: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; x.len()];
        self.apply_into(x, &mut out, &mut self.scratch());
        out
    }

    /// [`Self::apply`] of `x` into `out` (`x.len()` samples, overwritten).
    pub fn apply_into<T: Copy + Into<f64>>(&self, x: &[T], out: &mut [f64], scratch: &mut FirScratch) {
        let n_h = self.kernel.len();
        let n_x = x.len();
        let out = &mut out[..n_x];
        if n_x == 0 || n_h == 0 {
            out.iter_mut().zip(x).for_each(|(o, &v)| *o = v.into());
            return;
        }
        let n_edge = n_h.min(n_x) - 1;
        reflect_limited_pad_into(x, n_edge, n_edge, &mut scratch.padded);
        // The full convolution of the padded signal, cropped at `shift`, so the symmetric kernel
        // introduces no delay.
        let shift = (n_h - 1) / 2 + n_edge;
        self.convolve_cropped(shift, out, scratch);
    }

    /// `out[i] = (padded * kernel)[shift + i]` (full linear convolution) by FFT overlap-add;
    /// chunks that cannot reach the output window are skipped.
    fn convolve_cropped(&self, shift: usize, out: &mut [f64], scratch: &mut FirScratch) {
        let n_h = self.kernel.len();
        let seg = self.n_fft - n_h + 1;
        let FirScratch { padded, time, spec, fft } = scratch;
        let x = &padded[..];
        out.fill(0.0);
        let (lo, hi) = (shift, shift + out.len());
        let scale = 1.0 / self.n_fft as f64;
        for start in (0..x.len()).step_by(seg) {
            let chunk = &x[start..(start + seg).min(x.len())];
            // This chunk's convolution covers full[start .. start + chunk.len() + n_h - 1].
            let (c_lo, c_hi) = (start, start + chunk.len() + n_h - 1);
            if c_hi <= lo || c_lo >= hi {
                continue;
            }
            time[..chunk.len()].copy_from_slice(chunk);
            time[chunk.len()..].fill(0.0);
            let _ = self.r2c.process_with_scratch(time, spec, fft);
            spec.iter_mut().zip(&self.kernel_fft).for_each(|(s, k)| *s *= k);
            spec[0].im = 0.0;
            if let Some(last) = spec.last_mut() {
                last.im = 0.0;
            }
            let _ = self.c2r.process_with_scratch(spec, time, fft);
            let (a, b) = (c_lo.max(lo), c_hi.min(hi));
            for (o, t) in out[a - lo..b - lo].iter_mut().zip(&time[a - start..b - start]) {
                *o += t * scale;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mne_bandpass_1_20_at_256_has_845_taps_and_passes_10hz() {
        let h = design_mne_fir(256.0, Some(1.0), Some(20.0)).unwrap();
        assert_eq!(h.len(), 845);
        // Symmetric (zero phase) and zero DC gain (band-pass).
        for i in 0..h.len() {
            assert!((h[i] - h[h.len() - 1 - i]).abs() < 1e-15);
        }
        assert!(h.iter().sum::<f64>().abs() < 1e-9);
        let gain_at = |f: f64| {
            let w = std::f64::consts::TAU * f / 256.0;
            let c = (h.len() - 1) as f64 / 2.0;
            h.iter().enumerate().map(|(i, x)| x * (w * (i as f64 - c)).cos()).sum::<f64>()
        };
        assert!((gain_at(10.0) - 1.0).abs() < 0.01, "10 Hz gain {}", gain_at(10.0));
        assert!(gain_at(50.0).abs() < 0.01, "50 Hz gain {}", gain_at(50.0));
        assert!(gain_at(0.1).abs() < 0.1, "0.1 Hz gain {}", gain_at(0.1));
    }

    #[test]
    fn fft_convolution_equals_direct_convolution() {
        let h = design_mne_fir(256.0, Some(1.0), Some(20.0)).unwrap();
        let x: Vec<f64> = (0..20_000).map(|i| ((i * 7919) % 1000) as f64 / 1000.0 - 0.5).collect();
        let fir = FirFilter::new(h.clone());
        let y = fir.apply(&x);
        let n_edge = h.len() - 1;
        let p = reflect_limited_pad(&x, n_edge, n_edge);
        for &i in &[0usize, 1, 500, 10_000, 19_999] {
            let centre = i + n_edge + (h.len() - 1) / 2;
            let direct: f64 = (0..h.len()).map(|k| h[k] * p[centre - k]).sum();
            assert!((direct - y[i]).abs() < 1e-12, "sample {i}: {direct} vs {}", y[i]);
        }
    }

    #[test]
    fn reflect_limited_pad_matches_numpy_definition() {
        let x = [1.0, 2.0, 4.0];
        // 2*x0 - x[2:0:-1] = [2-4, 2-2]; right: 2*x[-1] - x[-2::-1][:2] = [8-2, 8-1]
        assert_eq!(reflect_limited_pad(&x, 2, 2), vec![-2.0, 0.0, 1.0, 2.0, 4.0, 6.0, 7.0]);
        // Pads longer than the signal are completed with zeros on the outside.
        assert_eq!(reflect_limited_pad(&x, 4, 0), vec![0.0, 0.0, -2.0, 0.0, 1.0, 2.0, 4.0]);
        for (l, r) in [(0, 0), (1, 2), (2, 2), (4, 0), (0, 5), (6, 7)] {
            for n in [1usize, 2, 3, 5] {
                let x: Vec<f64> = (0..n).map(|i| (i * i) as f64 + 0.5).collect();
                let mut buf = vec![f64::NAN; l + n + r];
                buf[l..l + n].copy_from_slice(&x);
                reflect_limited_pad_in_place(&mut buf, l, r);
                assert_eq!(buf, reflect_limited_pad(&x, l, r), "n {n} pads {l} {r}");
            }
        }
    }
}
