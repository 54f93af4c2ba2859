//! `reproduce`, `plan` and `status`.

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::Ordering;

use anyhow::{Context, Result};

use engine::{Decision, Graph, NodeId, Outcome, PlanItem, RunOptions};
use serde::Serialize;

use super::{Session, crate_versions, session, writing_session};
use crate::profile::{Profile, ProfileSource};
use crate::render;
use crate::stages::report::{ReportInstance, ReportSource, assemble};
use crate::{Global, Selection, exit};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Executor {
    /// Run instances on this machine, `--jobs` at a time.
    Local,
    /// Submit every instance as a task of a Slurm job array (store on a shared filesystem).
    Slurm,
}

/// Options of `reproduce` for the Slurm executor.
#[derive(clap::Args, Clone, Debug)]
pub struct ClusterArgs {
    /// Where instances run.
    #[arg(long, value_enum, default_value = "local")]
    pub executor: Executor,
    /// With --executor slurm: print the sbatch scripts instead of submitting them.
    #[arg(long)]
    pub dry_run: bool,
    /// The partition to submit to (sbatch --partition; default: the cluster's).
    #[arg(long, help_heading = "Slurm")]
    pub partition: Option<String>,
    /// Time limit per job, as sbatch takes it (`2:00:00`).
    #[arg(long, help_heading = "Slurm")]
    pub time: Option<String>,
    /// Memory per job, as sbatch takes it (`8G`).
    #[arg(long, help_heading = "Slurm")]
    pub mem: Option<String>,
    /// Cores per job (sbatch --cpus-per-task).
    #[arg(long, help_heading = "Slurm")]
    pub cpus_per_task: Option<u32>,
    /// The account the jobs are charged to (sbatch --account).
    #[arg(long, help_heading = "Slurm")]
    pub account: Option<String>,
    /// At most this many tasks of one array at once.
    #[arg(long, help_heading = "Slurm")]
    pub max_parallel: Option<u32>,
    /// Submit a failed instance again up to this many times.
    #[arg(long, default_value_t = 1, help_heading = "Slurm")]
    pub retries: u32,
    /// Seconds between two squeue polls (at least 1).
    #[arg(long, default_value_t = 2.0, help_heading = "Slurm")]
    pub poll_interval: f64,
}

/// `--only`, of `reproduce` and `plan`.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct OnlyArgs {
    /// Only the instances PATTERN matches, and what they need (their upstream instances,
    /// computed or taken from the cache).
    #[arg(
        long,
        num_args = 1..,
        value_name = "PATTERN",
        long_help = "Only the instances a PATTERN matches, and what they need: their upstream \
instances, computed or taken from the cache. Several patterns (or --only given again) select their union.\n\n\
A PATTERN is\n  \
- a stage name: every instance of it (`decoder`, `rollout`)\n  \
- an identity, with shell-style globs: `*` is any run of characters (`/` included), `?` one \
character; brackets are literal (`rollout[a0.3/s02/*]`, `rollout[sparse/seed1]`, `decoder[s0?]`)\n  \
- a key prefix of at least 6 hex digits, as `plan` and `inspect` show them\n\n\
`report` (or `report[PROFILE]`) builds the report over whatever of its inputs exist when the \
run ends, without pulling in the whole grid; it names the missing runs and is not cached unless \
every input was there. Without it, nothing is written to the reports directory. A pattern that \
matches nothing is an error (exit 2) that names the closest identities.\n\n\
Examples:\n  \
make-paper plan --only 'rollout[sparse/*]'\n  \
make-paper reproduce --only 'decoder[s02]'\n  \
make-paper reproduce --only 'metrics[a0.3/*]' 'metrics[sparse/*]' report"
    )]
    pub only: Vec<String>,
}

/// The part of the graph a `reproduce` or `plan` covers: all of it, or what `--only` selects.
struct Target {
    /// The selected instances and their upstream closure; `None` without `--only`.
    graph: Option<Graph>,
    patterns: Vec<String>,
    /// The report is wanted: in the graph, or (`partial_report`) built afterwards.
    report: bool,
    /// The report was selected but some of its inputs are neither cached nor selected: it is
    /// built after the run over what exists, outside the store, so a gap is never cached.
    partial_report: bool,
}

