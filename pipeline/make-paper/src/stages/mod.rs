//! Adapters that turn the stage-family crates (`eeg`, ...) into engine stages. Each stage's code
//! version is the digest of its family's sources, computed by `build.rs`.

pub mod dataset;
pub mod decoder;
pub mod preprocess;

use engine::StageFailure;

/// The explicit part of every stage's code version: bump a stage's constant by hand when its
/// results change for a reason its sources do not show (a dependency upgrade, say).
pub(crate) const fn explicit_version(v: u32) -> u32 {
    v
}

/// Turns any displayable error into a stage failure with its context.
pub(crate) fn fail(context: impl std::fmt::Display, e: impl std::fmt::Display) -> StageFailure {
    format!("{context}: {e}").into()
}
