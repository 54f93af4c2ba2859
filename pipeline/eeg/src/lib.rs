//! EEG for make-paper: readers (EEGLAB `.set`/`.fdt`, BrainVision, EDF/BDF) into one
//! [`Recording`], the synthetic HRI-ErrP generator ([`synthetic`]), and preprocessing that
//! reproduces MNE-Python's definitions ([`preprocess`]).
//!
//! Conventions used everywhere in this crate:
//! - `Recording::data` is channel-major: `data[c][t]` is channel `c` at sample `t`.
//! - Voltage channels are converted to **microvolts** by every reader, whatever the file's unit
//!   (EEGLAB stores µV, BrainVision states its unit, EDF says it in the physical dimension).
//! - Event samples are 0-based (EEGLAB's 1-based latencies and BrainVision's 1-based positions
//!   are shifted on reading). Labels are kept as written; compare them with [`normalize_label`].

pub mod brainvision;
pub mod edf;
pub mod eeglab;
#[cfg(feature = "parquet")]
mod epochs_table;
mod error;
pub mod filter;
pub mod mat;
pub mod preprocess;
pub mod resample;
pub mod schema;
pub mod synthetic;

pub use error::EegError;

use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt;
use std::path::Path;

/// What a channel measures; preprocessing re-references and keeps only [`ChannelKind::Eeg`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ChannelKind {
    Eeg,
    Eog,
    Ecg,
    Emg,
    Stim,
    Misc,
}

impl ChannelKind {
    /// Parses the channel type strings EEGLAB (`chanlocs.type`) and EDF labels use.
    /// Unknown or empty strings are EEG, as EEGLAB and MNE assume.
    pub fn from_type_str(s: &str) -> ChannelKind {
        match s.trim().to_ascii_lowercase().as_str() {
            "eog" | "heog" | "veog" => ChannelKind::Eog,
            "ecg" | "ekg" => ChannelKind::Ecg,
            "emg" => ChannelKind::Emg,
            "stim" | "trigger" | "status" => ChannelKind::Stim,
            "misc" | "resp" | "gsr" | "temp" => ChannelKind::Misc,
            _ => ChannelKind::Eeg,
        }
    }

    /// Guess from a channel name when the file carries no type (BrainVision, plain EDF):
    /// `EOG*`, `HEOG`, `VEOG` are EOG, `ECG*`/`EKG*` ECG, `EMG*` EMG, everything else EEG.
    pub fn from_name(name: &str) -> ChannelKind {
        let n = name.trim().to_ascii_uppercase();
        let n = n.strip_prefix("EEG ").unwrap_or(&n).to_string();
        if n.starts_with("EOG") || n == "HEOG" || n == "VEOG" || n.ends_with("EOG") {
            ChannelKind::Eog
        } else if n.starts_with("ECG") || n.starts_with("EKG") {
            ChannelKind::Ecg
        } else if n.starts_with("EMG") {
            ChannelKind::Emg
        } else if n == "STATUS" || n.starts_with("STI") || n == "TRIGGER" {
            ChannelKind::Stim
        } else {
            ChannelKind::Eeg
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            ChannelKind::Eeg => "eeg",
            ChannelKind::Eog => "eog",
            ChannelKind::Ecg => "ecg",
            ChannelKind::Emg => "emg",
            ChannelKind::Stim => "stim",
            ChannelKind::Misc => "misc",
        }
    }
}

/// One channel's identity. `unit` is the unit of the values in `Recording::data`
/// (`"uV"` for every voltage channel, since readers convert to microvolts).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Channel {
    pub name: String,
    pub kind: ChannelKind,
    pub unit: String,
}

/// A marker: `sample` is 0-based, `label` as written in the file (see [`normalize_label`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Event {
    pub sample: usize,
    pub label: String,
}

/// A continuous recording, whatever file it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    pub channels: Vec<Channel>,
    /// Sampling frequency in Hz.
    pub sfreq: f64,
    /// Channel-major samples: `data[c][t]`, every row `n_samples()` long.
    pub data: Vec<Vec<f32>>,
    /// Markers sorted by sample (stable: same-sample markers keep file order).
    pub events: Vec<Event>,
}

impl Recording {
    pub fn n_samples(&self) -> usize {
        self.data.first().map_or(0, Vec::len)
    }
    pub fn channel_names(&self) -> Vec<String> {
        self.channels.iter().map(|c| c.name.clone()).collect()
    }
}