impl Target {
    fn new(s: &Session, patterns: &[String]) -> Result<Target> {
        if patterns.is_empty() {
            return Ok(Target { graph: None, patterns: Vec::new(), report: true, partial_report: false });
        }
        let full = &s.pipeline.graph;
        let matched = engine::select(full, patterns).context("--only")?;
        let report = matched.contains(&s.pipeline.report);
        let others: Vec<NodeId> = matched.iter().copied().filter(|id| *id != s.pipeline.report).collect();
        let needed: HashSet<NodeId> = full.upstream_closure(&others)?.into_iter().collect();
        let inputs_there = full
            .node(s.pipeline.report)
            .inputs
            .values()
            .all(|i| needed.contains(i) || s.store.is_committed(&full.node(*i).key));
        // The report reads every run: selecting it means "a report over what there is", not
        // "the whole grid", so it joins the graph only when all its inputs will be there.
        let roots = if report && inputs_there { matched } else { others };
        Ok(Target {
            graph: Some(full.needed_by(&roots)?),
            patterns: patterns.to_vec(),
            report,
            partial_report: report && !inputs_there,
        })
    }

    fn graph<'a>(&'a self, s: &'a Session) -> &'a Graph {
        self.graph.as_ref().unwrap_or(&s.pipeline.graph)
    }

    /// `smoke`, or `smoke (--only decoder[s02])`: the profile as plan's header names it.
    fn label(&self, profile: &str) -> String {
        if self.patterns.is_empty() {
            profile.to_string()
        } else {
            format!("{profile} (--only {})", self.patterns.join(" "))
        }
    }

    /// The plan line of a report built after the run over whatever exists.
    fn partial_report_item(&self, s: &Session) -> Option<PlanItem> {
        if !self.partial_report {
            return None;
        }
        let (full, graph) = (&s.pipeline.graph, self.graph(s));
        let node = full.node(s.pipeline.report);
        let absent = node
            .inputs
            .values()
            .map(|i| full.node(*i))
            .filter(|i| graph.by_identity(&i.identity).is_none() && !s.store.is_committed(&i.key))
            .count();
        let cached = s.store.is_committed(&node.key);
        Some(PlanItem {
            node: node.id,
            stage: node.parts.stage.clone(),
            identity: node.identity.clone(),
            key: node.key.to_hex(),
            status: if cached { Decision::Cached } else { Decision::Run },
            reason: if cached {
                "cached".to_string()
            } else {
                format!(
                    "partial: {absent} of its {} inputs neither cached nor selected; built over the rest, not cached",
                    node.inputs.len()
                )
            },
            changes: Vec::new(),
        })
    }
}

/// The command line a Slurm job runs for one instance: this same binary, store and profile.
fn instance_command(global: &Global, selection: &Selection) -> Result<Vec<String>> {
    let exe = std::env::current_exe().context("locating the make-paper binary")?;
    let store = std::fs::canonicalize(&global.store).with_context(|| format!("{}", global.store.display()))?;
    let profile = match std::fs::canonicalize(&selection.profile) {
        Ok(path) => path.display().to_string(),
        Err(_) => selection.profile.clone(),
    };
    let mut command = vec![
        exe.display().to_string(),
        "--quiet".into(),
        "--store".into(),
        store.display().to_string(),
        "run-instance".into(),
        "--profile".into(),
        profile,
    ];
    if let Some(dir) = &selection.dataset {
        command.push("--dataset".into());
        command.push(std::fs::canonicalize(dir)?.display().to_string());
    }
    for assignment in &selection.set {
        command.push("--set".into());
        command.push(assignment.clone());
    }
    Ok(command)
}

