//! `push` and `pull`: committed instances to and from a remote store, by key.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use engine::{Digest, DirRemote, Store, Transfer};

use super::{existing_store, open_store};
use crate::pipeline::{self, DatasetSource};
use crate::{Global, exit, profile, render};

/// The keys `profiles` reach (with the synthetic data, and `dataset`'s if given).
fn reached(profiles: &[String], dataset: Option<&Path>, store: &Store) -> Result<BTreeSet<Digest>> {
    let mut keys = BTreeSet::new();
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

fn print(verb: &str, remote: &Path, moved: &Transfer, seconds: f64, json: bool) -> Result<u8> {
    if json {
        let mut value = serde_json::to_value(moved)?;
        value["remote"] = remote.display().to_string().into();
        value["seconds"] = seconds.into();
        println!("{}", serde_json::to_string_pretty(&value)?);
    } else {
        println!(
            "{verb} {} instances ({} files, {}) in {seconds:.1} s; {} already there{}",
            moved.instances,
            moved.files,
            render::bytes(moved.bytes),
            moved.already_there,
            if moved.absent > 0 { format!(", {} not in the source", moved.absent) } else { String::new() },
        );
    }
    Ok(exit::OK)
}

pub fn push(global: &Global, remote: &Path, profiles: &[String], dataset: Option<PathBuf>, json: bool) -> Result<u8> {
    let store = existing_store(global)?;
    let clock = Instant::now();
    let keys: Vec<Digest> = if profiles.is_empty() { store.keys()? } else { reached(profiles, dataset.as_deref(), &store)?.into_iter().collect() };
    let target = DirRemote::create(remote).with_context(|| format!("the remote {}", remote.display()))?;
    let moved = engine::push(&store, &target, &keys)?;
    print("pushed", remote, &moved, clock.elapsed().as_secs_f64(), json)
}

pub fn pull(global: &Global, remote: &Path, profiles: &[String], dataset: Option<PathBuf>, json: bool) -> Result<u8> {
    let source = DirRemote::open(remote).with_context(|| format!("the remote {} (a make-paper store)", remote.display()))?;
    let store = open_store(global)?;
    let clock = Instant::now();
    let keys: Vec<Digest> = if profiles.is_empty() { source.keys()? } else { reached(profiles, dataset.as_deref(), &store)?.into_iter().collect() };
    let moved = engine::pull(&store, &source, &keys)?;
    print("pulled", remote, &moved, clock.elapsed().as_secs_f64(), json)
}

/// For `reproduce --remote`: fetches the instances a plan would compute that the remote has.
pub fn pull_planned(store: &Store, remote: &Path, keys: &[Digest]) -> Result<Transfer> {
    let source = DirRemote::open(remote).with_context(|| format!("the remote {} (a make-paper store)", remote.display()))?;
    Ok(engine::pull(store, &source, keys)?)
}
