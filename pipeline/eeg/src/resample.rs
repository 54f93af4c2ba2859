//! FFT resampling exactly as MNE-Python 1.13's `raw.resample(sfreq)` with its defaults
//! (`method='fft'`, `npad='auto'`, `window='auto'` = boxcar, `pad='auto'` = reflect-limited).
//!
//! Steps (MNE `_resample_fft`, `_fft_resample`): pad the signal with reflect-limited edges to
//! a power of two that adds at least `min(L // 8, 100) * 2` samples (split floor/ceil); real
//! FFT; when downsampling and the output length is even, double the output's Nyquist bin
//! (upsampling with an even input length halves it instead); inverse real FFT to
//! `round(ratio * padded)` samples, scaled by `new / old` (numpy's 1/n normalisation);
//! trim `round(ratio * left_pad)` on the left and keep `round(ratio * L)` samples.

use crate::filter::{plan_fft, reflect_limited_pad_in_place, reflect_limited_pad_into};
use realfft::num_complex::Complex;
use realfft::{ComplexToReal, RealToComplex};
use std::sync::Arc;

/// A planned resampler for signals of one length (every channel of a recording).
pub struct Resampler {
    x_len: usize,
    pads: (usize, usize),
    new_len: usize,
    final_len: usize,
    trim_left: usize,
    r2c: Arc<dyn RealToComplex<f64>>,
    c2r: Arc<dyn ComplexToReal<f64>>,
}

/// Python's `round` (half to even), which MNE uses for every length.
fn pyround(x: f64) -> usize {
    x.round_ties_even().max(0.0) as usize
}

impl Resampler {
    /// Plans resampling of `x_len`-sample signals by `ratio = new_sfreq / old_sfreq`.
    pub fn new(x_len: usize, ratio: f64) -> Resampler {
        let min_add = (x_len / 8).min(100) * 2;
        let target = (x_len + min_add).max(1);
        let npad = target.next_power_of_two() - x_len;
        let pads = (npad / 2, npad / 2 + npad % 2);
        let orig_len = x_len + npad;
        let new_len = pyround(ratio * orig_len as f64).max(1);
        let final_len = pyround(ratio * x_len as f64).max(1);
        let trim_left = pyround(ratio * pads.0 as f64);
        Resampler { x_len, pads, new_len, final_len, trim_left, r2c: plan_fft(orig_len).0, c2r: plan_fft(new_len).1 }
    }

    /// Length of every output signal.
    pub fn output_len(&self) -> usize {
        self.final_len
    }

    /// Work buffers for [`Self::apply_into`] (reused across channels).
    pub fn scratch(&self) -> ResampleScratch {
        ResampleScratch {
            padded: Vec::new(),
            spec: self.r2c.make_output_vec(),
            inv: self.c2r.make_input_vec(),
            y: self.c2r.make_output_vec(),
            fft: vec![Complex::default(); self.r2c.get_scratch_len().max(self.c2r.get_scratch_len())],
        }
    }

    /// Resamples one signal of the planned length (a signal of another length is cut or
    /// zero-extended to it first, which is only meaningful for the planned length).
    pub fn apply(&self, x: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.final_len];
        let n = self.apply_into(x, &mut out, &mut self.scratch());
        out.truncate(n);
        out
    }

    /// [`Self::apply`] into `out` (at least [`Self::output_len`] long); returns how many
    /// samples were written (the output length, unless the plan is degenerate).
    pub fn apply_into(&self, x: &[f64], out: &mut [f64], scratch: &mut ResampleScratch) -> usize {
        let x = &x[..x.len().min(self.x_len)];
        reflect_limited_pad_into(x, self.pads.0, self.pads.1, &mut scratch.padded);
        scratch.padded.resize(self.r2c.len(), 0.0);
        self.transform(out, scratch)
    }

    /// [`Self::apply_into`] of the signal that `fill` writes (the planned length of it, into
    /// the slice it is given), with no copy in between: the filter writes its output there.
    pub fn apply_filled(&self, fill: impl FnOnce(&mut [f64]), out: &mut [f64], scratch: &mut ResampleScratch) -> usize {
        let (l, r) = self.pads;
        let padded = &mut scratch.padded;
        padded.resize(self.x_len + l + r, 0.0);
        fill(&mut padded[l..l + self.x_len]);
        reflect_limited_pad_in_place(padded, l, r);
        padded.resize(self.r2c.len(), 0.0);
        self.transform(out, scratch)
    }

    fn transform(&self, out: &mut [f64], scratch: &mut ResampleScratch) -> usize {
        let ResampleScratch { padded, spec, inv, y, fft } = scratch;
        let old_len = padded.len();
        let _ = self.r2c.process_with_scratch(padded, spec, fft);
        let shorter = self.new_len < old_len;
        let use_len = if shorter { self.new_len } else { old_len };
        if use_len % 2 == 0
            && let Some(b) = spec.get_mut(use_len / 2)
        {
            *b *= if shorter { 2.0 } else { 0.5 };
        }
        // numpy's irfft(x, n) keeps the first n // 2 + 1 bins, zero-fills the rest, and ignores
        // the imaginary parts of DC and (for even n) Nyquist.
        let k = inv.len().min(spec.len());
        inv[..k].copy_from_slice(&spec[..k]);
        inv[k..].fill(Complex::default());
        inv[0].im = 0.0;
        if self.new_len.is_multiple_of(2)
            && let Some(last) = inv.last_mut()
        {
            last.im = 0.0;
        }
        let _ = self.c2r.process_with_scratch(inv, y, fft);
        let scale = 1.0 / old_len as f64;
        let end = (self.trim_left + self.final_len).min(y.len());
        let src = &y[self.trim_left.min(end)..end];
        for (o, v) in out.iter_mut().zip(src) {
            *o = v * scale;
        }
        src.len().min(out.len())
    }
}

/// Per-thread work buffers of [`Resampler::apply_into`].
pub struct ResampleScratch {
    padded: Vec<f64>,
    spec: Vec<Complex<f64>>,
    inv: Vec<Complex<f64>>,
    y: Vec<f64>,
    fft: Vec<Complex<f64>>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn downsampling_keeps_a_low_sine_and_halves_the_length() {
        let n = 5000;
        let x: Vec<f64> = (0..n).map(|i| (std::f64::consts::TAU * 5.0 * i as f64 / 256.0).sin()).collect();
        let r = Resampler::new(n, 0.5);
        let y = r.apply(&x);
        assert_eq!(y.len(), 2500);
        for (i, v) in y.iter().enumerate().skip(50).take(2400) {
            let want = (std::f64::consts::TAU * 5.0 * i as f64 / 128.0).sin();
            assert!((v - want).abs() < 1e-3, "sample {i}: {v} vs {want}");
        }
    }
}