/// The paths a batch script carries besides the store (which the engine checks): refused by
/// name when they hold a control character, which no line of a script can carry safely.
fn check_script_paths(selection: &Selection) -> Result<()> {
    let dataset = selection.dataset.as_ref().map(|d| d.display().to_string());
    let sets = selection.set.iter().map(|v| ("--set", Some(v)));
    for (option, value) in
        [("--profile", Some(&selection.profile)), ("--dataset", dataset.as_ref())].into_iter().chain(sets)
    {
        if let Some(value) = value.filter(|v| v.chars().any(char::is_control)) {
            anyhow::bail!(
                "{option} {value:?}: contains a control character, which cannot go into a Slurm batch script"
            );
        }
    }
    Ok(())
}

fn slurm_options(global: &Global, selection: &Selection, c: &ClusterArgs) -> Result<engine::SlurmOptions> {
    check_script_paths(selection)?;
    Ok(engine::SlurmOptions {
        partition: c.partition.clone(),
        time: c.time.clone(),
        mem: c.mem.clone(),
        cpus_per_task: c.cpus_per_task,
        account: c.account.clone(),
        max_parallel: c.max_parallel,
        retries: c.retries,
        poll_interval: std::time::Duration::from_secs_f64(c.poll_interval.max(1.0)),
        command: instance_command(global, selection)?,
    })
}

pub fn run_instance(global: &Global, selection: &Selection, key: &str) -> Result<u8> {
    let s = writing_session(global, selection, |_, _| Ok(()))?;
    let key = engine::slurm::parse_key(key)?;
    let Some(node) = s.pipeline.graph.nodes().iter().find(|n| n.key == key) else {
        anyhow::bail!(
            "no instance of profile {} has key {key}: was the job submitted with another profile or binary?",
            s.profile.name
        );
    };
    // A Slurm time limit sends SIGTERM before SIGKILL: a rollout checkpoints in between.
    let stop = crate::interrupt::install(true)?;
    let opts = RunOptions { jobs: 1, progress: false, crate_versions: crate_versions(), stop: Arc::clone(&stop) };
    // As a local run does: `gc` waits for this job instead of deleting its inputs under it.
    let _shared = s.store.lock_shared()?;
    match engine::run_instance(&s.pipeline.graph, node, &s.store, &opts, &engine::NoProgress) {
        Outcome::Failed { error, log } => {
            eprintln!(
                "{} failed: {error}
log: {}",
                node.identity,
                log.display()
            );
            Ok(exit::FAILURE)
        }
        Outcome::Stopped { error, .. } => {
            eprintln!("{} stopped: {error}", node.identity);
            Ok(exit::stopped_by(stop.load(Ordering::SeqCst)))
        }
        _ => Ok(exit::OK),
    }
}

/// Where `reproduce` puts what it made, and how it reports.
#[derive(clap::Args)]
pub struct OutputArgs {
    /// Where Table I, the figures and REPORT.md are copied (default: reports/<profile>).
    #[arg(long, value_name = "DIR")]
    pub reports: Option<PathBuf>,
    /// Let a profile file named like a shipped profile (or a shipped profile changed by
    /// --set) write into that profile's reports/<name>/ (refused without it: a copy of
    /// smoke.toml that keeps `name = "smoke"` would overwrite the shipped profile's report).
    #[arg(long)]
    pub force: bool,
    /// At the end, print on stdout what became of every instance as JSON (ran with its
    /// seconds, cached, failed with its error and log, skipped) and where the report went.
    #[arg(long)]
    pub json: bool,
    /// A remote store (a directory, an s3://bucket/prefix, the http:// or https:// URL of a
    /// published one, or a name from ./.make-paper.toml's [remotes]; see `push`/`pull`):
    /// an instance this run would compute is pulled from it instead when it has the key,
    /// checked like `pull` checks.
    #[arg(long, value_name = "NAME|DIR|URL")]
    pub remote: Option<PathBuf>,
}

/// `reproduce --json`: the run as data.
#[derive(Serialize)]
struct RunSummary<'a> {
    profile: String,
    store: String,
    ran: usize,
    cached: usize,
    failed: usize,
    reports: Option<String>,
    instances: Vec<InstanceOutcome<'a>>,
}

#[derive(Serialize)]
struct InstanceOutcome<'a> {
    identity: &'a str,
    #[serde(flatten)]
    outcome: &'a Outcome,
}

