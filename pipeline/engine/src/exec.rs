//! The local executor: runs the instances a plan says to run, in parallel, each under its lock,
//! each committed atomically. A failure stops only what depends on it.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Write;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Instant, SystemTime};

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde::Serialize;

use crate::error::{IoContext, Result};
use crate::graph::{Graph, Node, NodeId};
use crate::hash::Digest;
use crate::manifest::{InputRecord, MANIFEST_FORMAT, Manifest, Status, outputs_digest};
use crate::plan::{Decision, PlanItem};
use crate::stage::{InputArtifact, ProgressSink, RunContext};
use crate::store::{Staging, Store};

pub struct RunOptions {
    /// How many instances run at once.
    pub jobs: usize,
    /// Draw progress bars (on a terminal) or print a line per instance (elsewhere).
    pub progress: bool,
    /// Recorded in every manifest: the versions of the crates that produced it.
    pub crate_versions: BTreeMap<String, String>,
    /// Nonzero (the application stores the number of the signal that asked for it): start no
    /// more instances, and let the running ones see [`RunContext::stop_requested`] and end
    /// early, at a point from which a later run continues.
    pub stop: Arc<AtomicUsize>,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            jobs: std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
            progress: false,
            crate_versions: BTreeMap::new(),
            stop: Arc::default(),
        }
    }
}

#[derive(Clone, Debug, Serialize, PartialEq)]
#[serde(tag = "outcome", rename_all = "snake_case")]
pub enum Outcome {
    /// Already in the store when the plan was made.
    Cached,
    /// Not started: a stop was requested first.
    NotStarted,
    /// Committed by another process while this one waited for the lock.
    CommittedElsewhere,
    Ran {
        seconds: f64,
    },
    Failed {
        error: String,
        log: PathBuf,
    },
    /// Ended early because a stop was requested (a rollout, at a checkpoint a later run
    /// continues from); its log is kept as a failure's is.
    Stopped {
        error: String,
        log: PathBuf,
    },
    /// Not attempted because an instance it depends on failed.
    Skipped {
        failed_input: String,
    },
}

#[derive(Debug, Serialize)]
pub struct RunReport {
    pub outcomes: Vec<(String, Outcome)>,
}

impl RunReport {
    pub fn ran(&self) -> usize {
        self.outcomes.iter().filter(|(_, o)| matches!(o, Outcome::Ran { .. })).count()
    }
    pub fn failures(&self) -> Vec<(&str, &Outcome)> {
        self.outcomes
            .iter()
            .filter(|(_, o)| matches!(o, Outcome::Failed { .. } | Outcome::Stopped { .. } | Outcome::Skipped { .. }))
            .map(|(id, o)| (id.as_str(), o))
            .collect()
    }
    pub fn succeeded(&self) -> bool {
        self.failures().is_empty()
    }
}

#[derive(Clone, Debug, PartialEq)]
enum State {
    Pending,
    Running,
    Done,
    Failed,
}

