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

use crate::filter::{FirFilter, design_mne_fir};
use crate::resample::Resampler;
use crate::schema::epochs_schema;
use crate::{ChannelKind, EegError, Recording, normalize_label};
use arrow::array::{Array, ArrayRef, Float32Array, Int64Array, ListArray, RecordBatch, StringArray, UInt8Array, UInt32Array};
use arrow::buffer::OffsetBuffer;
use arrow::datatypes::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::WriterProperties;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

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
    pub onset_sample: Vec<i64>,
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
    if !(p.tmax >= p.tmin) {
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

/// The EEG channels after filtering and resampling (no re-reference yet), in microvolts as
/// f64, with their names and the new rate: the continuous stage, exposed for comparisons
/// against MNE.
pub fn eeg_continuous(rec: &Recording, p: &PreprocessParams) -> Result<(Vec<String>, f64, Vec<Vec<f64>>), EegError> {
    let eeg: Vec<usize> = (0..rec.channels.len()).filter(|&i| rec.channels[i].kind == ChannelKind::Eeg).collect();
    let (signals, sfreq) = continuous(rec, &eeg, p).map_err(|m| perr("?", m))?;
    Ok((eeg.iter().map(|&i| rec.channels[i].name.clone()).collect(), sfreq, signals))
}

/// Filter and resample the EEG channels (f64), returning them and the new rate.
fn continuous(rec: &Recording, eeg: &[usize], p: &PreprocessParams) -> Result<(Vec<Vec<f64>>, f64), String> {
    let mut signals: Vec<Vec<f64>> =
        eeg.iter().map(|&i| rec.data.get(i).map(|r| r.iter().map(|&x| x as f64).collect()).unwrap_or_default()).collect();
    if p.l_freq.is_some() || p.h_freq.is_some() {
        let fir = FirFilter::new(design_mne_fir(rec.sfreq, p.l_freq, p.h_freq).map_err(|e| e.to_string())?);
        for s in &mut signals {
            *s = fir.apply(s);
        }
    }
    let mut sfreq = rec.sfreq;
    if let Some(new) = p.resample.filter(|&r| r != rec.sfreq) {
        if !(new > 0.0 && new.is_finite()) {
            return Err(format!("resample rate {new} is not positive"));
        }
        let r = Resampler::new(rec.n_samples(), new / rec.sfreq);
        for s in &mut signals {
            *s = r.apply(s);
        }
        sfreq = new;
    }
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

fn cut_epochs(rec: &Recording, signals: &[Vec<f64>], sfreq: f64, subject: &str, p: &PreprocessParams) -> Result<Epochs, EegError> {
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
        onset_sample: Vec::new(),
    };
    let mut trial = 0u32;
    for ev in &rec.events {
        let lab = normalize_label(&ev.label);
        let label = if lab == correct { 0u8 } else if lab == error { 1u8 } else { continue };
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
            out.onset_sample.push(onset);
        }
        trial += 1;
    }
    if out.labels.is_empty() {
        return Err(perr(subject, format!("no epochs: no {:?}/{:?} markers inside the data", p.event_map.correct, p.event_map.error)));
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

// ---------------------------------------------------------------------------------------------
// Parquet

fn table_err(path: &Path, m: impl std::fmt::Display) -> EegError {
    EegError::Table { path: path.to_path_buf(), message: m.to_string() }
}

/// The Arrow schema of a file holding `e`: the fields of `schemas/epochs.arrow.json` plus
/// this subject's metadata values.
pub fn epochs_arrow_schema(e: &Epochs) -> Result<Schema, String> {
    let spec = epochs_schema()?;
    let base = spec.to_arrow()?;
    let mut md = HashMap::new();
    md.insert("eeg.schema_version".into(), "1".into());
    md.insert("eeg.channels".into(), serde_json::to_string(&e.channels).map_err(|x| x.to_string())?);
    md.insert("eeg.sfreq".into(), format!("{}", e.sfreq));
    md.insert("eeg.tmin".into(), format!("{}", e.tmin));
    md.insert("eeg.n_times".into(), e.n_times.to_string());
    md.insert("eeg.n_channels".into(), e.channels.len().to_string());
    md.insert("eeg.unit".into(), "uV".into());
    md.insert("eeg.labels".into(), r#"{"0":"correct","1":"error"}"#.into());
    Ok(base.with_metadata(md))
}

/// Writes the epochs table (one row per epoch, zstd-compressed Parquet).
pub fn write_epochs_parquet(e: &Epochs, path: &Path) -> Result<(), EegError> {
    let schema = Arc::new(epochs_arrow_schema(e).map_err(|m| table_err(path, m))?);
    let per_epoch = e.channels.len() * e.n_times;
    let n = e.n_epochs();
    if e.data.len() != n * per_epoch || e.trial.len() != n || e.onset_sample.len() != n {
        return Err(table_err(path, "Epochs arrays disagree in length"));
    }
    let item = Arc::new(Field::new("item", DataType::Float32, false));
    let values = Arc::new(Float32Array::from(e.data.clone())) as ArrayRef;
    let list = ListArray::try_new(item, OffsetBuffer::from_lengths(std::iter::repeat_n(per_epoch, n)), values, None)
        .map_err(|x| table_err(path, x))?;
    let columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from(vec![e.subject.as_str(); n])),
        Arc::new(UInt32Array::from_iter_values(0..n as u32)),
        Arc::new(UInt32Array::from(e.trial.clone())),
        Arc::new(UInt8Array::from(e.labels.clone())),
        Arc::new(Int64Array::from(e.onset_sample.clone())),
        Arc::new(list),
    ];
    let batch = RecordBatch::try_new(schema.clone(), columns).map_err(|x| table_err(path, x))?;
    let props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(3).map_err(|x| table_err(path, x))?))
        .set_created_by("make-paper eeg".into())
        .build();
    let file = std::fs::File::create(path).map_err(|x| EegError::io(path, x))?;
    let mut w = ArrowWriter::try_new(file, schema, Some(props)).map_err(|x| table_err(path, x))?;
    w.write(&batch).map_err(|x| table_err(path, x))?;
    w.close().map_err(|x| table_err(path, x))?;
    Ok(())
}

