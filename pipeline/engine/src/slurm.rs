//! The Slurm executor: every instance to run becomes a task of a job array (one array per stage
//! and round), chained with `afterok` dependencies, against a store on a shared filesystem.
//!
//! The store is the truth, not Slurm accounting (which many clusters disable): an instance is
//! done when its manifest is committed. The orchestrator only submits, polls `squeue` at a
//! bounded rate, and records what it submitted in `STORE/slurm/state.json`, so that a killed
//! orchestrator, restarted, waits for the jobs still queued instead of submitting them again.

use std::collections::{BTreeMap, BTreeSet, HashMap, HashSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::error::{EngineError, IoContext, Result};
use crate::exec::{Outcome, RunReport};
use crate::graph::{Graph, Node, NodeId};
use crate::hash::Digest;
use crate::plan::{Decision, PlanItem};
use crate::store::Store;

#[derive(Clone, Debug)]
pub struct SlurmOptions {
    pub partition: Option<String>,
    pub time: Option<String>,
    pub mem: Option<String>,
    pub cpus_per_task: Option<u32>,
    pub account: Option<String>,
    /// At most this many tasks of one array run at once (`--array=0-N%K`).
    pub max_parallel: Option<u32>,
    /// How many times a failed instance is submitted again.
    pub retries: u32,
    /// Time between two `squeue` calls (bounded below by one second).
    pub poll_interval: Duration,
    /// The command that runs one instance; its key is appended (`make-paper ... run-instance`).
    pub command: Vec<String>,
}

/// What this store's orchestrators have submitted, kept across restarts.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct State {
    jobs: Vec<SubmittedJob>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
struct SubmittedJob {
    job_id: String,
    stage: String,
    /// Array task i runs keys[i].
    keys: Vec<String>,
}

#[derive(Debug)]
enum SlurmError {
    Command(String),
}

impl From<SlurmError> for EngineError {
    fn from(e: SlurmError) -> Self {
        let SlurmError::Command(message) = e;
        EngineError::Slurm { message }
    }
}

/// Absolute, because jobs may start in another working directory on another node.
fn slurm_dir(store: &Store) -> PathBuf {
    let dir = store.root().join("slurm");
    std::path::absolute(&dir).unwrap_or(dir)
}

fn state_path(store: &Store) -> PathBuf {
    slurm_dir(store).join("state.json")
}

fn load_state(store: &Store) -> State {
    std::fs::read_to_string(state_path(store)).ok().and_then(|t| serde_json::from_str(&t).ok()).unwrap_or_default()
}

fn save_state(store: &Store, state: &State) -> Result<()> {
    let path = state_path(store);
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, serde_json::to_string_pretty(state).unwrap_or_default()).at(&tmp)?;
    std::fs::rename(&tmp, &path).at(&path)
}

