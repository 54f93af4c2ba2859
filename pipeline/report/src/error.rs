//! Typed errors. Every variant names the file (or output) it is about and what is wrong with it,
//! so a failed `metrics[...]` or `report` stage says which rollout log to look at and why.

use std::path::PathBuf;

/// Everything that can go wrong while turning rollout logs into metrics and the report.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },

    #[error("{}: not a readable MCAP file: {source}", path.display())]
    Mcap { path: PathBuf, source: mcap::McapError },

    #[error("{}: no message on topic {topic}", path.display())]
    MissingTopic { path: PathBuf, topic: &'static str },

    #[error("{}: topic {topic} has message encoding {found:?}, expected \"json\"", path.display())]
    Encoding { path: PathBuf, topic: String, found: String },

    #[error("{}: bad JSON at message {index} (0-based) of topic {topic}: {source}", path.display())]
    BadJson { path: PathBuf, topic: &'static str, index: usize, source: serde_json::Error },

    #[error("{}: {count} messages on /rl/run, expected exactly one", path.display())]
    RunCount { path: PathBuf, count: usize },

    #[error("{}: no final evaluation (no /rl/eval message with final = true)", path.display())]
    NoFinalEvaluation { path: PathBuf },

    #[error("{}: {count} final evaluations (final = true on /rl/eval), expected exactly one", path.display())]
    ManyFinalEvaluations { path: PathBuf, count: usize },

    #[error("{}: {what}", path.display())]
    Invalid { path: PathBuf, what: String },

    #[error("{}: polars: {source}", path.display())]
    Polars { path: PathBuf, source: polars::error::PolarsError },

    #[error("{}: does not match schemas/{table}.arrow.json: {what}", path.display())]
    SchemaMismatch { path: PathBuf, table: String, what: String },

    #[error("{}: bad run.json: {source}", path.display())]
    RunJson { path: PathBuf, source: serde_json::Error },

    #[error("schema file {table}.arrow.json: {what}")]
    Schema { table: String, what: String },

    #[error("{}: drawing failed: {what}", path.display())]
    Plot { path: PathBuf, what: String },
}

impl ReportError {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        ReportError::Io { path: path.into(), source }
    }

    /// A polars error while handling `path`.
    pub fn polars(path: impl Into<PathBuf>, source: polars::error::PolarsError) -> Self {
        ReportError::Polars { path: path.into(), source }
    }

    /// Something in `path` that is readable but wrong.
    pub fn invalid(path: impl Into<PathBuf>, what: impl Into<String>) -> Self {
        ReportError::Invalid { path: path.into(), what: what.into() }
    }
}
