//! Checkpoints of a rollout: what [`crate::rollout::run`] saves every so often, at the end of
//! an episode, so that a run killed midway continues where it was and ends with the same
//! bytes as a run that was never interrupted.
//!
//! ```text
//! DIR/state.json             where the run stands; written last, by an atomic rename
//! DIR/agent-<n>.safetensors  the agent at checkpoint n (`Sac::save`: networks, Adam,
//!                            replay buffer, generator)
//! DIR/log-<n>.mcap           the log's messages between checkpoints n-1 and n, a finished
//!                            MCAP each; the final log is the segments copied into one file
//!                            (or segment 0 itself, moved, when the run never checkpointed)
//! ```
//!
//! A file that `state.json` does not name comes from an attempt that died between two
//! checkpoints; it is removed when the run resumes. The checkpoint is taken at an episode's
//! end, when no transition waits for delayed feedback, so the environment's state is its
//! next reset seed and nothing else.

use std::fs;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::feedback::SamplerState;
use crate::log::RolloutLog;
use crate::{AgentError, Sac};

const FORMAT: &str = "make-paper/rollout-checkpoint";
const VERSION: u32 = 1;
const STATE: &str = "state.json";

/// Where and how often a run checkpoints.
#[derive(Debug, Clone)]
pub struct Resume {
    /// A directory private to this run (the engine gives each instance key its own).
    pub dir: PathBuf,
    /// Wall-clock time between checkpoints; zero checkpoints at every episode's end.
    pub every: Duration,
}

/// How far a run has got: the loop's own variables at a checkpoint.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Position {
    /// The last training step taken.
    pub timestep: u64,
    /// The episode that starts next.
    pub episode: u64,
    /// `(timestep, mean env return)` of the evaluations so far.
    pub evaluations: Vec<(u64, f64)>,
    /// Sequence number of the last log message.
    pub sequence: u32,
    /// Finished log segments: `log-0.mcap` .. `log-<segments - 1>.mcap`.
    pub segments: usize,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct State {
    format: String,
    version: u32,
    /// The run's identity and configuration as JSON: a directory of another run is refused.
    run: String,
    position: Position,
    sampler: Option<SamplerState>,
}

/// What a resumed run continues from.
pub(crate) struct Restored {
    pub position: Position,
    pub sampler: Option<SamplerState>,
    pub agent: Sac,
}

pub(crate) struct Checkpointer {
    dir: PathBuf,
    every: Duration,
    last: Instant,
    run: String,
}

impl Checkpointer {
    pub fn open(resume: &Resume, run: String) -> Result<Checkpointer, AgentError> {
        fs::create_dir_all(&resume.dir).map_err(|source| AgentError::Io { path: resume.dir.clone(), source })?;
        Ok(Checkpointer { dir: resume.dir.clone(), every: resume.every, last: Instant::now(), run })
    }

    pub fn segment(&self, n: usize) -> PathBuf {
        self.dir.join(format!("log-{n}.mcap"))
    }

    fn agent(&self, n: usize) -> PathBuf {
        self.dir.join(format!("agent-{n}.safetensors"))
    }

    /// Whether the interval has passed since the last checkpoint (or the start).
    pub fn due(&self) -> bool {
        self.last.elapsed() >= self.every
    }

    /// The saved checkpoint, if there is one. `Err` names why one that is there cannot be
    /// used (the caller discards it and starts over).
    pub fn load(&self) -> Result<Option<Restored>, String> {
        let path = self.dir.join(STATE);
        let text = match fs::read_to_string(&path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(format!("{}: {e}", path.display())),
        };
        let state: State = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        if state.format != FORMAT || state.version != VERSION {
            return Err(format!(
                "{}: format {} version {}, expected {FORMAT} version {VERSION}",
                path.display(),
                state.format,
                state.version
            ));
        }
        if state.run != self.run {
            return Err(format!("{}: saved by another run or configuration", path.display()));
        }
        let n = state.position.segments;
        if n == 0 {
            return Err(format!("{}: names no log segment", path.display()));
        }
        let agent = Sac::load(&self.agent(n - 1)).map_err(|e| e.to_string())?;
        for k in 0..n {
            if !self.segment(k).is_file() {
                return Err(format!("{} is missing", self.segment(k).display()));
            }
        }
        self.remove_unnamed(n)?;
        Ok(Some(Restored { position: state.position, sampler: state.sampler, agent }))
    }

    /// Saves checkpoint `position.segments - 1`: the agent, then the state that names it.
    /// The segment it names must be finished already.
    pub fn save(&mut self, position: Position, sampler: Option<SamplerState>, agent: &Sac) -> Result<(), AgentError> {
        let n = position.segments;
        let agent_path = self.agent(n - 1);
        agent.save(&agent_path)?;
        sync(&agent_path)?;
        let state = State { format: FORMAT.into(), version: VERSION, run: self.run.clone(), position, sampler };
        let json = serde_json::to_vec_pretty(&state)
            .map_err(|e| AgentError::Checkpoint { path: self.dir.join(STATE), reason: e.to_string() })?;
        let tmp = self.dir.join(format!("{STATE}.tmp"));
        fs::write(&tmp, json).map_err(|source| AgentError::Io { path: tmp.clone(), source })?;
        sync(&tmp)?;
        let path = self.dir.join(STATE);
        fs::rename(&tmp, &path).map_err(|source| AgentError::Io { path, source })?;
        if n >= 2 {
            let old = self.agent(n - 2);
            fs::remove_file(&old).map_err(|source| AgentError::Io { path: old, source })?;
        }
        self.last = Instant::now();
        Ok(())
    }

    /// Writes the whole log to `out` from segments `0..=last`. A run that never checkpointed
    /// has one segment, which is the whole log already: it is moved, not copied.
    pub fn assemble_log(&self, last: usize, out: &Path, control_dt: f64) -> Result<(), AgentError> {
        if last == 0 && fs::rename(self.segment(0), out).is_ok() {
            return Ok(());
        }
        let mut whole = RolloutLog::create(out, control_dt)?;
        for k in 0..=last {
            whole.append(&self.segment(k))?;
        }
        whole.finish()
    }

    /// Removes everything in the directory (a checkpoint that cannot be used).
    pub fn discard(&self) -> Result<(), AgentError> {
        for entry in fs::read_dir(&self.dir).map_err(|source| AgentError::Io { path: self.dir.clone(), source })? {
            let path = entry.map_err(|source| AgentError::Io { path: self.dir.clone(), source })?.path();
            fs::remove_file(&path).map_err(|source| AgentError::Io { path, source })?;
        }
        Ok(())
    }

    /// Files of an attempt that died after checkpoint `segments - 1`.
    fn remove_unnamed(&self, segments: usize) -> Result<(), String> {
        let keep: Vec<PathBuf> =
            (0..segments).map(|k| self.segment(k)).chain([self.agent(segments - 1), self.dir.join(STATE)]).collect();
        let entries = fs::read_dir(&self.dir).map_err(|e| format!("{}: {e}", self.dir.display()))?;
        for entry in entries.flatten() {
            let path = entry.path();
            if !keep.contains(&path) {
                fs::remove_file(&path).map_err(|e| format!("{}: {e}", path.display()))?;
            }
        }
        Ok(())
    }
}

fn sync(path: &Path) -> Result<(), AgentError> {
    fs::File::open(path)
        .and_then(|f| f.sync_all())
        .map_err(|source| AgentError::Io { path: path.to_path_buf(), source })
}
