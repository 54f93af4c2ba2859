//! Adapters that turn the stage-family crates (`eeg`, ...) into engine stages. Each stage's code
//! version is its family's [`SourceVersion`] (computed by `build.rs` with the `code-version`
//! crate: source tokens, embedded files, build settings, locked dependency versions), plus the
//! stage's `EXPLICIT_VERSION`: bump it by hand when results change for a reason none of those
//! show. Each adapter is declared in `stages.toml` and registered in [`adapters`].

pub mod dataset;
pub mod decoder;
pub mod metrics;
pub mod preprocess;
pub mod report;
pub mod rollout;

use std::sync::Arc;

use engine::{CodeVersion, Stage, StageFailure};

use crate::pipeline::DatasetSource;
use crate::profile::Profile;

/// A stage's adapter, with a check of an instance's parameters against the type it reads
/// them as, so that parameters it cannot read fail `plan`, not a run hours later.
pub struct Adapter {
    pub stage: Arc<dyn Stage>,
    pub check_params: fn(&serde_json::Value) -> Result<(), serde_json::Error>,
}

fn adapter<P: serde::de::DeserializeOwned>(stage: impl Stage + 'static) -> Adapter {
    Adapter { stage: Arc::new(stage), check_params: |params| P::deserialize(params).map(drop) }
}

/// Every stage's adapter, one per stage of `stages.toml`.
pub fn adapters(profile: &Profile, source: &DatasetSource) -> Vec<Adapter> {
    let import_root = match source {
        DatasetSource::Directory(dir) => Some(dir.clone()),
        DatasetSource::Synthetic => None,
    };
    vec![
        adapter::<dataset::DatasetParams>(dataset::Dataset { import_root }),
        adapter::<preprocess::PreprocessInstance>(preprocess::Preprocess),
        adapter::<decoder::DecoderInstance>(decoder::Decoder { threads: profile.decoder.threads }),
        adapter::<rollout::RolloutInstance>(rollout::Rollout),
        adapter::<metrics::MetricsInstance>(metrics::Metrics),
        adapter::<report::ReportInstance>(report::Report),
    ]
}

/// A family's code version as the build script computed it.
pub(crate) struct SourceVersion {
    pub digest: &'static str,
    /// Part (a file, `dependency NAME`) -> its digest or locked versions.
    pub parts: &'static [(&'static str, &'static str)],
}

impl SourceVersion {
    pub fn code_version(&self, explicit: u32) -> CodeVersion {
        CodeVersion::new(self.digest, explicit).with_parts(self.parts.iter().copied())
    }
}

/// One constant per family: `versions::ROLLOUT`, ...
pub(crate) mod versions {
    use super::SourceVersion;
    include!(concat!(env!("OUT_DIR"), "/code_versions.rs"));
}

/// The instruction-set path that the decoder's and the agent's kernels take (the `simd`
/// crate: the CPU's best, or lower with `MAKE_PAPER_SIMD`). No test proves that the paths give
/// the same bits, so an artifact computed on one is not reused on another.
pub(crate) fn simd_platform() -> &'static str {
    simd::level().platform()
}

/// Turns any displayable error into a stage failure with its context.
pub(crate) fn fail(context: impl std::fmt::Display, e: impl std::fmt::Display) -> StageFailure {
    format!("{context}: {e}").into()
}
