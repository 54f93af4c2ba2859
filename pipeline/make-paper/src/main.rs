//! `make-paper`: reproduce "Accelerating Reinforcement Learning via Error-Related Human Brain
//! Signals" end to end, as a staged, content-hashed pipeline.
//!
//! This binary is thin: it parses the command line, loads a profile, expands it into the stage
//! graph (`pipeline.rs`) and hands that to the engine or to a stage family's crate.

mod choices;
mod commands;
mod compare;
mod deviations;
mod interrupt;
mod pipeline;
mod profile;
mod render;
mod stages;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};

/// Exit codes scripts can rely on.
pub mod exit {
    /// Everything asked for was done (or already cached).
    pub const OK: u8 = 0;
    /// The command ran, and found a failure: a stage failed, `verify` found a corrupt artifact.
    pub const FAILURE: u8 = 1;
    /// The command could not run: bad arguments, a malformed profile or input file.
    pub const ERROR: u8 = 2;
    /// Stopped by SIGINT (130) or SIGTERM (143), as shells report a process killed by them.
    pub fn stopped_by(signal: usize) -> u8 {
        u8::try_from(128 + signal).unwrap_or(FAILURE)
    }
}

#[derive(Parser)]
#[command(
    name = "make-paper",
    version,
    about = "Reproduce the RLIHF paper (ErrP-decoded human feedback for SAC) end to end",
    long_about = "Reproduce \"Accelerating Reinforcement Learning via Error-Related Human Brain Signals\" end to end: \
EEG preprocessing, leave-one-subject-out EEGNet decoders, SAC rollouts, metrics, Table I and the figures.\n\n\
Every stage instance is cached in a content-addressed store under the blake3 key of its code, parameters and \
inputs: change one parameter and exactly the instances that depend on it run again. `plan` says what would run \
and why; `why`, `inspect` and `verify` audit the store.",
    after_help = "Start with:\n  make-paper plan               what the default (quick) profile would run\n  make-paper reproduce          run it\n  make-paper reproduce --profile smoke   a run of seconds\n\nExit codes: 0 done, 1 a stage or check failed, 2 bad invocation or input."
)]
struct Cli {
    #[command(flatten)]
    global: Global,
    #[command(subcommand)]
    command: Command,
}

#[derive(Args, Clone)]
pub struct Global {
    /// The artifact store.
    #[arg(long, global = true, env = "MAKE_PAPER_STORE", default_value = engine::DEFAULT_STORE_DIR)]
    pub store: PathBuf,
    /// No progress bars or per-instance lines.
    #[arg(long, short, global = true)]
    pub quiet: bool,
}

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum DagFormat {
    Mermaid,
    Dot,
    Json,
}

#[derive(Subcommand)]
enum ProfileCommand {
    /// Print a profile (built in or a file) with every field resolved, as TOML (or --json).
    Show {
        #[command(flatten)]
        selection: Selection,
        /// Print the profile as JSON instead of TOML.
        #[arg(long)]
        json: bool,
    },
}

/// Which profile and which raw data: shared by every command that expands the graph.
#[derive(Args, Clone)]
pub struct Selection {
    /// A built-in profile (smoke, quick, lift, paper) or the path of a profile TOML file.
    #[arg(long, short, default_value = profile::DEFAULT_PROFILE)]
    pub profile: String,
    /// The real HRI-ErrP recordings (a directory of sXX_robot.set + .fdt) instead of the
    /// built-in synthetic dataset.
    #[arg(long, value_name = "DIR")]
    pub dataset: Option<PathBuf>,
    /// Override one profile field, checked like the file: `--set rollout.total_steps=20000`,
    /// `--set 'grid.seeds=[1, 2]'`, `--set rollout.env.layout=lift-short` (repeatable). A
    /// built-in profile changed this way does not write its reports/<name>/ unless --reports
    /// or --force says where.
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    pub set: Vec<String>,
}

