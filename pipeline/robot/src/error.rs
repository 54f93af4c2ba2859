//! The crate's one error type: every fallible entry point returns it, nothing panics on bad input.

use std::path::PathBuf;

/// What went wrong, with enough context (file, field, expectation) to fix it.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    /// A layout file could not be read from disk.
    #[error("cannot read layout file {path}: {source}")]
    LayoutRead {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A layout file is not the TOML we expect (missing key, wrong type, bad syntax).
    #[error("layout {origin}: expected the keys of datasets/robot/layout.toml: {message}")]
    LayoutParse { origin: String, message: String },
    /// A layout parsed but describes an impossible scene.
    #[error("layout {origin}: {message}")]
    LayoutInvalid { origin: String, message: String },
    /// A configuration value out of range.
    #[error("invalid environment config: {0}")]
    Config(String),
    /// An unknown task name.
    #[error("unknown task {0:?}: expected \"reach\" or \"lift-place\"")]
    UnknownTask(String),
    /// An unknown arm model name.
    #[error("unknown arm {0:?}: expected \"kinematic\" or \"dynamic\"")]
    UnknownArm(String),
    /// An unknown policy name.
    #[error("unknown policy {0:?}: expected \"scripted\", \"straight\" or \"random\"")]
    UnknownPolicy(String),
    /// Writing the recording failed.
    #[error("cannot write {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The MCAP library refused a record.
    #[error("mcap: {0}")]
    Mcap(#[from] mcap::McapError),
    /// A message could not be serialised.
    #[error("json: {0}")]
    Json(#[from] serde_json::Error),
}
