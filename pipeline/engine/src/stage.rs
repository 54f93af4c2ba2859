//! What a stage is: a name, a code version and a run function that writes files into a staging
//! directory. The engine never looks inside the files.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::AtomicUsize;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::error::StageFailure;
use crate::hash::Digest;

/// The version of a stage's code: a digest of what its results depend on, computed at build
/// time (so an edit that can change a result reruns it, and a comment does not), plus an
/// explicit number for deliberate bumps, plus the instruction-set path the stage's kernels
/// take on this machine where they are not proven to give the same bits on every path.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CodeVersion {
    /// Hex digest of the stage's sources (and whatever else the application counts).
    pub source: String,
    /// Bumped by hand when results change for a reason the sources do not show.
    pub explicit: u32,
    /// e.g. `x86_64-avx512`: part of the key when not empty.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub platform: String,
    /// What `source` is computed from, part by part (a file and its digest, a dependency and
    /// its version), so that `why` can name what changed. Not hashed again: `source` covers it.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub parts: BTreeMap<String, String>,
}

/// Two versions are the same code when what the key holds is the same.
impl PartialEq for CodeVersion {
    fn eq(&self, other: &Self) -> bool {
        self.source == other.source && self.explicit == other.explicit && self.platform == other.platform
    }
}

impl Eq for CodeVersion {}

impl CodeVersion {
    pub fn new(source: &str, explicit: u32) -> CodeVersion {
        CodeVersion { source: source.to_string(), explicit, platform: String::new(), parts: BTreeMap::new() }
    }

    pub fn with_platform(mut self, platform: &str) -> CodeVersion {
        self.platform = platform.to_string();
        self
    }

    pub fn with_parts<'a>(mut self, parts: impl IntoIterator<Item = (&'a str, &'a str)>) -> CodeVersion {
        self.parts = parts.into_iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
        self
    }

    /// `v1+3f2a1b2c3d4e` (`v1+3f2a1b2c3d4e@x86_64-avx2`): the explicit version, the start of
    /// the source digest and the platform.
    pub fn label(&self) -> String {
        let mut label = format!("v{}+{}", self.explicit, &self.source[..self.source.len().min(12)]);
        if !self.platform.is_empty() {
            label = format!("{label}@{}", self.platform);
        }
        label
    }

    /// What differs from `before`, part by part: `agent/src/sac.rs`, `dependency rand
    /// 0.8.5 -> 0.9.0`, `platform x86_64-avx2 -> x86_64-avx512`. Empty when `before` recorded
    /// no parts (older manifests) and the platform is the same.
    pub fn changed_parts(&self, before: &CodeVersion) -> Vec<String> {
        let mut out = Vec::new();
        if self.platform != before.platform {
            out.push(format!("platform {} -> {}", or_none(&before.platform), or_none(&self.platform)));
        }
        if before.parts.is_empty() {
            return out;
        }
        for (part, now) in &self.parts {
            match before.parts.get(part) {
                None => out.push(format!("{part} (new)")),
                Some(old) if old != now && part.starts_with("dependency ") => {
                    out.push(format!("{part} {old} -> {now}{}", version_delta(old, now)))
                }
                Some(old) if old != now => out.push(part.clone()),
                Some(_) => {}
            }
        }
        for part in before.parts.keys().filter(|p| !self.parts.contains_key(*p)) {
            out.push(format!("{part} (gone)"));
        }
        out
    }
}

/// For a dependency locked at several versions, which versions came and went:
/// ` (+0.10.4)` for `0.12.2 -> 0.10.4 0.12.2`; empty when each side is one version.
fn version_delta(old: &str, now: &str) -> String {
    let (old, now): (BTreeSet<&str>, BTreeSet<&str>) = (old.split(' ').collect(), now.split(' ').collect());
    if old.len() <= 1 && now.len() <= 1 {
        return String::new();
    }
    let added = now.difference(&old).map(|v| format!("+{v}"));
    let removed = old.difference(&now).map(|v| format!("-{v}"));
    format!(" ({})", added.chain(removed).collect::<Vec<_>>().join(", "))
}

fn or_none(s: &str) -> &str {
    if s.is_empty() { "none" } else { s }
}

/// One kind of step in the pipeline (`preprocess`, `decoder`, ...). An instance of it is the stage
/// plus parameters and inputs: see [`crate::graph::InstanceSpec`].
pub trait Stage: Send + Sync {
    /// Short and stable: it is part of every key and every identity (`preprocess[s02]`).
    fn name(&self) -> &str;
    fn code_version(&self) -> CodeVersion;
    /// Writes the instance's outputs into `ctx.out_dir()`. Anything left there when it returns
    /// `Ok` becomes the artifact; on `Err` (or a panic) nothing is kept but the log.
    fn run(&self, ctx: &RunContext) -> Result<(), StageFailure>;
}