#[derive(Subcommand)]
enum Command {
    /// Run every stage of a profile that is not cached yet (with --only, just the instances
    /// that match and what they need).
    ///
    /// Ctrl-C or SIGTERM stops it cleanly: no new instance starts, running rollouts save a
    /// checkpoint at the end of their episode, and it exits 130 / 143 (a second signal stops at
    /// once). Interrupted in any way (also a kill, a Slurm time limit)? Run it again: finished
    /// instances are cached, and each unfinished rollout continues from its last checkpoint
    /// (taken every MAKE_PAPER_CHECKPOINT_SECS seconds, default 60) with the same result as an
    /// uninterrupted run.
    Reproduce {
        #[command(flatten)]
        selection: Selection,
        /// Instances run at once by the local executor (default: the number of cores).
        #[arg(long, short)]
        jobs: Option<usize>,
        #[command(flatten)]
        cluster: commands::run::ClusterArgs,
        #[command(flatten)]
        output: commands::run::OutputArgs,
        #[command(flatten)]
        only: commands::run::OnlyArgs,
    },
    /// Run one instance by key and commit it (what each Slurm job runs).
    #[command(hide = true)]
    RunInstance {
        /// The instance's key (64 hex digits), as the job script names it.
        key: String,
        #[command(flatten)]
        selection: Selection,
    },
    /// Dry run: list every instance (with --only, those that match and what they need),
    /// cached or to run, and why.
    Plan {
        #[command(flatten)]
        selection: Selection,
        /// Print a JSON list of {stage, identity, key, status, reason, changes}.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        only: commands::run::OnlyArgs,
    },
    /// How far a profile is: per stage, instances done, to run and failed.
    Status {
        #[command(flatten)]
        selection: Selection,
        /// Print the per-stage counts and the failures as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Which part of an instance's key changed since its last cached run: code, a parameter or an input.
    Why {
        /// An identity (`preprocess[s02]`), a stage with one instance, or a key prefix.
        instance: String,
        #[command(flatten)]
        selection: Selection,
        /// Print the instance, its key and each changed part as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Show a cached instance's manifest and lineage.
    Inspect {
        /// An identity in the profile, a key (prefix) in the store, or a path into the store.
        target: String,
        #[command(flatten)]
        selection: Selection,
        /// The whole manifest and the full lineage as JSON.
        #[arg(long)]
        json: bool,
        /// Levels of inputs the lineage tree shows (the JSON has all of them).
        #[arg(long, default_value_t = 3)]
        depth: usize,
    },
    /// Run a cached instance again from its recorded inputs and compare every output byte for byte
    /// (exit 1 on a difference).
    Replay {
        /// An identity in the profile, a key (prefix) in the store, a path into the store, or a
        /// stage name (all its instances: `replay dataset --downstream` replays everything).
        target: String,
        /// Replay everything in the store that depends on it, too.
        #[arg(long)]
        downstream: bool,
        #[command(flatten)]
        selection: Selection,
        /// Print each replayed instance and its differing files as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Compare two stores, or two profiles on one store: instances only on one side, and those
    /// whose keys differ (in code, parameters or inputs).
    Diff {
        /// A store directory, or a profile (built-in name or TOML path) expanded on --store.
        a: String,
        /// Same as A.
        b: String,
        #[command(flatten)]
        selection: Selection,
        /// Print the differing instances and report cells as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Rehash every artifact in the store; exit 1 and list those that no longer match.
    Verify {
        /// Print the checked instances and each problem as JSON.
        #[arg(long)]
        json: bool,
        /// Move each corrupt instance into STORE/quarantine/ (kept, not deleted), so that the
        /// next `reproduce` recomputes it; exits 0 once every one is set aside.
        #[arg(long)]
        repair: bool,
    },
    /// Remove every instance that none of the given profiles reaches. Name every profile whose
    /// instances you want kept, your own files included: the store does not know which
    /// profiles made it.
    Gc {
        /// Profiles to keep (repeatable): built-in names or profile files.
        #[arg(long = "profile", short, required_unless_present = "built_in")]
        profiles: Vec<String>,
        /// Keep what every shipped profile (smoke, quick, lift, paper) reaches, on top of the
        /// --profile ones.
        #[arg(long)]
        built_in: bool,
        /// Keep the instances of these real-data directories' profiles too.
        #[arg(long, value_name = "DIR")]
        dataset: Option<PathBuf>,
        /// Only list what would be removed.
        #[arg(long)]
        dry_run: bool,
        /// Print what was (or would be) removed as JSON.
        #[arg(long)]
        json: bool,
    },
    /// The stage graph as `stages.toml` declares it, with a profile's instance counts: one
    /// node per stage, one edge per input role; Mermaid (for Markdown), Graphviz dot, or JSON
    /// (with each stage's declaration).
    Dag {
        #[command(flatten)]
        selection: Selection,
        /// mermaid (GitHub renders it in Markdown), dot (Graphviz) or json.
        #[arg(long, value_enum, default_value_t = DagFormat::Mermaid)]
        format: DagFormat,
    },
    /// Profiles: `profile show` prints one with every default filled in and the --set
    /// overrides applied, as the pipeline reads it.
    #[command(subcommand)]
    Profile(ProfileCommand),
    /// Print a shell completion script: `make-paper completions bash > ~/.local/share/bash-completion/completions/make-paper`
    /// (zsh: into a directory on $fpath as _make-paper; fish: ~/.config/fish/completions/make-paper.fish).
    Completions {
        /// The shell to write the completion script for.
        #[arg(value_enum)]
        shell: clap_complete::Shell,
    },
    /// Copy committed instances to a remote store (a directory on a shared or mounted
    /// filesystem), by key: what it has already is not sent again; a corrupt local instance
    /// is refused.
    Push(commands::remote::TransferArgs),
    /// Fetch instances from a remote store. A remote is untrusted: each manifest must hash to
    /// its key and name plain relative files, and each file must match its blake3 before the
    /// instance is committed here (atomically: an interrupted pull leaves nothing torn).
    Pull(commands::remote::TransferArgs),
    /// EEG files: inspect recordings in EEGLAB, BrainVision or EDF/BDF format.
    #[command(subcommand)]
    Eeg(commands::eeg::EegCommand),
    /// Throughput on this machine: the robot environment, SAC training, the store's hashing.
    #[command(subcommand)]
    Bench(commands::bench::BenchCommand),
    /// The robot task: record episodes to MCAP and print their metrics.
    #[command(subcommand)]
    Sim(commands::sim::SimCommand),
}

fn main() -> ExitCode {
    // candle runs elementwise ops on its own pool, sized to every core and spinning while it
    // waits; the executor already runs one decoder fold per core, so each gets one thread.
    // Results do not depend on it. Set before any thread exists, as `set_var` requires.
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        unsafe { std::env::set_var("CANDLE_NUM_THREADS", "1") };
    }
    decoder::tune_allocator();
    let cli = Cli::parse();
    if let Err(e) = simd::from_env() {
        eprintln!("error: {e}");
        return ExitCode::from(exit::ERROR);
    }
    let result = match cli.command {
        Command::Reproduce { selection, jobs, cluster, output, only } => {
            commands::run::reproduce(&cli.global, &selection, jobs, &cluster, &output, &only)
        }
        Command::RunInstance { key, selection } => commands::run::run_instance(&cli.global, &selection, &key),
        Command::Plan { selection, json, only } => commands::run::plan(&cli.global, &selection, json, &only),
        Command::Status { selection, json } => commands::run::status(&cli.global, &selection, json),
        Command::Why { instance, selection, json } => commands::audit::why(&cli.global, &selection, &instance, json),
        Command::Inspect { target, selection, json, depth } => {
            commands::audit::inspect(&cli.global, &selection, &target, json, depth)
        }
        Command::Replay { target, downstream, selection, json } => {
            commands::replay::replay(&cli.global, &selection, &target, downstream, json)
        }
        Command::Diff { a, b, selection, json } => commands::diff::diff(&cli.global, &selection, &a, &b, json),
        Command::Verify { json, repair } => commands::audit::verify(&cli.global, json, repair),
        Command::Gc { mut profiles, built_in, dataset, dry_run, json } => {
            if built_in {
                profiles.extend(profile::built_in_names().map(str::to_string));
            }
            commands::gc::gc(&cli.global, &profiles, dataset, dry_run, json)
        }
        Command::Profile(ProfileCommand::Show { selection, json }) => commands::profiles::show(&selection, json),
        Command::Dag { selection, format } => commands::run::dag(&cli.global, &selection, format),
        Command::Completions { shell } => {
            clap_complete::generate(
                shell,
                &mut <Cli as clap::CommandFactory>::command(),
                "make-paper",
                &mut std::io::stdout(),
            );
            Ok(exit::OK)
        }
        Command::Push(args) => commands::remote::push(&cli.global, &args),
        Command::Pull(args) => commands::remote::pull(&cli.global, &args),
        Command::Eeg(command) => commands::eeg::run(command),
        Command::Bench(command) => commands::bench::run(command),
        Command::Sim(command) => commands::sim::run(command, cli.global.quiet),
    };
    match result {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            let text = error_text(&e);
            eprintln!("error: {text}");
            if let Some(hint) = engine::storage_fault_hint(&text) {
                eprintln!("hint: {hint}");
            }
            ExitCode::from(exit::ERROR)
        }
    }
}

/// The error and its causes, outermost first, each once: a library whose message already
/// includes its source (`reading x: No such file (os error 2)` over that same io::Error) would
/// otherwise print the cause twice.
fn error_text(e: &anyhow::Error) -> String {
    let mut parts: Vec<String> = Vec::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if !parts.iter().any(|p| p.contains(&text)) {
            parts.push(text);
        }
    }
    parts.join(": ")
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    fn without_help(cmd: &clap::Command, path: &str, missing: &mut Vec<String>) {
        for arg in cmd.get_arguments() {
            let id = arg.get_id().as_str();
            if arg.get_help().is_none() && arg.get_long_help().is_none() && id != "help" && id != "version" {
                missing.push(format!("{path} <{id}>"));
            }
        }
        for sub in cmd.get_subcommands() {
            without_help(sub, &format!("{path} {}", sub.get_name()), missing);
        }
    }

    #[test]
    fn every_option_and_argument_has_help_text() {
        let mut missing = Vec::new();
        without_help(&super::Cli::command(), "make-paper", &mut missing);
        assert!(missing.is_empty(), "without help text: {missing:#?}");
    }
}
