//! Raw recording -> epochs, with MNE-Python 1.13's definitions, in MNE's order:
//! `raw.filter(l_freq, h_freq)` ([`crate::filter`]), `raw.resample(sfreq)`
//! ([`crate::resample`]), `raw.set_eeg_reference('average')` (EEG channels only), then
//! `mne.Epochs(raw, events, event_id, tmin, tmax, baseline)` on the markers, and finally only
//! the EEG channels are kept (the decoder reads 27 x 128).
//!
//! Event samples follow MNE's path from an EEGLAB file: the marker's onset in seconds at the
//! original rate, times the new rate, rounded half-to-even (`events_from_annotations`).
//! Epoch samples are `event + round(tmin * fs) ..= event + round(tmax * fs)`; epochs reaching
//! past the data are dropped (MNE's "NO_DATA"), their trial number is skipped.

use crate::filter::{FirFilter, FirScratch, design_mne_fir};
use crate::resample::{ResampleScratch, Resampler};
use crate::{ChannelKind, EegError, Recording, normalize_label};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Which markers make epochs, and their classes (labels compared whitespace-normalised).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EventMap {
    /// Feedback without error -> label 0.
    pub correct: String,
    /// Machine error -> label 1.
    pub error: String,
}

impl Default for EventMap {
    fn default() -> Self {
        EventMap { correct: "S4".into(), error: "S6".into() }
    }
}

/// Baseline interval in seconds; `None` means the epoch's edge (MNE's `(None, 0)` is
/// `{ start: None, end: Some(0.0) }`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Baseline {
    pub start: Option<f64>,
    pub end: Option<f64>,
}

/// Preprocessing parameters; defaults are the paper's pipeline with MNE's definitions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PreprocessParams {
    /// High-pass edge (Hz); `None` skips it.
    pub l_freq: Option<f64>,
    /// Low-pass edge (Hz); `None` skips it.
    pub h_freq: Option<f64>,
    /// Target sampling rate (Hz); `None` keeps the recording's.
    pub resample: Option<f64>,
    /// `"average"` (mean of the EEG channels) or `"none"` (keep the recording's reference).
    pub reference: String,
    /// Epoch start relative to the marker (s).
    pub tmin: f64,
    /// Epoch end, inclusive (s). 0 .. 127/128 s gives exactly 128 samples at 128 Hz, the
    /// 1 s window EEGNet expects, starting at feedback onset and so containing every ErrP
    /// component (200-500 ms) plus their return to baseline.
    pub tmax: f64,
    /// Baseline correction; `None` (default) because the window starts at the marker, so
    /// there is no pre-stimulus interval (the 1 Hz high-pass already removes offsets).
    pub baseline: Option<Baseline>,
    pub event_map: EventMap,
}

impl Default for PreprocessParams {
    fn default() -> Self {
        PreprocessParams {
            l_freq: Some(1.0),
            h_freq: Some(20.0),
            resample: Some(128.0),
            reference: "average".into(),
            tmin: 0.0,
            tmax: 127.0 / 128.0,
            baseline: None,
            event_map: EventMap::default(),
        }
    }
}

/// Epochs of one subject: `data` is epochs x channels x times, C order, in microvolts.
#[derive(Debug, Clone, PartialEq)]
pub struct Epochs {
    pub subject: String,
    pub channels: Vec<String>,
    pub sfreq: f64,
    /// Time of the first sample relative to the marker (s), `round(tmin * sfreq) / sfreq`.
    pub tmin: f64,
    pub n_times: usize,
    pub data: Vec<f32>,
    /// 0 correct, 1 error.
    pub labels: Vec<u8>,
    /// Index of the epoch's marker among all correct/error markers of the recording.
    pub trial: Vec<u32>,
    /// Marker sample at `sfreq` (0-based).
    pub event_sample: Vec<i64>,
}

impl Epochs {
    pub fn n_epochs(&self) -> usize {
        self.labels.len()
    }
    /// The values of epoch `e`, channel `c` (n_times of them).
    pub fn trace(&self, e: usize, c: usize) -> &[f32] {
        let n = self.n_times;
        let start = (e * self.channels.len() + c) * n;
        self.data.get(start..start + n).unwrap_or(&[])
    }
}

fn perr(subject: &str, message: impl Into<String>) -> EegError {
    EegError::Preprocess { subject: subject.to_string(), message: message.into() }
}