/// Label comparison ignores whitespace: BrainVision writes `S  4`, EEGLAB imports keep that,
/// other tools write `S4`; they are the same marker.
pub fn normalize_label(label: &str) -> String {
    label.chars().filter(|c| !c.is_whitespace()).collect()
}

/// Reads any supported recording, dispatching on the extension (case-insensitive):
/// `.set` (EEGLAB), `.vhdr` (BrainVision), `.edf` (EDF/EDF+), `.bdf` (BDF/BDF+).
pub fn read_recording(path: &Path) -> Result<Recording, EegError> {
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).unwrap_or_default();
    match ext.as_str() {
        "set" => eeglab::read_set(path),
        "vhdr" => brainvision::read_vhdr(path),
        "edf" | "bdf" => edf::read_edf(path),
        _ => Err(EegError::UnknownExtension { path: path.to_path_buf() }),
    }
}

/// A summary of a recording for `make-paper eeg info` (JSON via serde, text via Display).
#[derive(Debug, Clone, Serialize)]
pub struct Info {
    pub path: String,
    pub channels: Vec<String>,
    /// Channel types, parallel to `channels`.
    pub channel_types: Vec<ChannelKind>,
    /// How many channels of each type.
    pub channel_type_counts: BTreeMap<String, usize>,
    pub sfreq: f64,
    pub n_samples: usize,
    pub duration_s: f64,
    /// Event counts by normalised label (`S  4` counted as `S4`).
    pub events: BTreeMap<String, usize>,
    pub n_events: usize,
}

/// Summarises a recording read from `path`.
pub fn info(rec: &Recording, path: &Path) -> Info {
    let mut events = BTreeMap::new();
    for e in &rec.events {
        *events.entry(normalize_label(&e.label)).or_insert(0) += 1;
    }
    let mut channel_type_counts = BTreeMap::new();
    for c in &rec.channels {
        *channel_type_counts.entry(c.kind.as_str().to_string()).or_insert(0) += 1;
    }
    let n_samples = rec.n_samples();
    Info {
        path: path.display().to_string(),
        channels: rec.channel_names(),
        channel_types: rec.channels.iter().map(|c| c.kind).collect(),
        channel_type_counts,
        sfreq: rec.sfreq,
        n_samples,
        duration_s: if rec.sfreq > 0.0 { n_samples as f64 / rec.sfreq } else { 0.0 },
        n_events: rec.events.len(),
        events,
    }
}

impl fmt::Display for Info {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "{}", self.path)?;
        let types: Vec<String> = self.channel_type_counts.iter().map(|(k, v)| format!("{v} {k}")).collect();
        writeln!(f, "  channels: {} ({})", self.channels.len(), types.join(", "))?;
        writeln!(f, "  names:    {}", self.channels.join(" "))?;
        writeln!(f, "  sfreq:    {} Hz", self.sfreq)?;
        let mins = (self.duration_s / 60.0).floor();
        let secs = self.duration_s - 60.0 * mins;
        writeln!(f, "  samples:  {} ({:.3} s = {}m{:06.3}s)", self.n_samples, self.duration_s, mins, secs)?;
        writeln!(f, "  events:   {}", self.n_events)?;
        for (label, n) in &self.events {
            writeln!(f, "    {label:<8} {n}")?;
        }
        Ok(())
    }
}

/// Sorts events by sample, keeping file order for ties (readers call this last).
pub(crate) fn sort_events(events: &mut [Event]) {
    events.sort_by_key(|e| e.sample);
}

/// Decodes header text that may be UTF-8 or Latin-1 (BrainVision writes `µ` either way).
pub(crate) fn decode_text(bytes: &[u8]) -> String {
    match std::str::from_utf8(bytes) {
        Ok(s) => s.to_string(),
        Err(_) => bytes.iter().map(|&b| b as char).collect(),
    }
}

/// Factor that converts a value in `unit` to microvolts; `None` for non-voltage units.
pub(crate) fn to_microvolts(unit: &str) -> Option<f64> {
    match unit.trim() {
        "" | "uV" | "µV" | "μV" | "microvolts" | "microV" => Some(1.0),
        "mV" => Some(1e3),
        "V" => Some(1e6),
        "nV" => Some(1e-3),
        _ => None,
    }
}