/// Reads an epochs table written by [`write_epochs_parquet`] (or anything with its schema).
pub fn read_epochs_parquet(path: &Path) -> Result<Epochs, EegError> {
    let file = std::fs::File::open(path).map_err(|x| EegError::io(path, x))?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(|x| table_err(path, x))?;
    let md = builder.schema().metadata().clone();
    let get = |k: &str| md.get(k).cloned().ok_or_else(|| table_err(path, format!("metadata key {k} missing")));
    let channels: Vec<String> = serde_json::from_str(&get("eeg.channels")?).map_err(|x| table_err(path, x))?;
    let num = |k: &str| get(k)?.parse::<f64>().map_err(|x| table_err(path, format!("{k}: {x}")));
    let mut e = Epochs {
        subject: String::new(),
        channels,
        sfreq: num("eeg.sfreq")?,
        tmin: num("eeg.tmin")?,
        n_times: num("eeg.n_times")? as usize,
        data: Vec::new(),
        labels: Vec::new(),
        trial: Vec::new(),
        onset_sample: Vec::new(),
    };
    let reader = builder.build().map_err(|x| table_err(path, x))?;
    for batch in reader {
        let batch = batch.map_err(|x| table_err(path, x))?;
        append_batch(&mut e, &batch).map_err(|m| table_err(path, m))?;
    }
    Ok(e)
}

fn column<'a, T: 'static>(b: &'a RecordBatch, name: &str) -> Result<&'a T, String> {
    b.column_by_name(name)
        .and_then(|c| c.as_any().downcast_ref::<T>())
        .ok_or_else(|| format!("column {name} missing or of the wrong type"))
}

fn append_batch(e: &mut Epochs, b: &RecordBatch) -> Result<(), String> {
    let subject = column::<StringArray>(b, "subject")?;
    let trial = column::<UInt32Array>(b, "trial")?;
    let label = column::<UInt8Array>(b, "label")?;
    let onset = column::<Int64Array>(b, "onset_sample")?;
    let data = column::<ListArray>(b, "data")?;
    let per_epoch = e.channels.len() * e.n_times;
    for i in 0..b.num_rows() {
        if e.subject.is_empty() {
            e.subject = subject.value(i).to_string();
        }
        let row = data.value(i);
        let vals = row.as_any().downcast_ref::<Float32Array>().ok_or("data items are not Float32")?;
        if vals.len() != per_epoch {
            return Err(format!("row {i}: {} values, expected channels x times = {per_epoch}", vals.len()));
        }
        e.data.extend_from_slice(vals.values());
        e.trial.push(trial.value(i));
        e.labels.push(label.value(i));
        e.onset_sample.push(onset.value(i));
    }
    Ok(())
}
