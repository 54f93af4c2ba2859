//! EDF, EDF+, BDF and BDF+: a 256-byte fixed header, 256 bytes per signal, then data records
//! holding, for each signal in turn, its samples of that record (16-bit little-endian
//! integers for EDF, 24-bit for BDF). Physical value =
//! `(digital - dig_min) * (phys_max - phys_min) / (dig_max - dig_min) + phys_min`.
//! EDF+/BDF+ annotation signals (`EDF Annotations` / `BDF Annotations`) become events; the
//! time-keeping annotation (the empty one opening each record) is skipped.
//!
//! All kept signals must share one sampling rate. A file that mixes rates is refused with an
//! error listing each rate's channels; pick one rate's channels with [`read_edf_with`].

use crate::{Channel, ChannelKind, EegError, Event, Recording, to_microvolts};
use std::path::Path;

/// Options for [`read_edf_with`].
#[derive(Debug, Clone, Default)]
pub struct EdfOptions {
    /// Keep only these signals (by label, whitespace-trimmed); `None` keeps all data signals.
    pub channels: Option<Vec<String>>,
}

/// Reads an EDF/EDF+/BDF/BDF+ file with all its data signals.
pub fn read_edf(path: &Path) -> Result<Recording, EegError> {
    read_edf_with(path, &EdfOptions::default())
}

struct Signal {
    label: String,
    unit: String,
    phys_min: f64,
    phys_max: f64,
    dig_min: f64,
    dig_max: f64,
    samples_per_record: usize,
    annotation: bool,
}

struct EdfHeader {
    bdf: bool,
    header_bytes: usize,
    n_records: usize,
    record_s: f64,
    signals: Vec<Signal>,
}

fn field(h: &[u8], start: usize, len: usize) -> String {
    h.get(start..start + len).map(|b| String::from_utf8_lossy(b).trim().to_string()).unwrap_or_default()
}

/// Reads the file, keeping the signals `opts` selects.
pub fn read_edf_with(path: &Path, opts: &EdfOptions) -> Result<Recording, EegError> {
    let bytes = std::fs::read(path).map_err(|e| EegError::io(path, e))?;
    parse_edf(&bytes, path, opts)
}

/// Parses EDF/BDF bytes already in memory; `path` only names the file in errors.
pub fn parse_edf(bytes: &[u8], path: &Path, opts: &EdfOptions) -> Result<Recording, EegError> {
    let h = parse_header(bytes, path)?;
    let fmt = if h.bdf { "BDF" } else { "EDF" };
    let keep = select(&h, opts, path, fmt)?;
    let sfreq = keep.first().map_or(0.0, |&i| h.signals[i].samples_per_record as f64 / h.record_s);
    let record_len: usize = h.signals.iter().map(|s| s.samples_per_record).sum::<usize>() * width(h.bdf);
    let body = &bytes[h.header_bytes..];
    let n_records = body.len().checked_div(record_len).map_or(0, |n| h.n_records.min(n));
    if h.n_records != usize::MAX && body.len() < h.n_records.saturating_mul(record_len) {
        return Err(EegError::format(
            path,
            fmt,
            format!(
                "header announces {} records of {record_len} bytes but only {} data bytes follow (truncated)",
                h.n_records,
                body.len()
            ),
        ));
    }
    let mut data: Vec<Vec<f32>> =
        keep.iter().map(|&i| Vec::with_capacity(n_records * h.signals[i].samples_per_record)).collect();
    let mut events = Vec::new();
    for r in 0..n_records {
        let rec = &body[r * record_len..(r + 1) * record_len];
        let mut off = 0;
        for (i, s) in h.signals.iter().enumerate() {
            let len = s.samples_per_record * width(h.bdf);
            let chunk = &rec[off..off + len];
            off += len;
            if s.annotation {
                parse_tals(chunk, sfreq, &mut events);
            } else if let Some(k) = keep.iter().position(|&j| j == i) {
                decode_signal(chunk, s, h.bdf, &mut data[k]);
            }
        }
    }
    let channels = keep.iter().map(|&i| channel(&h.signals[i])).collect();
    crate::sort_events(&mut events);
    let n = data.first().map_or(0, Vec::len);
    events.retain(|e| e.sample < n.max(1));
    Ok(Recording { channels, sfreq, data, events })
}