/// Runs every instance the plan marks `run`, at most `opts.jobs` at a time.
pub fn run_local(graph: &Graph, plan: &[PlanItem], store: &Store, opts: &RunOptions) -> Result<RunReport> {
    let _shared = store.lock_shared()?;
    store.clean_stale()?;
    let mut state: Vec<State> =
        plan.iter().map(|p| if p.status == Decision::Cached { State::Done } else { State::Pending }).collect();
    let mut outcomes: Vec<Option<Outcome>> =
        plan.iter().map(|p| (p.status == Decision::Cached).then_some(Outcome::Cached)).collect();
    let bars = Bars::new(opts.progress, state.iter().filter(|s| **s == State::Pending).count());
    let (done_tx, done_rx) = mpsc::channel::<(NodeId, Outcome)>();

    std::thread::scope(|scope| {
        let mut running = 0;
        loop {
            for node in graph.nodes() {
                let i = node.id.0;
                if state[i] != State::Pending {
                    continue;
                }
                if opts.stop.load(Ordering::SeqCst) != 0 {
                    break;
                }
                if let Some(failed) = node.inputs.values().find(|d| state[d.0] == State::Failed) {
                    state[i] = State::Failed;
                    let failed_input = graph.node(*failed).identity.clone();
                    bars.finished(&node.identity, &Outcome::Skipped { failed_input: failed_input.clone() });
                    outcomes[i] = Some(Outcome::Skipped { failed_input });
                    continue;
                }
                if running >= opts.jobs || !node.inputs.values().all(|d| state[d.0] == State::Done) {
                    continue;
                }
                state[i] = State::Running;
                running += 1;
                let tx = done_tx.clone();
                let bar = bars.start(&node.identity);
                scope.spawn(move || {
                    let outcome = run_instance(graph, node, store, opts, &bar);
                    let _ = tx.send((node.id, outcome));
                });
            }
            if running == 0 {
                break;
            }
            let Ok((id, outcome)) = done_rx.recv() else { break };
            running -= 1;
            state[id.0] = match outcome {
                Outcome::Failed { .. } | Outcome::Stopped { .. } => State::Failed,
                _ => State::Done,
            };
            bars.finished(&graph.node(id).identity, &outcome);
            outcomes[id.0] = Some(outcome);
        }
    });
    bars.close();
    let outcomes = graph
        .nodes()
        .iter()
        .zip(outcomes)
        .map(|(n, o)| (n.identity.clone(), o.unwrap_or(Outcome::NotStarted)))
        .collect();
    Ok(RunReport { outcomes })
}

/// Runs one instance under its lock and commits it. Never panics: a stage's panic is a failure.
pub fn run_instance(
    graph: &Graph,
    node: &Node,
    store: &Store,
    opts: &RunOptions,
    progress: &dyn ProgressSink,
) -> Outcome {
    match try_run_instance(graph, node, store, opts, progress) {
        Ok(outcome) => outcome,
        Err(e) => Outcome::Failed {
            error: with_fault_hint(e.to_string(), store),
            log: store.failed_dir(&node.key).join("log.txt"),
        },
    }
}

/// Adds what to do about a storage fault (a full disk, a read-only store) to an error.
fn with_fault_hint(error: String, store: &Store) -> String {
    match crate::error::storage_fault_hint(&error) {
        Some(hint) => format!("{error}; {hint} (the store is {})", store.root().display()),
        None => error,
    }
}

/// Records a failed attempt in `failed/<key>/`. When even that fails (the disk is full), the
/// error still reaches the console, saying it could not be written down.
fn fail(store: &Store, staging: Staging, key: &Digest, error: String) -> Outcome {
    let error = with_fault_hint(error, store);
    match store.record_failure(staging, key, &error) {
        Ok(log) => Outcome::Failed { error, log },
        Err(e) => Outcome::Failed {
            error: format!("{error} (not recorded in the store: {e})"),
            log: store.failed_dir(key).join("log.txt"),
        },
    }
}