pub fn reproduce(
    global: &Global,
    selection: &Selection,
    jobs: Option<usize>,
    cluster: &ClusterArgs,
    output: &OutputArgs,
    only: &OnlyArgs,
) -> Result<u8> {
    let (reports, force) = (output.reports.as_deref(), output.force);
    let s = writing_session(global, selection, |profile, source| {
        if force {
            return Ok(());
        }
        let dir = reports.map(Path::to_path_buf).unwrap_or_else(|| Path::new("reports").join(&profile.name));
        refuse_another_profiles_reports(source, &dir)?;
        if reports.is_none() { refuse_a_shipped_name(profile, source) } else { Ok(()) }
    })?;
    let target = Target::new(&s, &only.only)?;
    let graph = target.graph(&s);
    let mut plan = engine::plan(graph, &s.store)?;
    if let Some(remote) = &output.remote {
        let wanted: Vec<engine::Digest> =
            plan.iter().filter(|p| p.status == Decision::Run).map(|p| graph.node(p.node).key).collect();
        let pulled = super::remote::pull_planned(&s.store, remote, &wanted)?;
        if !global.quiet {
            eprintln!(
                "pulled {} of {} instances to run from {} ({} files, {})",
                pulled.instances,
                wanted.len(),
                remote.display(),
                pulled.files,
                render::bytes(pulled.bytes)
            );
        }
        plan = engine::plan(graph, &s.store)?;
    }
    let to_run = plan.iter().filter(|p| p.status == Decision::Run).count();
    if cluster.executor == Executor::Slurm && cluster.dry_run {
        out!("{}", engine::slurm::dry_run(graph, &plan, &s.store, &slurm_options(global, selection, cluster)?)?);
        return Ok(exit::OK);
    }
    if !global.quiet {
        let size = match target.graph {
            None => format!("{} instances", plan.len()),
            Some(_) => format!("--only selects {} of {} instances", plan.len(), s.pipeline.graph.len()),
        };
        eprintln!(
            "profile {} on {}: {size}, {} cached, {to_run} to run (store {})",
            s.label(&s.profile_source),
            s.dataset,
            plan.len() - to_run,
            s.store.root().display()
        );
    }
    let (report, stopped_by) = execute(&s, graph, &plan, global, selection, jobs, cluster)?;
    if stopped_by != 0 {
        return Ok(stopped(&report, stopped_by, global));
    }
    let failures = report.failures();
    let reports_dir = reports.map(Path::to_path_buf).unwrap_or_else(|| Path::new("reports").join(&s.profile.name));
    let written = if target.report { Some(publish_report(&s, &reports_dir)?) } else { None };
    if output.json {
        let summary = RunSummary {
            profile: s.label(&s.profile.name),
            store: s.store.root().display().to_string(),
            ran: report.ran(),
            cached: plan.len() - to_run,
            failed: failures.len(),
            reports: written.as_ref().map(|_| reports_dir.display().to_string()),
            instances: report
                .outcomes
                .iter()
                .map(|(identity, outcome)| InstanceOutcome { identity, outcome })
                .collect(),
        };
        outln!("{}", serde_json::to_string_pretty(&summary)?);
    }
    if failures.is_empty() {
        if !global.quiet {
            eprintln!(
                "done: {} ran, {} cached; {}",
                report.ran(),
                plan.len() - to_run,
                published_note(written.as_ref(), &reports_dir)
            );
        }
        return Ok(exit::OK);
    }
    eprintln!("\n{} of {} instances did not complete:", failures.len(), plan.len());
    for (identity, outcome) in &failures {
        match outcome {
            Outcome::Failed { error, log } => {
                eprintln!("  FAILED  {identity}: {error}\n          log: {}", log.display())
            }
            Outcome::Skipped { failed_input } => eprintln!("  skipped {identity}: its input {failed_input} failed"),
            _ => {}
        }
    }
    if let Some(Published::Partial { missing }) = written {
        eprintln!(
            "A partial report with {missing} missing inputs is in {} (REPORT.md names them).",
            reports_dir.display()
        );
    }
    eprintln!(
        "What completed is cached; fix the cause and run the same command again to resume:\n  {}",
        this_command()
    );
    Ok(exit::FAILURE)
}