/// A committed upstream artifact, as a running stage sees it.
#[derive(Clone, Debug)]
pub struct InputArtifact {
    pub identity: String,
    pub key: Digest,
    /// The directory holding the upstream instance's output files.
    pub dir: PathBuf,
}

impl InputArtifact {
    pub fn file(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }
}

/// Reports a running instance's progress to whoever draws it (a progress bar, or nothing).
pub trait ProgressSink: Send + Sync {
    fn set(&self, position: u64, length: u64);
    fn message(&self, text: &str);
}

/// A sink that draws nothing (batch jobs, replays).
pub struct NoProgress;
impl ProgressSink for NoProgress {
    fn set(&self, _: u64, _: u64) {}
    fn message(&self, _: &str) {}
}

/// Everything a stage's `run` may touch: its parameters, its inputs, where to write, and a log.
pub struct RunContext<'a> {
    pub(crate) identity: &'a str,
    pub(crate) params: &'a Value,
    pub(crate) inputs: BTreeMap<String, InputArtifact>,
    pub(crate) out_dir: PathBuf,
    pub(crate) resume_dir: Option<PathBuf>,
    pub(crate) log: Mutex<Option<File>>,
    pub(crate) progress: &'a dyn ProgressSink,
    pub(crate) stop: &'a AtomicUsize,
}

/// The stop flag of a context outside any run: never set.
static NEVER_STOPPED: AtomicUsize = AtomicUsize::new(0);

impl<'a> RunContext<'a> {
    /// A context outside any store, for unit tests of a stage and for `replay`-like tools.
    pub fn detached(
        identity: &'a str,
        params: &'a Value,
        inputs: BTreeMap<String, InputArtifact>,
        out_dir: PathBuf,
        log: Option<File>,
    ) -> RunContext<'a> {
        RunContext {
            identity,
            params,
            inputs,
            out_dir,
            resume_dir: None,
            log: Mutex::new(log),
            progress: &NoProgress,
            stop: &NEVER_STOPPED,
        }
    }

    /// The same context with a directory for checkpoints (see [`RunContext::resume_dir`]).
    pub fn with_resume_dir(mut self, dir: PathBuf) -> RunContext<'a> {
        self.resume_dir = Some(dir);
        self
    }

    pub fn identity(&self) -> &str {
        self.identity
    }

    /// The instance's parameters as the stage's own typed struct.
    pub fn params<T: DeserializeOwned>(&self) -> Result<T, StageFailure> {
        serde_json::from_value(self.params.clone())
            .map_err(|e| format!("{}: parameters do not match the stage: {e}", self.identity).into())
    }

    pub fn out_dir(&self) -> &Path {
        &self.out_dir
    }

    /// A directory, private to this instance's key, that survives a crash or a failed attempt
    /// and is removed when the instance commits: a long stage saves checkpoints here and the
    /// next attempt continues from them. `None` outside a store (replays, unit tests): run
    /// from the start. What a stage writes here must not change its outputs.
    pub fn resume_dir(&self) -> Option<&Path> {
        self.resume_dir.as_deref()
    }

    pub fn input(&self, role: &str) -> Result<&InputArtifact, StageFailure> {
        self.inputs.get(role).ok_or_else(|| format!("{}: no input called `{role}`", self.identity).into())
    }

    /// Inputs whose role starts with `prefix`, in role order (for example every `epochs/...`).
    pub fn inputs_with_prefix<'s>(
        &'s self,
        prefix: &'s str,
    ) -> impl Iterator<Item = (&'s str, &'s InputArtifact)> + 's {
        self.inputs.iter().filter(move |(role, _)| role.starts_with(prefix)).map(|(r, a)| (r.as_str(), a))
    }

    /// Appends a line to the instance's log (kept in the store beside its outputs).
    pub fn log(&self, line: impl AsRef<str>) {
        if let Ok(mut guard) = self.log.lock()
            && let Some(file) = guard.as_mut()
        {
            let _ = writeln!(file, "{}", line.as_ref());
        }
    }

    /// Whether the run was asked to stop (Ctrl-C, SIGTERM). A long stage that can continue
    /// later (from a checkpoint in [`RunContext::resume_dir`]) ends early and fails; a short
    /// one may ignore it and finish.
    pub fn stop_requested(&self) -> bool {
        self.stop.load(std::sync::atomic::Ordering::SeqCst) != 0
    }

    pub fn progress(&self, position: u64, length: u64) {
        self.progress.set(position, length);
    }

    pub fn progress_message(&self, text: &str) {
        self.progress.message(text);
    }
}
