//! `preprocess[sXX]`: raw recording -> epochs table (Parquet), with MNE-Python's definitions
//! (band-pass, resampling, average reference, epochs at the feedback markers).

use engine::{CodeVersion, RunContext, Stage, StageFailure};
use serde::{Deserialize, Serialize};

use super::fail;

/// Bumped by hand when results change for a reason the sources do not show.
const EXPLICIT_VERSION: u32 = 1;
pub const NAME: &str = "preprocess";
/// The epochs table every decoder reads; its schema is `schemas/epochs.arrow.json`.
pub const EPOCHS_FILE: &str = "epochs.parquet";
/// Counts and channel list, for `inspect` and the report.
pub const SUMMARY_FILE: &str = "summary.json";

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PreprocessInstance {
    pub subject: String,
    pub preprocess: eeg::preprocess::PreprocessParams,
}

pub struct Preprocess;

impl Stage for Preprocess {
    fn name(&self) -> &str {
        NAME
    }

    fn code_version(&self) -> CodeVersion {
        super::versions::PREPROCESS.code_version(EXPLICIT_VERSION)
    }

    fn run(&self, ctx: &RunContext) -> Result<(), StageFailure> {
        let p: PreprocessInstance = ctx.params()?;
        let raw = ctx.input("raw")?;
        let set = raw.file(&format!("{}_robot.set", p.subject));
        ctx.progress_message("reading");
        let recording = eeg::read_recording(&set).map_err(|e| fail(&p.subject, e))?;
        ctx.log(format!(
            "read {}: {} channels, {} samples at {} Hz",
            set.display(),
            recording.channels.len(),
            recording.n_samples(),
            recording.sfreq
        ));
        ctx.progress_message("filtering, resampling, epoching");
        let epochs = eeg::preprocess::epochs_from_recording(&recording, &p.subject, &p.preprocess)
            .map_err(|e| fail(&p.subject, e))?;
        let errors = epochs.labels.iter().filter(|&&l| l == 1).count();
        let summary = serde_json::json!({
            "subject": p.subject,
            "epochs": epochs.labels.len(),
            "error_epochs": errors,
            "correct_epochs": epochs.labels.len() - errors,
            "channels": epochs.channels,
            "sfreq": epochs.sfreq,
            "n_times": epochs.n_times,
            "tmin": epochs.tmin,
        });
        ctx.log(format!("{} epochs ({errors} error)", epochs.labels.len()));
        eeg::preprocess::write_epochs_parquet(&epochs, &ctx.out_dir().join(EPOCHS_FILE))
            .map_err(|e| fail(&p.subject, e))?;
        std::fs::write(ctx.out_dir().join(SUMMARY_FILE), serde_json::to_string_pretty(&summary)? + "\n")?;
        Ok(())
    }
}