/// A profile file that takes a shipped profile's name would write over its reports/<name>/.
fn refuse_a_shipped_name(profile: &Profile, source: &ProfileSource) -> Result<()> {
    let name = &profile.name;
    let shipped = crate::profile::built_in_names().any(|n| n == name);
    if let (true, ProfileSource::File(path)) = (shipped, source) {
        anyhow::bail!(
            "{}: name = {name:?} is the shipped profile {name}'s, and its reports/{name}/ would be overwritten; \
             give the profile a name of its own, or pass --reports DIR or --force",
            path.display()
        );
    }
    if shipped && !profile.overrides.is_empty() {
        anyhow::bail!(
            "--set {} changes the shipped profile {name}, whose reports/{name}/ would be overwritten; \
             pass --reports DIR (or --force)",
            profile.overrides.join(" ")
        );
    }
    Ok(())
}

/// Which profile file last published into a reports directory (built-in profiles leave none:
/// their names are protected by [`refuse_a_shipped_name`]).
const WRITTEN_BY: &str = ".written-by";

fn writer_of(source: &ProfileSource) -> Option<String> {
    match source {
        ProfileSource::File(path) => {
            Some(std::fs::canonicalize(path).unwrap_or_else(|_| path.clone()).display().to_string())
        }
        ProfileSource::BuiltIn(_) => None,
    }
}

/// Two profile files with one `name` would overwrite each other's reports/<name>/.
fn refuse_another_profiles_reports(source: &ProfileSource, dir: &Path) -> Result<()> {
    let Ok(previous) = std::fs::read_to_string(dir.join(WRITTEN_BY)) else { return Ok(()) };
    let previous = previous.trim();
    if writer_of(source).as_deref() != Some(previous) {
        anyhow::bail!(
            "{} holds the report of another profile ({previous}), which this run would overwrite; \
             give the profile a name of its own, or pass --reports DIR or --force",
            dir.display()
        );
    }
    Ok(())
}

/// The command line as typed, quoted for a POSIX shell, for a hint to paste.
fn this_command() -> String {
    let mut args = std::env::args();
    let program =
        args.next().map(|p| Path::new(&p).file_name().map_or(p.clone(), |f| f.to_string_lossy().into_owned()));
    program.into_iter().chain(args).map(|a| engine::slurm::shell_quote(&a)).collect::<Vec<_>>().join(" ")
}

/// What a run stopped by a signal says, and its exit code (130, 143).
fn stopped(report: &engine::RunReport, signal: usize, global: &Global) -> u8 {
    let count = |f: fn(&Outcome) -> bool| report.outcomes.iter().filter(|(_, o)| f(o)).count();
    let at_checkpoint = count(|o| matches!(o, Outcome::Stopped { .. }));
    let failed = count(|o| matches!(o, Outcome::Failed { .. }));
    let not_started = count(|o| matches!(o, Outcome::NotStarted | Outcome::Skipped { .. }));
    if !global.quiet {
        eprintln!(
            "stopped by {}: {} ran, {at_checkpoint} stopped early (rollouts at a checkpoint), {failed} failed, \
             {not_started} not started; no report written. Run the same command again to continue.",
            crate::interrupt::name(signal),
            report.ran()
        );
    }
    exit::stopped_by(signal)
}

