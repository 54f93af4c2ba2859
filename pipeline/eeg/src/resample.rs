//! FFT resampling exactly as MNE-Python 1.13's `raw.resample(sfreq)` with its defaults
//! (`method='fft'`, `npad='auto'`, `window='auto'` = boxcar, `pad='auto'` = reflect-limited).
//!
//! Steps (MNE `_resample_fft`, `_fft_resample`): pad the signal with reflect-limited edges to
//! a power of two that adds at least `min(L // 8, 100) * 2` samples (split floor/ceil); real
//! FFT; when downsampling and the output length is even, double the output's Nyquist bin
//! (upsampling with an even input length halves it instead); inverse real FFT to
//! `round(ratio * padded)` samples, scaled by `new / old` (numpy's 1/n normalisation);
//! trim `round(ratio * left_pad)` on the left and keep `round(ratio * L)` samples.

use crate::filter::reflect_limited_pad;
use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};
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
        let mut planner = RealFftPlanner::<f64>::new();
        Resampler {
            x_len,
            pads,
            new_len,
            final_len,
            trim_left,
            r2c: planner.plan_fft_forward(orig_len),
            c2r: planner.plan_fft_inverse(new_len),
        }
    }

    /// Length of every output signal.
    pub fn output_len(&self) -> usize {
        self.final_len
    }

    /// Resamples one signal of the planned length (a signal of another length is cut or
    /// zero-extended to it first, which is only meaningful for the planned length).
    pub fn apply(&self, x: &[f64]) -> Vec<f64> {
        let x = &x[..x.len().min(self.x_len)];
        let mut padded = reflect_limited_pad(x, self.pads.0, self.pads.1);
        padded.resize(self.r2c.len(), 0.0);
        let old_len = padded.len();
        let mut spec = self.r2c.make_output_vec();
        let _ = self.r2c.process(&mut padded, &mut spec);
        let shorter = self.new_len < old_len;
        let use_len = if shorter { self.new_len } else { old_len };
        if use_len % 2 == 0
            && let Some(b) = spec.get_mut(use_len / 2)
        {
            *b *= if shorter { 2.0 } else { 0.5 };
        }
        // numpy's irfft(x, n) keeps the first n // 2 + 1 bins, zero-fills the rest, and ignores
        // the imaginary parts of DC and (for even n) Nyquist.
        let mut inv = self.c2r.make_input_vec();
        for (dst, src) in inv.iter_mut().zip(&spec) {
            *dst = *src;
        }
        inv[0].im = 0.0;
        if self.new_len % 2 == 0
            && let Some(last) = inv.last_mut()
        {
            last.im = 0.0;
        }
        let mut y = self.c2r.make_output_vec();
        let _ = self.c2r.process(&mut inv, &mut y);
        let scale = 1.0 / old_len as f64;
        let end = (self.trim_left + self.final_len).min(y.len());
        y[self.trim_left.min(end)..end].iter().map(|v| v * scale).collect()
    }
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