/// Runs the whole chain on one recording.
pub fn epochs_from_recording(rec: &Recording, subject: &str, p: &PreprocessParams) -> Result<Epochs, EegError> {
    let eeg: Vec<usize> = (0..rec.channels.len()).filter(|&i| rec.channels[i].kind == ChannelKind::Eeg).collect();
    if eeg.is_empty() {
        return Err(perr(subject, "the recording has no EEG channels"));
    }
    let n = rec.n_samples();
    if n < 2 || rec.data.iter().any(|r| r.len() != n) || rec.data.len() != rec.channels.len() {
        return Err(perr(subject, "recording needs equally long channel rows of at least 2 samples, one per channel"));
    }
    if !(rec.sfreq > 0.0 && rec.sfreq.is_finite()) {
        return Err(perr(subject, format!("sampling rate {} is not positive", rec.sfreq)));
    }
    if matches!(p.tmax.partial_cmp(&p.tmin), None | Some(std::cmp::Ordering::Less)) {
        return Err(perr(subject, format!("tmax {} < tmin {}", p.tmax, p.tmin)));
    }
    let (mut signals, sfreq) = continuous(rec, &eeg, p).map_err(|m| perr(subject, m))?;
    match p.reference.as_str() {
        "average" => average_reference(&mut signals),
        "none" => {}
        other => return Err(perr(subject, format!("reference {other:?} (expected \"average\" or \"none\")"))),
    }
    let channels = eeg.iter().map(|&i| rec.channels[i].name.clone()).collect();
    let mut epochs = cut_epochs(rec, &signals, sfreq, subject, p)?;
    epochs.channels = channels;
    Ok(epochs)
}

/// Channel names, sampling rate (Hz) and one row of samples per channel.
pub type Continuous = (Vec<String>, f64, Vec<Vec<f64>>);

/// The EEG channels after filtering and resampling (no re-reference yet), in microvolts as
/// f64, with their names and the new rate: the continuous stage, exposed for comparisons
/// against MNE.
pub fn eeg_continuous(rec: &Recording, p: &PreprocessParams) -> Result<Continuous, EegError> {
    let eeg: Vec<usize> = (0..rec.channels.len()).filter(|&i| rec.channels[i].kind == ChannelKind::Eeg).collect();
    let (signals, sfreq) = continuous(rec, &eeg, p).map_err(|m| perr("?", m))?;
    Ok((eeg.iter().map(|&i| rec.channels[i].name.clone()).collect(), sfreq, signals))
}

/// Filter and resample the EEG channels (f64), returning them and the new rate.
///
/// Channels are independent, so they run in parallel on rayon's current pool (install a
/// pool of N threads to choose N); every channel's arithmetic is the same whatever thread
/// runs it, so the result is bit-identical for any thread count. Each worker reuses its
/// FFT buffers across the channels it takes, and the f32 rows widen to f64 while padding.
///
/// Not fused with the resampling (one FFT of the resampler's length with the kernel's
/// spectrum): that was tried and is not MNE's result. MNE's resampler pads the *filtered*
/// signal, whose far pad ends meet with a jump when the FFT wraps; the spectral cut turns the
/// jump into ringing that reaches the data (1e-3 uV on the 35 s fixture, 2.6e-5 relative RMS),
/// which a fused, circularly smooth filter lacks.
fn continuous(rec: &Recording, eeg: &[usize], p: &PreprocessParams) -> Result<(Vec<Vec<f64>>, f64), String> {
    let fir = match (p.l_freq, p.h_freq) {
        (None, None) => None,
        _ => Some(FirFilter::new(design_mne_fir(rec.sfreq, p.l_freq, p.h_freq).map_err(|e| e.to_string())?)),
    };
    let mut sfreq = rec.sfreq;
    let resampler = match p.resample.filter(|&r| r != rec.sfreq) {
        Some(new) if !(new > 0.0 && new.is_finite()) => return Err(format!("resample rate {new} is not positive")),
        Some(new) => {
            sfreq = new;
            Some(Resampler::new(rec.n_samples(), new / rec.sfreq))
        }
        None => None,
    };
    let n = rec.n_samples();
    let init = || (fir.as_ref().map(FirFilter::scratch), resampler.as_ref().map(Resampler::scratch));
    let signals = eeg
        .par_iter()
        .map_init(init, |(fs, rs): &mut (Option<FirScratch>, Option<ResampleScratch>), &i| {
            let row: &[f32] = rec.data.get(i).map_or(&[], Vec::as_slice);
            let filter_into = |dst: &mut [f64], fs: &mut Option<FirScratch>| match (&fir, fs.as_mut()) {
                (Some(f), Some(fs)) => f.apply_into(row, dst, fs),
                _ => dst.iter_mut().zip(row).for_each(|(d, &v)| *d = v as f64),
            };
            match (&resampler, rs.as_mut()) {
                // The filter writes straight into the resampler's padded buffer.
                (Some(r), Some(rs)) if row.len() == n => {
                    let mut out = vec![0.0; r.output_len()];
                    let k = r.apply_filled(|dst| filter_into(dst, fs), &mut out, rs);
                    out.truncate(k);
                    out
                }
                _ => {
                    let mut out = vec![0.0; row.len()];
                    filter_into(&mut out, fs);
                    match (&resampler, rs.as_mut()) {
                        (Some(r), Some(rs)) => {
                            let mut res = vec![0.0; r.output_len()];
                            let k = r.apply_into(&out, &mut res, rs);
                            res.truncate(k);
                            res
                        }
                        _ => out,
                    }
                }
            }
        })
        .collect::<Vec<Vec<f64>>>();
    Ok((signals, sfreq))
}

