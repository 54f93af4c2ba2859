//! The make-paper engine: content-hashed stage instances, an artifact store that never holds a
//! half-written artifact, a planner that says why each instance runs, and executors.
//!
//! It knows nothing of EEG, decoders or robots: an application describes its stages with the
//! [`Stage`] trait, expands its configuration into a [`Graph`] of instances, and hands that to
//! [`plan()`] and [`run_local`].

pub mod dag;
pub mod diff;
pub mod error;
pub mod exec;
pub mod graph;
pub mod hash;
pub mod manifest;
pub mod plan;
pub mod remote;
pub mod replay;
pub mod select;
pub mod slurm;
pub mod stage;
pub mod store;

pub use dag::StageGraph;
pub use diff::{DiffEntry, InstanceSet, diff, instances_of_graph, instances_of_store};
pub use error::{EngineError, Result, StageFailure, storage_fault_hint};
pub use exec::{Outcome, RunOptions, RunReport, run_instance, run_local};
pub use graph::{Graph, InstanceSpec, KeyParts, Node, NodeId, identity_of};
pub use hash::{Digest, canonical_json, hash_file};
pub use manifest::Manifest;
pub use plan::{Change, Decision, PlanItem, compare, compare_parts, plan};
pub use remote::{DirRemote, Remote, Transfer, WritableRemote, pull, push};
pub use replay::{DifferingFile, FileDifference, ReplayResult, replay};
pub use select::{MIN_KEY_PREFIX, glob_match, select};
pub use slurm::{SlurmOptions, run_slurm};
pub use stage::{CodeVersion, InputArtifact, NoProgress, ProgressSink, RunContext, Stage};
pub use store::{Corruption, DEFAULT_STORE_DIR, Store};