fn try_run_instance(
    graph: &Graph,
    node: &Node,
    store: &Store,
    opts: &RunOptions,
    progress: &dyn ProgressSink,
) -> Result<Outcome> {
    let _lock = store.lock_instance(&node.key)?;
    if store.is_committed(&node.key) {
        return Ok(Outcome::CommittedElsewhere);
    }
    let mut inputs = BTreeMap::new();
    let mut input_records = Vec::new();
    let mut input_manifests = Vec::new();
    for (role, id) in &node.inputs {
        let upstream = graph.node(*id);
        let manifest = store.manifest(&upstream.key)?;
        input_records.push(InputRecord {
            role: role.clone(),
            identity: upstream.identity.clone(),
            key: upstream.key,
            outputs_digest: manifest.outputs_digest,
        });
        inputs.insert(
            role.clone(),
            InputArtifact { identity: upstream.identity.clone(), key: upstream.key, dir: store.out_dir(&upstream.key) },
        );
        input_manifests.push((upstream.key, manifest));
    }
    let staging = store.begin(&node.key)?;
    let log_path = staging.log_path();
    let mut log = File::create(&log_path).at(&log_path)?;
    let _ = writeln!(log, "{} key {}\n", node.identity, node.key);
    let started = SystemTime::now();
    let clock = Instant::now();
    match verify_inputs(&input_manifests, store) {
        Ok(checked) => {
            let _ = writeln!(log, "inputs verified: {checked} in {:.3} s\n", clock.elapsed().as_secs_f64());
        }
        Err(error) => {
            let _ = writeln!(log, "FAILED: {error}");
            drop(log);
            return Ok(fail(store, staging, &node.key, error));
        }
    }
    let ctx = RunContext {
        identity: &node.identity,
        params: &node.parts.params,
        inputs,
        out_dir: staging.out_dir(),
        resume_dir: Some(store.resume_dir(&node.key)),
        log: Mutex::new(Some(log)),
        progress,
        stop: &opts.stop,
    };
    let result = catch_unwind(AssertUnwindSafe(|| node.stage.run(&ctx)));
    let error = match result {
        Ok(Ok(())) => None,
        Ok(Err(e)) => Some(format!("{e}")),
        Err(panic) => Some(format!("panicked: {}", panic_text(&panic))),
    };
    if let Some(error) = error {
        let stopped = ctx.stop_requested();
        ctx.log(format!("\n{}: {error}", if stopped { "STOPPED" } else { "FAILED" }));
        drop(ctx);
        return Ok(match fail(store, staging, &node.key, error) {
            Outcome::Failed { error, log } if stopped => Outcome::Stopped { error, log },
            outcome => outcome,
        });
    }
    let seconds = clock.elapsed().as_secs_f64();
    ctx.log(format!("\nfinished in {seconds:.3} s"));
    drop(ctx);
    let outputs = match Store::hash_outputs(&staging.out_dir()) {
        Ok(outputs) => outputs,
        Err(e) => return Ok(fail(store, staging, &node.key, e.to_string())),
    };
    let manifest = Manifest {
        format: MANIFEST_FORMAT.to_string(),
        stage: node.parts.stage.clone(),
        identity: node.identity.clone(),
        key: node.key,
        params: node.parts.params.clone(),
        code_version: node.parts.code_version.clone(),
        inputs: input_records,
        outputs_digest: outputs_digest(&outputs),
        outputs,
        crate_versions: opts.crate_versions.clone(),
        seeds: node.seeds.clone(),
        started_at: humantime::format_rfc3339_millis(started).to_string(),
        finished_at: humantime::format_rfc3339_millis(SystemTime::now()).to_string(),
        duration_s: seconds,
        host: gethostname::gethostname().to_string_lossy().to_string(),
        status: Status::Complete,
    };
    if let Err(e) = store.commit(&staging, &manifest) {
        return Ok(fail(store, staging, &node.key, e.to_string()));
    }
    Ok(Outcome::Ran { seconds })
}

/// Rehashes every file of every input against its producer's manifest before the stage reads
/// any, so that a damaged artifact is named as such instead of surfacing as a strange error
/// (or, if it still parses, being used). Returns what was checked, or the error naming each
/// corrupt file.
fn verify_inputs(manifests: &[(Digest, Manifest)], store: &Store) -> std::result::Result<String, String> {
    use rayon::prelude::*;
    // A report reads hundreds of small instances: the per-file cost, not the bytes, dominates.
    let corrupt: Vec<crate::store::Corruption> =
        manifests.par_iter().flat_map_iter(|(key, m)| store.check_outputs(key, m)).collect();
    if corrupt.is_empty() {
        let files: usize = manifests.iter().map(|(_, m)| m.outputs.len()).sum();
        let bytes: u64 = manifests.iter().flat_map(|(_, m)| &m.outputs).map(|o| o.size).sum();
        return Ok(format!("{files} files, {bytes} bytes"));
    }
    let named: Vec<String> = corrupt.iter().map(|c| format!("input {c}")).collect();
    Err(format!(
        "{}; `make-paper verify --repair` sets corrupt instances aside, and the next run recomputes them",
        named.join("; ")
    ))
}