/// Runs the plan's instances with the chosen executor; also returns the signal that stopped
/// the run (0: none).
fn execute(
    s: &Session,
    graph: &Graph,
    plan: &[PlanItem],
    global: &Global,
    selection: &Selection,
    jobs: Option<usize>,
    cluster: &ClusterArgs,
) -> Result<(engine::RunReport, usize)> {
    // Only the local executor stops on a signal: a Slurm submission leaves its jobs running.
    let stop = match cluster.executor {
        Executor::Local => crate::interrupt::install(global.quiet)?,
        Executor::Slurm => Arc::default(),
    };
    let opts = RunOptions {
        jobs: jobs.unwrap_or_else(|| RunOptions::default().jobs).max(1),
        progress: !global.quiet,
        crate_versions: crate_versions(),
        stop,
    };
    let report = match cluster.executor {
        Executor::Local => engine::run_local(graph, plan, &s.store, &opts)?,
        Executor::Slurm => {
            let slurm = slurm_options(global, selection, cluster)?;
            let quiet = global.quiet;
            engine::run_slurm(graph, plan, &s.store, &slurm, &mut |line| {
                if !quiet {
                    eprintln!("{line}")
                }
            })?
        }
    };
    Ok((report, opts.stop.load(Ordering::SeqCst)))
}

/// The end of the `done:` line: where the report went, or why there is none.
fn published_note(written: Option<&Published>, dir: &Path) -> String {
    match written {
        Some(Published::Complete) => format!("report in {}", dir.display()),
        Some(Published::Partial { missing }) => {
            format!("a partial report, {missing} inputs missing (REPORT.md names them), in {}", dir.display())
        }
        None => "no report written (--only did not select `report`)".to_string(),
    }
}

enum Published {
    Complete,
    Partial { missing: usize },
}

/// Copies the report instance's outputs to `dir`; when it could not run (a run in the grid
/// failed), builds a partial report there from whatever completed, outside the store, so a
/// gap is never cached as a result.
fn publish_report(s: &Session, dir: &Path) -> Result<Published> {
    let node = s.pipeline.graph.node(s.pipeline.report);
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let marker = dir.join(WRITTEN_BY);
    match writer_of(&s.profile_source) {
        Some(writer) => std::fs::write(&marker, writer + "\n"),
        None => std::fs::remove_file(&marker)
            .or_else(|e| if e.kind() == std::io::ErrorKind::NotFound { Ok(()) } else { Err(e) }),
    }
    .with_context(|| format!("writing {}", marker.display()))?;
    if s.store.is_committed(&node.key) {
        copy_dir_files(&s.store.out_dir(&node.key), dir)?;
        return Ok(Published::Complete);
    }
    let params: ReportInstance =
        serde_json::from_value(node.parts.params.clone()).context("the report's parameters")?;
    let sources: Vec<ReportSource> = node
        .inputs
        .iter()
        .map(|(role, id)| {
            let input = s.pipeline.graph.node(*id);
            let dir = s.store.is_committed(&input.key).then(|| s.store.out_dir(&input.key));
            ReportSource { role: role.clone(), identity: input.identity.clone(), key: input.key.to_hex(), dir }
        })
        .collect();
    let missing = sources.iter().filter(|x| x.dir.is_none()).count();
    let inputs = assemble(&params, &sources).map_err(|e| anyhow::anyhow!("{e}"))?;
    report::build(&inputs, dir).with_context(|| format!("writing the partial report to {}", dir.display()))?;
    Ok(Published::Partial { missing })
}

fn copy_dir_files(from: &Path, to: &Path) -> Result<()> {
    for entry in std::fs::read_dir(from).with_context(|| format!("{}", from.display()))? {
        let entry = entry?;
        if entry.file_type()?.is_file() {
            let target = to.join(entry.file_name());
            std::fs::copy(entry.path(), &target).with_context(|| format!("copying to {}", target.display()))?;
        }
    }
    Ok(())
}

/// `dag --format json`: each stage's declaration with its instance count, and the edges.
#[derive(Serialize)]
struct Dag<'a> {
    stages: Vec<DagStage<'a>>,
    edges: &'a [engine::dag::StageEdge],
}

#[derive(Serialize)]
struct DagStage<'a> {
    #[serde(flatten)]
    declared: &'a code_version::declaration::Stage,
    instances: usize,
}

