//! `make-paper eeg ...`: EEG files outside the pipeline.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Subcommand;

use crate::exit;

// The command line is parsed once: boxing the large variant would buy nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand)]
pub enum EegCommand {
    /// Channels, types, sampling rate, duration and event counts of a recording
    /// (EEGLAB .set, BrainVision .vhdr, EDF/EDF+/BDF/BDF+).
    Info {
        /// The recording: EEGLAB .set, BrainVision .vhdr, or EDF/EDF+/BDF/BDF+.
        file: PathBuf,
        /// Print a JSON object (channels, sfreq, n_samples, events, ...).
        #[arg(long)]
        json: bool,
    },
    /// Preprocess one recording as the pipeline does (MNE's definitions: FIR band-pass, FFT
    /// resampling, average reference, epochs at the feedback markers) into a Parquet epochs table.
    Preprocess {
        /// The recording: EEGLAB .set, BrainVision .vhdr, or EDF/EDF+/BDF/BDF+.
        file: PathBuf,
        /// The Parquet epochs table to write (schemas/epochs.arrow.json).
        #[arg(long, default_value = "epochs.parquet")]
        out: PathBuf,
        /// Subject name written into the table (default: the file name up to the first `_`).
        #[arg(long)]
        subject: Option<String>,
        /// High-pass edge in Hz (`none` to skip).
        #[arg(long, default_value = "1")]
        l_freq: String,
        /// Low-pass edge in Hz (`none` to skip).
        #[arg(long, default_value = "20")]
        h_freq: String,
        /// New sampling rate in Hz (`none` to keep the recording's).
        #[arg(long, default_value = "128")]
        resample: String,
        /// `average` (over EEG channels only) or `none`.
        #[arg(long, default_value = "average")]
        reference: String,
        /// Channels to treat as EOG (excluded from the reference and the table), comma-separated.
        #[arg(long, value_delimiter = ',')]
        eog: Vec<String>,
        /// Marker labels of the two classes.
        #[arg(long, default_value = "S4=correct,S6=error")]
        events: String,
        /// Epoch start, seconds from the marker.
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
        tmin: f64,
        /// Epoch end, seconds from the marker, inclusive as in MNE (127/128 gives 128 samples at 128 Hz).
        #[arg(long, default_value_t = 127.0 / 128.0, allow_negative_numbers = true)]
        tmax: f64,
        /// Baseline interval `A,B` in seconds (`none` for either end means the epoch's edge).
        #[arg(long)]
        baseline: Option<String>,
    },
}

fn optional_hz(flag: &str, text: &str) -> Result<Option<f64>> {
    if text.eq_ignore_ascii_case("none") {
        return Ok(None);
    }
    let value: f64 =
        text.parse().map_err(|_| anyhow::anyhow!("--{flag} {text}: expected a frequency in Hz or `none`"))?;
    anyhow::ensure!(value.is_finite() && value > 0.0, "--{flag} {text}: must be positive");
    Ok(Some(value))
}

/// What the HRI-ErrP markers mean, as the pipeline reads them (`--events` of `eeg preprocess`
/// and the preprocess stage take S4 and S6; the dataset's description names the rest).
const MARKER_MEANINGS: [(&str, &str); 3] = [
    ("S4", "feedback without error: an epoch labelled correct (0)"),
    ("S6", "feedback after a machine error: an epoch labelled error (1)"),
    ("other", "S1-S3, S5, S7-S9, R1-R3, FB1-3: trial structure, not epoched"),
];

fn event_map(text: &str) -> Result<eeg::preprocess::EventMap> {
    let mut map = eeg::preprocess::EventMap::default();
    for pair in text.split(',') {
        match pair.split_once('=') {
            Some((marker, "correct")) => map.correct = marker.trim().to_string(),
            Some((marker, "error")) => map.error = marker.trim().to_string(),
            _ => anyhow::bail!("--events {text}: expected MARKER=correct,MARKER=error (e.g. S4=correct,S6=error)"),
        }
    }
    Ok(map)
}

fn baseline(text: &str) -> Result<eeg::preprocess::Baseline> {
    let edge = |t: &str| -> Result<Option<f64>> {
        if t.trim().eq_ignore_ascii_case("none") {
            return Ok(None);
        }
        Ok(Some(
            t.trim()
                .parse()
                .map_err(|_| anyhow::anyhow!("--baseline {text}: `{t}` is not a time in seconds or `none`"))?,
        ))
    };
    let (a, b) =
        text.split_once(',').ok_or_else(|| anyhow::anyhow!("--baseline {text}: expected A,B (e.g. none,0)"))?;
    Ok(eeg::preprocess::Baseline { start: edge(a)?, end: edge(b)? })
}

pub fn run(command: EegCommand) -> Result<u8> {
    match command {
        EegCommand::Preprocess {
            file,
            out,
            subject,
            l_freq,
            h_freq,
            resample,
            reference,
            eog,
            events,
            tmin,
            tmax,
            baseline: base,
        } => {
            let params = eeg::preprocess::PreprocessParams {
                l_freq: optional_hz("l-freq", &l_freq)?,
                h_freq: optional_hz("h-freq", &h_freq)?,
                resample: optional_hz("resample", &resample)?,
                reference,
                tmin,
                tmax,
                baseline: base.as_deref().map(baseline).transpose()?,
                event_map: event_map(&events)?,
            };
            let mut recording = eeg::read_recording(&file).with_context(|| format!("reading {}", file.display()))?;
            for name in &eog {
                let channel = recording
                    .channels
                    .iter_mut()
                    .find(|c| c.name.eq_ignore_ascii_case(name))
                    .ok_or_else(|| anyhow::anyhow!("--eog {name}: {} has no such channel", file.display()))?;
                channel.kind = eeg::ChannelKind::Eog;
            }
            let stem = file.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_default();
            let subject = subject.unwrap_or_else(|| stem.split('_').next().unwrap_or(&stem).to_string());
            let epochs = eeg::preprocess::epochs_from_recording(&recording, &subject, &params)
                .with_context(|| format!("preprocessing {}", file.display()))?;
            eeg::preprocess::write_epochs_parquet(&epochs, &out)
                .with_context(|| format!("writing {}", out.display()))?;
            let errors = epochs.labels.iter().filter(|&&l| l == 1).count();
            outln!(
                "{}: {} epochs ({errors} error, {} correct), {} channels x {} samples at {} Hz -> {}",
                file.display(),
                epochs.labels.len(),
                epochs.labels.len() - errors,
                epochs.channels.len(),
                epochs.n_times,
                epochs.sfreq,
                out.display()
            );
            Ok(exit::OK)
        }
        EegCommand::Info { file, json } => {
            let recording = eeg::read_recording(&file).with_context(|| format!("reading {}", file.display()))?;
            let info = eeg::info(&recording, &file);
            if json {
                let mut value = serde_json::to_value(&info)?;
                value["marker_meanings"] =
                    serde_json::json!(MARKER_MEANINGS.iter().copied().collect::<std::collections::BTreeMap<_, _>>());
                outln!("{}", serde_json::to_string_pretty(&value)?);
            } else {
                out!("{info}");
                outln!("markers (HRI-ErrP):");
                for (marker, meaning) in MARKER_MEANINGS {
                    outln!("  {marker:<6} {meaning}");
                }
            }
            Ok(exit::OK)
        }
    }
}
