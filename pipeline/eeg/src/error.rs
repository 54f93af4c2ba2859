//! One error type for the whole crate. Every variant that concerns a file names it, so a user
//! who points the pipeline at a broken recording learns which file and what is wrong.

use std::path::PathBuf;

/// Everything that can go wrong while reading, generating or preprocessing EEG.
#[derive(Debug, thiserror::Error)]
pub enum EegError {
    /// The operating system refused a read or write.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The file exists but its bytes do not follow the format it claims (or we expected).
    #[error("{path}: {format}: {message}")]
    Format { path: PathBuf, format: &'static str, message: String },
    /// A well-formed file uses a feature this crate does not read (MAT v7.3, ASCII BrainVision...).
    #[error("{path}: unsupported {format}: {message}")]
    Unsupported { path: PathBuf, format: &'static str, message: String },
    /// The file's extension names no format we know.
    #[error("{path}: unknown recording format (expected .set, .vhdr, .edf or .bdf)")]
    UnknownExtension { path: PathBuf },
    /// Parameters (synthetic generator, preprocessing) that cannot work.
    #[error("invalid parameters: {0}")]
    Params(String),
    /// Preprocessing could not produce what was asked from this recording.
    #[error("preprocessing {subject}: {message}")]
    Preprocess { subject: String, message: String },
    /// Parquet / Arrow failures while writing or reading the epochs table.
    #[error("{path}: epochs table: {message}")]
    Table { path: PathBuf, message: String },
}

impl EegError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        EegError::Io { path: path.into(), source }
    }
    pub(crate) fn format(path: impl Into<PathBuf>, format: &'static str, message: impl Into<String>) -> Self {
        EegError::Format { path: path.into(), format, message: message.into() }
    }
    pub(crate) fn unsupported(path: impl Into<PathBuf>, format: &'static str, message: impl Into<String>) -> Self {
        EegError::Unsupported { path: path.into(), format, message: message.into() }
    }
}