fn panic_text(panic: &Box<dyn std::any::Any + Send>) -> String {
    if let Some(s) = panic.downcast_ref::<&str>() {
        s.to_string()
    } else if let Some(s) = panic.downcast_ref::<String>() {
        s.clone()
    } else {
        "(no message)".to_string()
    }
}

/// Progress: an overall bar and one bar per running instance on a terminal; a line per
/// finished instance elsewhere (CI logs, pipes).
struct Bars {
    multi: Option<MultiProgress>,
    overall: Option<ProgressBar>,
    lines: bool,
}

struct InstanceBar(Option<ProgressBar>);

/// A spinner until the stage reports a length, then a bar.
fn spinner_style() -> ProgressStyle {
    ProgressStyle::with_template("  {spinner} {prefix:32} {msg}").unwrap_or_else(|_| ProgressStyle::default_spinner())
}

fn bar_style() -> ProgressStyle {
    ProgressStyle::with_template("  {spinner} {prefix:32} [{bar:20}] {pos}/{len} {msg}")
        .unwrap_or_else(|_| ProgressStyle::default_bar())
}

impl ProgressSink for InstanceBar {
    fn set(&self, position: u64, length: u64) {
        if let Some(bar) = &self.0 {
            if bar.length().is_none_or(|l| l == 0) && length > 0 {
                bar.set_style(bar_style());
            }
            bar.set_length(length);
            bar.set_position(position);
        }
    }
    fn message(&self, text: &str) {
        if let Some(bar) = &self.0 {
            bar.set_message(text.to_string());
        }
    }
}

impl Bars {
    fn new(enabled: bool, to_run: usize) -> Bars {
        let multi = MultiProgress::with_draw_target(ProgressDrawTarget::stderr());
        if !enabled || to_run == 0 {
            return Bars { multi: None, overall: None, lines: false };
        }
        if multi.is_hidden() {
            return Bars { multi: None, overall: None, lines: true };
        }
        let overall = multi.add(ProgressBar::new(to_run as u64));
        overall.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:30.cyan/blue}] {pos}/{len} instances {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        overall.enable_steady_tick(std::time::Duration::from_millis(500));
        Bars { multi: Some(multi), overall: Some(overall), lines: false }
    }

    fn start(&self, identity: &str) -> InstanceBar {
        if self.lines {
            eprintln!("  run   {identity}");
        }
        let Some(multi) = &self.multi else { return InstanceBar(None) };
        let bar = multi.add(ProgressBar::new(0));
        bar.set_style(spinner_style());
        bar.set_prefix(identity.to_string());
        bar.enable_steady_tick(std::time::Duration::from_millis(200));
        InstanceBar(Some(bar))
    }

    fn finished(&self, identity: &str, outcome: &Outcome) {
        let line = match outcome {
            Outcome::Ran { seconds } => format!("  done  {identity} ({seconds:.1} s)"),
            Outcome::CommittedElsewhere => format!("  done  {identity} (committed by another run)"),
            Outcome::Failed { error, .. } => format!("  FAIL  {identity}: {error}"),
            Outcome::Stopped { error, .. } => format!("  stop  {identity}: {error}"),
            Outcome::Skipped { failed_input } => format!("  skip  {identity} (input {failed_input} failed)"),
            Outcome::Cached | Outcome::NotStarted => return,
        };
        if self.lines {
            eprintln!("{line}");
        }
        if let (Some(multi), Some(overall)) = (&self.multi, &self.overall) {
            let _ = multi.println(line);
            overall.inc(1);
        }
    }

    fn close(&self) {
        if let Some(overall) = &self.overall {
            overall.finish_and_clear();
        }
        if let Some(multi) = &self.multi {
            let _ = multi.clear();
        }
    }
}

impl Drop for InstanceBar {
    fn drop(&mut self) {
        if let Some(bar) = &self.0 {
            bar.finish_and_clear();
        }
    }
}