fn run_tool(program: &str, args: &[String]) -> std::result::Result<String, SlurmError> {
    let out = Command::new(program)
        .args(args)
        .output()
        .map_err(|e| SlurmError::Command(format!("cannot run `{program}`: {e} (is Slurm installed and on PATH?)")))?;
    if !out.status.success() {
        return Err(SlurmError::Command(format!(
            "`{program} {}` failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    Ok(String::from_utf8_lossy(&out.stdout).to_string())
}

/// Job ids of ours still in the queue, with their state and reason.
fn queued(ours: &HashSet<String>) -> std::result::Result<HashMap<String, (String, String)>, SlurmError> {
    let text = run_tool("squeue", &["-h".into(), "-o".into(), "%F|%T|%r".into()])?;
    let mut found: HashMap<String, (String, String)> = HashMap::new();
    for line in text.lines() {
        let mut parts = line.trim().splitn(3, '|');
        let (Some(id), Some(state), reason) = (parts.next(), parts.next(), parts.next()) else { continue };
        if ours.contains(id) {
            let entry = found.entry(id.to_string()).or_insert((state.to_string(), reason.unwrap_or("").to_string()));
            // An array with some task running is running.
            if state == "RUNNING" {
                entry.0 = state.to_string();
            }
        }
    }
    Ok(found)
}

impl SlurmOptions {
    /// Refuses a control character in any option before a script is written: a newline in
    /// `--partition` would end its `#SBATCH` line and start a directive of the caller's choosing
    /// (`--wrap=...`), and no option sbatch takes has one legitimately.
    pub fn check(&self) -> Result<()> {
        for (option, value) in [
            ("--partition", &self.partition),
            ("--time", &self.time),
            ("--mem", &self.mem),
            ("--account", &self.account),
        ] {
            if let Some(value) = value {
                check_value(option, value)?;
            }
        }
        for (i, arg) in self.command.iter().enumerate() {
            check_value(&format!("the instance command's argument {i}"), arg)?;
        }
        Ok(())
    }
}

fn check_value(option: &str, value: &str) -> Result<()> {
    if value.chars().any(char::is_control) {
        return Err(EngineError::SlurmOption {
            option: option.to_string(),
            value: value.to_string(),
            reason: "contains a control character (a newline would end the #SBATCH line)".to_string(),
        });
    }
    Ok(())
}

/// The directory of the job logs, as sbatch's `--output` can name it: a control character
/// cannot be written on a `#SBATCH` line at all, and a backslash turns off the `%A_%a`
/// replacement the orchestrator finds each task's log by.
fn check_log_dir(dir: &Path) -> Result<()> {
    let text = dir.display().to_string();
    check_value("--store", &text)?;
    if text.contains('\\') {
        return Err(EngineError::SlurmOption {
            option: "--store".to_string(),
            value: text,
            reason: "contains a backslash, which makes sbatch ignore the %A_%a of the log file names".to_string(),
        });
    }
    Ok(())
}

/// The batch script of one array: task i runs the i-th key of `keys_file`. Every value on a
/// `#SBATCH` line goes through [`sbatch_quote`]; [`SlurmOptions::check`] has refused what no
/// quoting can carry.
pub fn batch_script(
    stage: &str,
    keys: &[String],
    keys_file: &Path,
    log_dir: &Path,
    dependencies: &[String],
    opts: &SlurmOptions,
) -> String {
    let mut s = String::from("#!/bin/bash\n");
    let _ = writeln!(s, "#SBATCH --job-name={}", sbatch_quote(&format!("mp-{stage}")));
    let parallel = opts.max_parallel.map(|k| format!("%{k}")).unwrap_or_default();
    let _ = writeln!(s, "#SBATCH --array=0-{}{parallel}", keys.len().saturating_sub(1));
    // `%` is sbatch's file name pattern character; `%%` is a literal one.
    let log_dir = log_dir.display().to_string().replace('%', "%%");
    let _ = writeln!(s, "#SBATCH --output={}", sbatch_quote(&format!("{log_dir}/{stage}-%A_%a.out")));
    for (flag, value) in [
        ("partition", &opts.partition),
        ("time", &opts.time),
        ("mem", &opts.mem),
        ("account", &opts.account),
        ("cpus-per-task", &opts.cpus_per_task.map(|c| c.to_string())),
    ] {
        if let Some(v) = value {
            let _ = writeln!(s, "#SBATCH --{flag}={}", sbatch_quote(v));
        }
    }
    if !dependencies.is_empty() {
        let _ = writeln!(s, "#SBATCH --dependency=afterok:{}", dependencies.join(":"));
        let _ = writeln!(s, "#SBATCH --kill-on-invalid-dep=yes");
    }
    let _ = writeln!(s, "set -euo pipefail");
    let _ = writeln!(
        s,
        "KEY=$(sed -n \"$((SLURM_ARRAY_TASK_ID + 1))p\" {})",
        shell_quote(&keys_file.display().to_string())
    );
    let command: Vec<String> = opts.command.iter().map(|a| shell_quote(a)).collect();
    let _ = writeln!(s, "exec {} \"$KEY\"", command.join(" "));
    s
}

/// A value as sbatch reads a `#SBATCH` line: whitespace separates arguments, quotes group
/// them, a backslash escapes the next character and an unquoted `#` starts a comment. A plain
/// word is written as it is; anything else in double quotes with `\` and `"` escaped, so it
/// stays the value of its one option whatever it holds. (sbatch expands nothing there: `$( )`
/// stays text.)
pub fn sbatch_quote(value: &str) -> String {
    if !value.is_empty() && value.chars().all(|c| c.is_ascii_alphanumeric() || "-_./=:,+@%".contains(c)) {
        return value.to_string();
    }
    let mut quoted = String::from("\"");
    for c in value.chars() {
        if c == '\\' || c == '"' {
            quoted.push('\\');
        }
        quoted.push(c);
    }
    quoted.push('"');
    quoted
}

/// An argument as a POSIX shell reads it: a plain word as it is, anything else in single quotes.
pub fn shell_quote(arg: &str) -> String {
    if !arg.is_empty() && arg.chars().all(|c| c.is_ascii_alphanumeric() || "-_./=:,+@".contains(c)) {
        arg.to_string()
    } else {
        format!("'{}'", arg.replace('\'', r"'\''"))
    }
}

/// The scripts a run would submit now, for `--dry-run`: dependencies on arrays of this same
/// round are shown as `<stage>` placeholders.
pub fn dry_run(graph: &Graph, plan: &[PlanItem], store: &Store, opts: &SlurmOptions) -> Result<String> {
    check_log_dir(&slurm_dir(store).join("logs"))?;
    opts.check()?;
    let to_run: Vec<&Node> = plan.iter().filter(|p| p.status == Decision::Run).map(|p| graph.node(p.node)).collect();
    let mut out = String::new();
    for (stage, nodes) in group_by_stage(&to_run) {
        let keys: Vec<String> = nodes.iter().map(|n| n.key.to_hex()).collect();
        let deps: BTreeSet<String> = nodes
            .iter()
            .flat_map(|n| n.inputs.values())
            .filter(|i| !store.is_committed(&graph.node(**i).key))
            .map(|i| format!("<{}>", graph.node(*i).parts.stage))
            .collect();
        let dir = slurm_dir(store);
        let script = batch_script(
            &stage,
            &keys,
            &dir.join(format!("{stage}.keys")),
            &dir.join("logs"),
            &deps.into_iter().collect::<Vec<_>>(),
            opts,
        );
        let _ = writeln!(out, "# ---- array for stage {stage}: {} instances", keys.len());
        out.push_str(&script);
        out.push('\n');
    }
    Ok(out)
}

fn group_by_stage<'a>(nodes: &[&'a Node]) -> Vec<(String, Vec<&'a Node>)> {
    let mut groups: Vec<(String, Vec<&Node>)> = Vec::new();
    for node in nodes {
        match groups.iter_mut().find(|(s, _)| *s == node.parts.stage) {
            Some((_, list)) => list.push(node),
            None => groups.push((node.parts.stage.clone(), vec![node])),
        }
    }
    groups
}

/// Submits, polls and resubmits until every instance of the plan is committed or has failed
/// `retries + 1` times. `say` receives one line per event (submissions, failures).
pub fn run_slurm(
    graph: &Graph,
    plan: &[PlanItem],
    store: &Store,
    opts: &SlurmOptions,
    say: &mut dyn FnMut(String),
) -> Result<RunReport> {
    let slurm_dir = slurm_dir(store);
    check_log_dir(&slurm_dir.join("logs"))?;
    opts.check()?;
    std::fs::create_dir_all(slurm_dir.join("logs")).at(&slurm_dir)?;
    let wanted: Vec<NodeId> = plan.iter().filter(|p| p.status == Decision::Run).map(|p| p.node).collect();
    let mut state = load_state(store);
    let poll = opts.poll_interval.max(Duration::from_secs(1));
    let mut blocked_cancelled: HashSet<String> = HashSet::new();
    loop {
        let ours: HashSet<String> = state.jobs.iter().map(|j| j.job_id.clone()).collect();
        let queue = queued(&ours)?;
        // Arrays that can never start (an upstream task failed): cancel, then resubmit later.
        for (id, (_, reason)) in &queue {
            if reason.contains("DependencyNeverSatisfied") && blocked_cancelled.insert(id.clone()) {
                let _ = run_tool("scancel", std::slice::from_ref(id));
            }
        }
        let in_flight: HashSet<String> = state
            .jobs
            .iter()
            .filter(|j| queue.contains_key(&j.job_id) && !blocked_cancelled.contains(&j.job_id))
            .flat_map(|j| j.keys.iter().cloned())
            .collect();
        let attempts = attempts_by_key(&state, &slurm_dir.join("logs"));
        let submissions = submissions_by_key(&state);
        let pending: Vec<&Node> = wanted
            .iter()
            .map(|id| graph.node(*id))
            .filter(|n| !store.is_committed(&n.key) && !in_flight.contains(&n.key.to_hex()))
            .collect();
        let exhausted = |n: &Node| {
            let key = n.key.to_hex();
            attempts.get(&key).copied().unwrap_or(0) > opts.retries
                || submissions.get(&key).copied().unwrap_or(0) > 4 * (opts.retries + 1)
        };
        let submittable: Vec<&Node> = pending
            .iter()
            .copied()
            .filter(|n| !exhausted(n) && inputs_can_complete(graph, store, n, &in_flight, &attempts, opts.retries))
            .collect();
        if submittable.is_empty() && in_flight.is_empty() {
            break;
        }
        if !submittable.is_empty() {
            submit_round(graph, store, opts, &submittable, &mut state, &in_flight, say)?;
            continue;
        }
        std::thread::sleep(poll);
    }
    Ok(report(graph, plan, store, &state))
}

/// How often each key was really attempted: a task that started has a log file; one that Slurm
/// cancelled before it started (its upstream failed) has none and does not use up a retry.
fn attempts_by_key(state: &State, logs: &Path) -> HashMap<String, u32> {
    let mut attempts = HashMap::new();
    for job in &state.jobs {
        for (task, key) in job.keys.iter().enumerate() {
            let started = logs.join(format!("{}-{}_{task}.out", job.stage, job.job_id)).exists();
            *attempts.entry(key.clone()).or_insert(0) += u32::from(started);
        }
    }
    attempts
}

/// How often each key was submitted at all; bounds resubmission of tasks that never start.
fn submissions_by_key(state: &State) -> HashMap<String, u32> {
    let mut submissions = HashMap::new();
    for key in state.jobs.iter().flat_map(|j| &j.keys) {
        *submissions.entry(key.clone()).or_insert(0) += 1;
    }
    submissions
}

/// An instance can be submitted when each input is committed, queued, or itself submittable.
fn inputs_can_complete(
    graph: &Graph,
    store: &Store,
    node: &Node,
    in_flight: &HashSet<String>,
    attempts: &HashMap<String, u32>,
    retries: u32,
) -> bool {
    node.inputs.values().all(|id| {
        let input = graph.node(*id);
        let key = input.key.to_hex();
        store.is_committed(&input.key)
            || in_flight.contains(&key)
            || (attempts.get(&key).copied().unwrap_or(0) <= retries
                && inputs_can_complete(graph, store, input, in_flight, attempts, retries))
    })
}

fn submit_round(
    graph: &Graph,
    store: &Store,
    opts: &SlurmOptions,
    nodes: &[&Node],
    state: &mut State,
    in_flight: &HashSet<String>,
    say: &mut dyn FnMut(String),
) -> Result<()> {
    let slurm_dir = slurm_dir(store);
    // The job that will produce each key: queued earlier, or submitted in this round.
    let mut producer: HashMap<String, String> = HashMap::new();
    for job in &state.jobs {
        for key in job.keys.iter().filter(|k| in_flight.contains(*k)) {
            producer.insert(key.clone(), job.job_id.clone());
        }
    }
    for (stage, group) in group_by_stage(nodes) {
        let keys: Vec<String> = group.iter().map(|n| n.key.to_hex()).collect();
        let deps: BTreeSet<String> = group
            .iter()
            .flat_map(|n| n.inputs.values())
            .filter_map(|i| producer.get(&graph.node(*i).key.to_hex()).cloned())
            .collect();
        let round = state.jobs.len();
        let keys_file = slurm_dir.join(format!("{stage}-{round}.keys"));
        std::fs::write(&keys_file, keys.join("\n") + "\n").at(&keys_file)?;
        let script = batch_script(
            &stage,
            &keys,
            &keys_file,
            &slurm_dir.join("logs"),
            &deps.into_iter().collect::<Vec<_>>(),
            opts,
        );
        let script_file = slurm_dir.join(format!("{stage}-{round}.sbatch"));
        std::fs::write(&script_file, &script).at(&script_file)?;
        let out = run_tool("sbatch", &["--parsable".into(), script_file.display().to_string()])?;
        let job_id = out.trim().split(';').next().unwrap_or("").to_string();
        if job_id.is_empty() {
            return Err(SlurmError::Command(format!("sbatch printed no job id for {}", script_file.display())).into());
        }
        say(format!("  submitted {stage}: {} instances as array job {job_id}", keys.len()));
        for key in &keys {
            producer.insert(key.clone(), job_id.clone());
        }
        state.jobs.push(SubmittedJob { job_id, stage, keys });
        save_state(store, state)?;
    }
    Ok(())
}

fn report(graph: &Graph, plan: &[PlanItem], store: &Store, state: &State) -> RunReport {
    let mut last_job: BTreeMap<String, (String, usize)> = BTreeMap::new();
    for job in &state.jobs {
        for (task, key) in job.keys.iter().enumerate() {
            last_job.insert(key.clone(), (job.job_id.clone(), task));
        }
    }
    let logs = slurm_dir(store).join("logs");
    let outcomes = plan
        .iter()
        .map(|p| {
            let node = graph.node(p.node);
            let outcome = if p.status == Decision::Cached {
                Outcome::Cached
            } else if store.is_committed(&node.key) {
                Outcome::Ran { seconds: store.manifest(&node.key).map(|m| m.duration_s).unwrap_or(0.0) }
            } else if let Some(input) =
                node.inputs.values().map(|i| graph.node(*i)).find(|i| !store.is_committed(&i.key))
            {
                Outcome::Skipped { failed_input: input.identity.clone() }
            } else {
                failure(node, store, last_job.get(&node.key.to_hex()), &logs)
            };
            (node.identity.clone(), outcome)
        })
        .collect();
    RunReport { outcomes }
}

fn failure(node: &Node, store: &Store, job: Option<&(String, usize)>, logs: &Path) -> Outcome {
    let Some((job_id, task)) = job else {
        return Outcome::Skipped { failed_input: "an upstream instance".to_string() };
    };
    let error = store.failure(&node.key).map(|e| e.lines().next().unwrap_or("").to_string());
    let log = logs.join(format!("{}-{job_id}_{task}.out", node.parts.stage));
    Outcome::Failed {
        error: format!(
            "Slurm job {job_id}_{task}: {}",
            error.unwrap_or_else(|| "did not commit (cancelled, or killed by Slurm)".to_string())
        ),
        log,
    }
}

/// Used by `run-instance`: the digest of a full hex key, or an error naming it.
pub fn parse_key(text: &str) -> Result<Digest> {
    Digest::from_hex(text)
        .ok_or_else(|| EngineError::NotFound { query: text.to_string(), hint: ": not a 64-digit key".to_string() })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn options() -> SlurmOptions {
        SlurmOptions {
            partition: None,
            time: None,
            mem: None,
            cpus_per_task: None,
            account: None,
            max_parallel: None,
            retries: 0,
            poll_interval: Duration::from_secs(1),
            command: vec!["make-paper".into()],
        }
    }

    #[test]
    fn sbatch_quote_leaves_plain_words_and_groups_everything_else() {
        assert_eq!(sbatch_quote("4:00:00"), "4:00:00");
        assert_eq!(sbatch_quote("/shared/store/dataset-%A_%a.out"), "/shared/store/dataset-%A_%a.out");
        assert_eq!(sbatch_quote("a b"), "\"a b\"");
        assert_eq!(sbatch_quote(r#"x"y\z"#), r#""x\"y\\z""#);
        assert_eq!(sbatch_quote("# no comment"), "\"# no comment\"");
        assert_eq!(sbatch_quote(""), "\"\"");
    }

    #[test]
    fn check_names_the_option_with_a_control_character() {
        assert!(options().check().is_ok());
        let bad = SlurmOptions { account: Some("lab\n#SBATCH --wrap=id".into()), ..options() };
        let Err(EngineError::SlurmOption { option, .. }) = bad.check() else { panic!("a newline in --account passed") };
        assert_eq!(option, "--account");
        assert!(check_log_dir(Path::new("/a b/$(x)/'q'")).is_ok());
        assert!(check_log_dir(Path::new("/a\\b")).is_err());
    }
}
