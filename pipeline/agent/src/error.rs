//! The crate's one error type: every fallible entry point returns it, nothing in the public
//! API panics on bad input.

use std::path::PathBuf;

/// What went wrong, with enough context (value, file, expectation) to fix it.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// A configuration value out of range.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// An input of the wrong length or with a non-finite value.
    #[error("bad input: {0}")]
    Input(String),
    /// A checkpoint that cannot be written or is not one of ours (missing tensor, bad shape,
    /// bad metadata).
    #[error("checkpoint {}: {reason}", path.display())]
    Checkpoint { path: PathBuf, reason: String },
    /// A file could not be read or written.
    #[error("cannot access {}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A tensor operation failed (only on storage that is not CPU f32, which this crate never
    /// creates).
    #[error("tensor computation: {0}")]
    Candle(#[from] candle_core::Error),
    /// The robot environment could not be built.
    #[error("robot environment: {0}")]
    Robot(#[from] robot::RobotError),
    /// The rollout's MCAP log could not be written.
    #[error("rollout log {}: {reason}", path.display())]
    Log { path: PathBuf, reason: String },
    /// The run was stopped on request after the checkpoint of this step (see
    /// [`crate::rollout::RunEvent`]); running it again with the same directory continues it.
    #[error("stopped on request after step {timestep}, where it checkpointed: the next run continues from there")]
    Interrupted { timestep: u64 },
    /// An environment name that [`crate::bench_training`] does not know.
    #[error("unknown environment {0:?}: expected \"pendulum\" or \"lift-place\"")]
    UnknownEnv(String),
}
