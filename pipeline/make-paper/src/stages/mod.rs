//! Adapters that turn the stage-family crates (`eeg`, ...) into engine stages. Each stage's code
//! version is the digest of its family's sources, computed by `build.rs`, plus the stage's
//! `EXPLICIT_VERSION`: bump it by hand when results change for a reason the sources do not show
//! (a dependency upgrade, say).

pub mod dataset;
pub mod decoder;
pub mod metrics;
pub mod preprocess;
pub mod report;
pub mod rollout;

use engine::StageFailure;

/// Turns any displayable error into a stage failure with its context.
pub(crate) fn fail(context: impl std::fmt::Display, e: impl std::fmt::Display) -> StageFailure {
    format!("{context}: {e}").into()
}
