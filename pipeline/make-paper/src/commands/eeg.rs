//! `make-paper eeg ...`: EEG files outside the pipeline.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Subcommand;

use crate::exit;

#[derive(Subcommand)]
pub enum EegCommand {
    /// Channels, types, sampling rate, duration and event counts of a recording
    /// (EEGLAB .set, BrainVision .vhdr, EDF/EDF+/BDF/BDF+).
    Info {
        file: PathBuf,
        /// Print a JSON object (channels, sfreq, n_samples, events, ...).
        #[arg(long)]
        json: bool,
    },
}

pub fn run(command: EegCommand) -> Result<u8> {
    match command {
        EegCommand::Info { file, json } => {
            let recording = eeg::read_recording(&file).with_context(|| format!("reading {}", file.display()))?;
            let info = eeg::info(&recording, &file);
            if json {
                println!("{}", serde_json::to_string_pretty(&info)?);
            } else {
                print!("{info}");
            }
            Ok(exit::OK)
        }
    }
}