fn width(bdf: bool) -> usize {
    if bdf { 3 } else { 2 }
}

fn channel(s: &Signal) -> Channel {
    let (name, kind) = match s.label.split_once(' ') {
        Some((ty, rest)) if ["EEG", "EOG", "ECG", "EMG"].contains(&ty) => {
            (rest.trim().to_string(), ChannelKind::from_type_str(ty))
        }
        _ => (s.label.clone(), ChannelKind::from_name(&s.label)),
    };
    let unit = if to_microvolts(&s.unit).is_some() && !s.unit.is_empty() { "uV".to_string() } else { s.unit.clone() };
    Channel { name, kind, unit }
}

fn parse_header(bytes: &[u8], path: &Path) -> Result<EdfHeader, EegError> {
    let h = bytes.get(..256).ok_or_else(|| {
        EegError::format(path, "EDF/BDF", format!("{} bytes, shorter than the 256-byte header", bytes.len()))
    })?;
    let bdf = h[0] == 0xFF && &h[1..8] == b"BIOSEMI";
    let fmt = if bdf { "BDF" } else { "EDF" };
    if !bdf && &h[..8] != b"0       " {
        return Err(EegError::format(
            path,
            fmt,
            format!(
                "version field {:?} is neither \"0\" (EDF) nor \\xffBIOSEMI (BDF)",
                String::from_utf8_lossy(&h[..8])
            ),
        ));
    }
    let num = |start: usize, len: usize, what: &str| -> Result<f64, EegError> {
        let s = field(h, start, len);
        s.parse::<f64>()
            .map_err(|_| EegError::format(path, fmt, format!("header field {what} = {s:?} is not a number")))
    };
    let header_bytes = num(184, 8, "header bytes")? as usize;
    let n_records_raw = num(236, 8, "number of records")?;
    let record_s = num(244, 8, "record duration")?;
    let ns = num(252, 4, "number of signals")?;
    if !(0.0..10_000.0).contains(&ns) {
        return Err(EegError::format(path, fmt, format!("number of signals {ns} out of range")));
    }
    let ns = ns as usize;
    if header_bytes != 256 * (ns + 1) {
        return Err(EegError::format(
            path,
            fmt,
            format!("header size {header_bytes} disagrees with {ns} signals (expected {})", 256 * (ns + 1)),
        ));
    }
    let sh = bytes.get(256..header_bytes).ok_or_else(|| {
        EegError::format(
            path,
            fmt,
            format!("file is {} bytes, shorter than its {header_bytes}-byte header", bytes.len()),
        )
    })?;
    let signals = parse_signals(sh, ns, path, fmt)?;
    let has_data = signals.iter().any(|s| s.samples_per_record > 0);
    if !(record_s > 0.0 && record_s.is_finite()) && has_data {
        return Err(EegError::format(path, fmt, format!("record duration {record_s} s must be positive")));
    }
    let n_records = if n_records_raw < 0.0 { usize::MAX } else { n_records_raw as usize };
    Ok(EdfHeader { bdf, header_bytes, n_records, record_s, signals })
}