/// Subtracts, at every sample, the mean over the given (EEG) channels.
fn average_reference(signals: &mut [Vec<f64>]) {
    let n = signals.first().map_or(0, Vec::len);
    let k = signals.len() as f64;
    let mut mean = vec![0.0; n];
    for s in signals.iter() {
        mean.iter_mut().zip(s).for_each(|(m, x)| *m += x);
    }
    mean.iter_mut().for_each(|m| *m /= k);
    for s in signals.iter_mut() {
        s.iter_mut().zip(&mean).for_each(|(x, m)| *x -= m);
    }
}

fn pyround_i(x: f64) -> i64 {
    x.round_ties_even() as i64
}

fn cut_epochs(
    rec: &Recording,
    signals: &[Vec<f64>],
    sfreq: f64,
    subject: &str,
    p: &PreprocessParams,
) -> Result<Epochs, EegError> {
    let n = signals.first().map_or(0, Vec::len) as i64;
    let start_off = pyround_i(p.tmin * sfreq);
    let stop_off = pyround_i(p.tmax * sfreq);
    let n_times = (stop_off - start_off + 1) as usize;
    let (correct, error) = (normalize_label(&p.event_map.correct), normalize_label(&p.event_map.error));
    let baseline = baseline_range(p.baseline, start_off, n_times, sfreq);
    let mut out = Epochs {
        subject: subject.to_string(),
        channels: Vec::new(),
        sfreq,
        tmin: start_off as f64 / sfreq,
        n_times,
        data: Vec::new(),
        labels: Vec::new(),
        trial: Vec::new(),
        event_sample: Vec::new(),
    };
    let mut trial = 0u32;
    for ev in &rec.events {
        let lab = normalize_label(&ev.label);
        let label = if lab == correct {
            0u8
        } else if lab == error {
            1u8
        } else {
            continue;
        };
        let onset = pyround_i(ev.sample as f64 / rec.sfreq * sfreq);
        let (first, last) = (onset + start_off, onset + stop_off);
        if first >= 0 && last < n {
            for s in signals {
                let seg = &s[first as usize..=last as usize];
                let offset = baseline.map_or(0.0, |(a, b)| seg[a..b].iter().sum::<f64>() / (b - a) as f64);
                out.data.extend(seg.iter().map(|x| (x - offset) as f32));
            }
            out.labels.push(label);
            out.trial.push(trial);
            out.event_sample.push(onset);
        }
        trial += 1;
    }
    if out.labels.is_empty() {
        return Err(perr(
            subject,
            format!("no epochs: no {:?}/{:?} markers inside the data", p.event_map.correct, p.event_map.error),
        ));
    }
    Ok(out)
}

/// MNE `rescale`: samples with `bmin <= t <= bmax` (`None` = the epoch's edge).
fn baseline_range(b: Option<Baseline>, start_off: i64, n_times: usize, sfreq: f64) -> Option<(usize, usize)> {
    let b = b?;
    let times: Vec<f64> = (0..n_times).map(|i| (start_off + i as i64) as f64 / sfreq).collect();
    let a = match b.start {
        None => 0,
        Some(t) => times.iter().position(|&x| x >= t)?,
    };
    let e = match b.end {
        None => n_times,
        Some(t) => times.iter().rposition(|&x| x <= t)? + 1,
    };
    (a < e).then_some((a, e))
}

#[cfg(feature = "parquet")]
pub use crate::epochs_table::{epochs_arrow_schema, read_epochs_parquet, write_epochs_parquet};
