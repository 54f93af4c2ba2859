//! One module per group of subcommands. Each returns the process exit code.

pub mod audit;
pub mod bench;
pub mod eeg;
pub mod replay;
pub mod run;
pub mod sim;

use anyhow::{Context, Result};
use engine::Store;

use crate::pipeline::{self, DatasetSource, Pipeline};
use crate::profile::{self, Profile, ProfileSource};
use crate::{Global, Selection};

/// A profile expanded against a store: what most commands start from.
pub struct Session {
    pub store: Store,
    pub profile: Profile,
    pub profile_source: ProfileSource,
    pub dataset: DatasetSource,
    pub pipeline: Pipeline,
}

pub fn open_store(global: &Global) -> Result<Store> {
    Store::open(&global.store).with_context(|| format!("opening the store {}", global.store.display()))
}

/// Reads the profile before it opens (and so creates) the store: a bad profile leaves no
/// trace on disk.
pub fn session(global: &Global, selection: &Selection) -> Result<Session> {
    let (profile, profile_source) = profile::load(&selection.profile)?;
    let store = open_store(global)?;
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