fn parse_signals(sh: &[u8], ns: usize, path: &Path, fmt: &'static str) -> Result<Vec<Signal>, EegError> {
    // Field widths and the offset of each field block within the signal header.
    let col = |block: usize, width: usize, i: usize| field(sh, ns * block + i * width, width);
    let (b_label, b_unit, b_pmin, b_pmax, b_dmin, b_dmax, b_spr) = (0, 96, 104, 112, 120, 128, 216);
    let mut out = Vec::with_capacity(ns);
    for i in 0..ns {
        let label = col(b_label, 16, i);
        let n = |block: usize, what: &str| -> Result<f64, EegError> {
            let s = col(block, 8, i);
            s.parse::<f64>().map_err(|_| {
                EegError::format(path, fmt, format!("signal {} ({label}): {what} = {s:?} is not a number", i + 1))
            })
        };
        let (phys_min, phys_max, dig_min, dig_max) = (
            n(b_pmin, "physical min")?,
            n(b_pmax, "physical max")?,
            n(b_dmin, "digital min")?,
            n(b_dmax, "digital max")?,
        );
        let spr = n(b_spr, "samples per record")?;
        if !(0.0..1e7).contains(&spr) {
            return Err(EegError::format(path, fmt, format!("signal {} ({label}): samples per record {spr}", i + 1)));
        }
        let annotation = label == "EDF Annotations" || label == "BDF Annotations";
        if !annotation && dig_max == dig_min {
            return Err(EegError::format(
                path,
                fmt,
                format!("signal {} ({label}): digital min equals digital max", i + 1),
            ));
        }
        out.push(Signal {
            unit: col(b_unit, 8, i),
            label,
            phys_min,
            phys_max,
            dig_min,
            dig_max,
            samples_per_record: spr as usize,
            annotation,
        });
    }
    Ok(out)
}

fn select(h: &EdfHeader, opts: &EdfOptions, path: &Path, fmt: &'static str) -> Result<Vec<usize>, EegError> {
    let data: Vec<usize> = (0..h.signals.len()).filter(|&i| !h.signals[i].annotation).collect();
    let keep: Vec<usize> = match &opts.channels {
        None => data,
        Some(names) => names
            .iter()
            .map(|n| {
                data.iter()
                    .copied()
                    .find(|&i| h.signals[i].label.trim() == n.trim())
                    .ok_or_else(|| EegError::format(path, fmt, format!("no signal named {n:?}")))
            })
            .collect::<Result<_, _>>()?,
    };
    let mut rates: Vec<(usize, Vec<String>)> = Vec::new();
    for &i in &keep {
        let s = &h.signals[i];
        match rates.iter_mut().find(|(r, _)| *r == s.samples_per_record) {
            Some((_, names)) => names.push(s.label.clone()),
            None => rates.push((s.samples_per_record, vec![s.label.clone()])),
        }
    }
    if rates.len() > 1 {
        let list: Vec<String> =
            rates.iter().map(|(r, names)| format!("{} Hz: {}", *r as f64 / h.record_s, names.join(", "))).collect();
        return Err(EegError::unsupported(
            path,
            fmt,
            format!(
                "signals have different sampling rates ({}); read one rate with eeg::edf::read_edf_with(path, &EdfOptions {{ channels: Some(vec![...]) }})",
                list.join("; ")
            ),
        ));
    }
    Ok(keep)
}

fn decode_signal(chunk: &[u8], s: &Signal, bdf: bool, out: &mut Vec<f32>) {
    let gain = (s.phys_max - s.phys_min) / (s.dig_max - s.dig_min);
    let to_uv = to_microvolts(&s.unit).filter(|_| !s.unit.is_empty()).unwrap_or(1.0);
    let w = width(bdf);
    for b in chunk.chunks_exact(w) {
        let d = if bdf {
            (i32::from_le_bytes([0, b[0], b[1], b[2]]) >> 8) as f64
        } else {
            i16::from_le_bytes([b[0], b[1]]) as f64
        };
        out.push((((d - s.dig_min) * gain + s.phys_min) * to_uv) as f32);
    }
}

/// Time-stamped annotation lists: `+onset[\x15duration]\x14text\x14[text\x14]...\x00`.
fn parse_tals(chunk: &[u8], sfreq: f64, events: &mut Vec<Event>) {
    for tal in chunk.split(|&b| b == 0).filter(|t| !t.is_empty()) {
        let mut parts = tal.split(|&b| b == 0x14);
        let Some(time) = parts.next() else { continue };
        let onset_txt = time.split(|&b| b == 0x15).next().unwrap_or(&[]);
        let Ok(onset) = String::from_utf8_lossy(onset_txt).trim().parse::<f64>() else { continue };
        for text in parts.filter(|t| !t.is_empty()) {
            let sample = (onset * sfreq).round_ties_even();
            if sample >= 0.0 && sample.is_finite() {
                events.push(Event { sample: sample as usize, label: String::from_utf8_lossy(text).to_string() });
            }
        }
    }
}