pub fn dag(global: &Global, selection: &Selection, format: crate::DagFormat) -> Result<u8> {
    let s = session(global, selection)?;
    let dag = crate::pipeline::stage_graph(&s.pipeline.graph)?;
    let text = match format {
        crate::DagFormat::Mermaid => dag.to_mermaid(),
        crate::DagFormat::Dot => dag.to_dot(),
        crate::DagFormat::Json => {
            let declared = &crate::pipeline::declaration()?.stages;
            let stages: Vec<DagStage> = declared
                .iter()
                .zip(&dag.stages)
                .map(|(declared, s)| DagStage { declared, instances: s.instances })
                .collect();
            serde_json::to_string_pretty(&Dag { stages, edges: &dag.edges })? + "\n"
        }
    };
    super::print_all(&text)?;
    Ok(exit::OK)
}

pub fn plan(global: &Global, selection: &Selection, json: bool, only: &OnlyArgs) -> Result<u8> {
    let s = session(global, selection)?;
    let target = Target::new(&s, &only.only)?;
    let mut plan = engine::plan(target.graph(&s), &s.store)?;
    plan.extend(target.partial_report_item(&s));
    let text = if json {
        serde_json::to_string_pretty(&plan)? + "\n"
    } else {
        render::plan(&target.label(&s.label(&s.profile.name)), &plan)
    };
    super::print_all(&text)?;
    Ok(exit::OK)
}

/// One stage's line in `status`.
#[derive(Serialize, Debug, PartialEq)]
pub struct StageStatus {
    pub stage: String,
    pub total: usize,
    pub done: usize,
    pub to_run: usize,
    pub failed: Vec<FailedInstance>,
}

#[derive(Serialize, Debug, PartialEq)]
pub struct FailedInstance {
    pub identity: String,
    pub error: String,
    pub log: String,
}

pub fn status(global: &Global, selection: &Selection, json: bool) -> Result<u8> {
    let s = session(global, selection)?;
    let stages = stage_status(&s)?;
    if json {
        let value = serde_json::json!({
            "profile": s.profile.name,
            "description": s.profile.description,
            "dataset": s.dataset.to_string(),
            "store": s.store.root().display().to_string(),
            "stages": stages,
        });
        outln!("{}", serde_json::to_string_pretty(&value)?);
    } else {
        out!("{}", render_status(&s.profile.name, &s.dataset.to_string(), &stages));
    }
    Ok(exit::OK)
}

fn stage_status(s: &Session) -> Result<Vec<StageStatus>> {
    let mut stages: Vec<StageStatus> = Vec::new();
    for node in s.pipeline.graph.nodes() {
        let stage = node.parts.stage.as_str();
        if !stages.iter().any(|l| l.stage == stage) {
            stages.push(StageStatus { stage: stage.to_string(), total: 0, done: 0, to_run: 0, failed: Vec::new() });
        }
        let Some(line) = stages.iter_mut().find(|l| l.stage == stage) else { continue };
        line.total += 1;
        if s.store.is_committed(&node.key) {
            line.done += 1;
        } else if let Some(error) = s.store.failure(&node.key) {
            line.failed.push(FailedInstance {
                identity: node.identity.clone(),
                error: error.lines().next().unwrap_or_default().to_string(),
                log: s.store.failed_dir(&node.key).join("log.txt").display().to_string(),
            });
        } else {
            line.to_run += 1;
        }
    }
    Ok(stages)
}

fn render_status(profile: &str, dataset: &str, stages: &[StageStatus]) -> String {
    let total: usize = stages.iter().map(|s| s.total).sum();
    let done: usize = stages.iter().map(|s| s.done).sum();
    let mut out = format!("profile {profile} on {dataset}: {done}/{total} instances done\n\n");
    let rows: Vec<Vec<String>> = stages
        .iter()
        .map(|s| {
            vec![s.stage.clone(), format!("{}/{}", s.done, s.total), s.to_run.to_string(), s.failed.len().to_string()]
        })
        .collect();
    out.push_str(&render::table(&["STAGE", "DONE", "TO RUN", "FAILED"], &rows));
    let failed: Vec<_> = stages.iter().flat_map(|s| &s.failed).collect();
    if !failed.is_empty() {
        out.push_str("\nfailed last time:\n");
        for f in failed {
            out.push_str(&format!("  {}: {}\n    log: {}\n", f.identity, f.error, f.log));
        }
    }
    out
}
