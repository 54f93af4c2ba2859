//! The engine's typed errors. The CLI adds context with anyhow; nothing here panics on bad input.

use std::path::PathBuf;

/// Everything that can go wrong in the engine itself (not inside a stage: see [`StageFailure`]).
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not a valid manifest: {message}")]
    BadManifest { path: PathBuf, message: String },
    #[error("parameters of {identity} cannot be serialised as JSON: {message}")]
    BadParams { identity: String, message: String },
    #[error("{identity}: input `{role}` refers to an instance that is not in the graph")]
    UnknownInput { identity: String, role: String },
    #[error("two instances are both called {identity}; identities must be unique within a graph")]
    DuplicateIdentity { identity: String },
    #[error("no instance matches `{query}`{hint}")]
    NotFound { query: String, hint: String },
    #[error("slurm: {message}")]
    Slurm { message: String },
    /// An option that cannot go into a batch script as it is; `value` is shown escaped, so the
    /// message itself prints on one line.
    #[error("{option} {value:?}: {reason}")]
    SlurmOption { option: String, value: String, reason: String },
    #[error("`{query}` is ambiguous: it matches {candidates}")]
    Ambiguous { query: String, candidates: String },
    /// A selection pattern (`--only`) that matches no instance, with the identities nearest to
    /// matching it, so a typo is answered with what was probably meant.
    #[error("`{pattern}` matches no instance{}", closest_hint(.closest))]
    NoMatch { pattern: String, closest: Vec<String> },
    /// An instance refused on its way to or from a remote: it names the file and why.
    #[error("{what}")]
    CorruptTransfer { what: String },
    /// A remote that could not be read (a network or server error), named with the URL.
    #[error("{what}")]
    Remote { what: String },
    #[error("node {id} is not in this graph of {len} instances")]
    NoSuchNode { id: usize, len: usize },
}

fn closest_hint(closest: &[String]) -> String {
    if closest.is_empty() { String::new() } else { format!("; the closest: {}", closest.join(", ")) }
}

impl EngineError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        EngineError::Io { path: path.into(), source }
    }
}

/// What to do about the storage fault behind an error, recognised by the "(os error N)" that
/// ends the text of an operating-system error at whatever layer it was wrapped: the user is
/// told what to do about the disk, not only which call failed.
pub fn storage_fault_hint(error: &str) -> Option<&'static str> {
    if error.contains("(os error 28)") || error.contains("(os error 122)") {
        Some("the disk is full (or over quota): free space and run again; finished instances are kept")
    } else if error.contains("(os error 30)") {
        Some("the store is on a read-only file system: pass a writable --store")
    } else if error.contains("(os error 13)") {
        Some("permission denied: this user cannot write into the store or read an input")
    } else {
        None
    }
}

/// Why a stage's run failed: any error the stage returns, or a panic caught by the executor.
pub type StageFailure = Box<dyn std::error::Error + Send + Sync + 'static>;

pub type Result<T, E = EngineError> = std::result::Result<T, E>;

/// Adds the path to an `io::Error`, the one context every file error needs.
pub(crate) trait IoContext<T> {
    fn at(self, path: impl Into<PathBuf>) -> Result<T>;
}

impl<T> IoContext<T> for std::io::Result<T> {
    fn at(self, path: impl Into<PathBuf>) -> Result<T> {
        self.map_err(|e| EngineError::io(path, e))
    }
}
