//! One module per group of subcommands. Each returns the process exit code.

/// `print!` for a command's output, through [`print_all`]: an error instead of a panic, and a
/// reader that stops early ends the output quietly. Only in functions that return `Result`.
macro_rules! out {
    ($($arg:tt)*) => { $crate::commands::print_all(&format!($($arg)*))? };
}

/// `println!` through [`print_all`], as [`out!`].
macro_rules! outln {
    ($($arg:tt)*) => { $crate::commands::print_all(&format!("{}\n", format_args!($($arg)*)))? };
}

pub mod audit;
pub mod bench;
pub mod diff;
pub mod eeg;
pub mod gc;
mod object_remote;
pub mod profiles;
pub mod remote;
pub mod replay;
pub mod run;
pub mod sim;

use anyhow::{Context, Result, bail};
use engine::Store;

use crate::pipeline::{self, DatasetSource, Pipeline};
use crate::profile::{self, Profile, ProfileSource};
use crate::{Global, Selection};

/// Writes `text` to standard output. A reader that stops early (`make-paper plan | head`) is
/// not an error, where `print!` would panic on the closed pipe.
pub fn print_all(text: &str) -> Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        written => written.context("writing to standard output"),
    }
}

/// A profile expanded against a store: what most commands start from.
pub struct Session {
    pub store: Store,
    pub profile: Profile,
    pub profile_source: ProfileSource,
    pub dataset: DatasetSource,
    pub pipeline: Pipeline,
}

/// The store, created if it is not there yet: for the commands that write into it.
pub fn open_store(global: &Global) -> Result<Store> {
    Store::open(&global.store).with_context(|| format!("opening the store {}", global.store.display()))
}

/// The store for commands that only audit one (`inspect`, `verify`, `gc`): a mistyped path is
/// an error, not a new empty store.
pub fn existing_store(global: &Global) -> Result<Store> {
    let store = Store::at(&global.store);
    if !store.exists() {
        bail!(
            "no store at {} (`make-paper reproduce` creates one; --store DIR or MAKE_PAPER_STORE picks another)",
            global.store.display()
        );
    }
    Ok(store)
}

/// A profile expanded against the store, read only: nothing is created on disk (a store that
/// does not exist yet reads as empty, so `plan` works before the first run).
pub fn session(global: &Global, selection: &Selection) -> Result<Session> {
    let (profile, profile_source) = load_warning(selection)?;
    expand(Store::at(&global.store), profile, profile_source, selection)
}

/// A session for the commands that run instances: the profile is read and passed to `check`
/// before the store is opened (and so created), so a refused profile leaves no trace on disk.
pub fn writing_session(
    global: &Global,
    selection: &Selection,
    check: impl FnOnce(&Profile, &ProfileSource) -> Result<()>,
) -> Result<Session> {
    let (profile, profile_source) = load_warning(selection)?;
    check(&profile, &profile_source)?;
    expand(open_store(global)?, profile, profile_source, selection)
}

/// The selected profile, its [`profile::warnings`] printed on stderr.
fn load_warning(selection: &Selection) -> Result<(Profile, ProfileSource)> {
    let loaded = profile::load(&selection.profile, &selection.set)?;
    for warning in profile::warnings(&loaded.0) {
        eprintln!("warning: {warning}");
    }
    Ok(loaded)
}

impl Session {
    /// The profile as `plan` and `reproduce` name it (`base`: its name or its source), with
    /// the overrides it was given.
    pub fn label(&self, base: &dyn std::fmt::Display) -> String {
        format!("{base}{}", profile::with_sets(&self.profile.overrides))
    }

    /// When the store holds instances but none of this profile's: which profiles' reports it
    /// holds, so that a user who forgot `--profile` is told instead of answered for `quick`.
    pub fn other_profiles_note(&self) -> Option<String> {
        let manifests = self.store.manifests().ok()?;
        if manifests.is_empty() || self.pipeline.graph.nodes().iter().any(|n| self.store.is_committed(&n.key)) {
            return None;
        }
        let mut names: Vec<&str> =
            manifests.iter().filter_map(|m| m.identity.strip_prefix("report[")?.strip_suffix(']')).collect();
        names.sort();
        names.dedup();
        let held = if names.is_empty() {
            String::new()
        } else {
            format!(" (reports of: {}; pass --profile NAME)", names.join(", "))
        };
        Some(format!(
            "note: the store {} holds {} instances, none of them of profile {}{held}",
            self.store.root().display(),
            manifests.len(),
            self.label(&self.profile.name)
        ))
    }
}

/// The keys `profiles` reach, on the synthetic data and on `dataset`'s if given: what `gc`
/// keeps and what `push`/`pull --profile` move.
pub fn keys_reached(
    profiles: &[String],
    dataset: Option<&std::path::Path>,
    store: &Store,
) -> Result<std::collections::BTreeSet<engine::Digest>> {
    let mut keys = std::collections::BTreeSet::new();
    for name in profiles {
        let (profile, _) = profile::load(name, &[])?;
        let mut sources = vec![DatasetSource::Synthetic];
        if let Some(dir) = dataset {
            sources.push(DatasetSource::Directory(dir.to_path_buf()));
        }
        for source in sources {
            keys.extend(pipeline::build(&profile, &source, store)?.graph.nodes().iter().map(|n| n.key));
        }
    }
    Ok(keys)
}

fn expand(store: Store, profile: Profile, profile_source: ProfileSource, selection: &Selection) -> Result<Session> {
    let dataset = match &selection.dataset {
        Some(dir) => DatasetSource::Directory(dir.clone()),
        None => DatasetSource::Synthetic,
    };
    let pipeline = pipeline::build(&profile, &dataset, &store)?;
    Ok(Session { store, profile, profile_source, dataset, pipeline })
}

/// The versions recorded in every manifest.
pub fn crate_versions() -> std::collections::BTreeMap<String, String> {
    let mut versions = std::collections::BTreeMap::new();
    versions.insert("make-paper".to_string(), env!("CARGO_PKG_VERSION").to_string());
    for entry in env!("MP_DEP_VERSIONS").split(',').filter(|e| !e.is_empty()) {
        if let Some((name, version)) = entry.split_once('=') {
            versions.insert(name.to_string(), version.to_string());
        }
    }
    versions
}
