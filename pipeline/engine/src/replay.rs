//! Replay: run a committed instance again, from its recorded parameters and inputs, into a
//! scratch directory, and compare every output with the stored one byte for byte. This is how a
//! user audits "each stage can be cached and replayed", and how non-determinism is caught.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::error::{EngineError, IoContext, Result};
use crate::manifest::Manifest;
use crate::stage::{InputArtifact, RunContext, Stage};
use crate::store::{Corruption, Store};

#[derive(Clone, Debug, Serialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum FileDifference {
    /// Both exist; the bytes differ.
    Changed,
    /// The replay did not write a file the stored run has.
    Missing,
    /// The replay wrote a file the stored run does not have.
    Extra,
}

#[derive(Clone, Debug, Serialize)]
pub struct DifferingFile {
    pub path: String,
    pub difference: FileDifference,
    /// The stored file and the replayed one, for a format-aware look at what differs.
    #[serde(skip)]
    pub stored: PathBuf,
    #[serde(skip)]
    pub replayed: PathBuf,
}

#[derive(Debug, Serialize)]
pub struct ReplayResult {
    pub identity: String,
    pub key: String,
    /// The stage's code version now differs from the one that made the artifact.
    pub code_changed: bool,
    /// Stored files, of the instance or of its inputs, that no longer match their manifests:
    /// damage in the store, told apart from a recomputation that differs. With a corrupt
    /// input the instance is not replayed.
    pub corruption: Vec<Corruption>,
    pub error: Option<String>,
    pub files_compared: usize,
    pub differences: Vec<DifferingFile>,
    pub seconds: f64,
}

impl ReplayResult {
    pub fn identical(&self) -> bool {
        self.error.is_none() && self.differences.is_empty() && self.corruption.is_empty()
    }
}

/// Replays `manifest`'s instance with `stage` (the current binary's code) into `scratch`.
/// Inputs are read from the store by their recorded keys; they must still be there.
pub fn replay(stage: &dyn Stage, manifest: &Manifest, store: &Store, scratch: &Path) -> Result<ReplayResult> {
    let mut inputs = BTreeMap::new();
    for input in &manifest.inputs {
        if !store.is_committed(&input.key) {
            return Err(EngineError::NotFound {
                query: format!("{} (input {} of {})", input.key.short(), input.role, manifest.identity),
                hint: " in the store: replay needs the recorded inputs".to_string(),
            });
        }
        inputs.insert(
            input.role.clone(),
            InputArtifact { identity: input.identity.clone(), key: input.key, dir: store.out_dir(&input.key) },
        );
    }
    let corrupt_inputs: Vec<Corruption> = manifest.inputs.iter().flat_map(|i| store.verify_instance(&i.key)).collect();
    let corruption: Vec<Corruption> =
        corrupt_inputs.iter().cloned().chain(store.verify_instance(&manifest.key)).collect();
    if !corrupt_inputs.is_empty() {
        return Ok(ReplayResult {
            identity: manifest.identity.clone(),
            key: manifest.key.to_hex(),
            code_changed: stage.code_version() != manifest.code_version,
            corruption,
            error: Some("not replayed: an input is corrupt".to_string()),
            files_compared: 0,
            differences: Vec::new(),
            seconds: 0.0,
        });
    }
    let out = scratch.join("out");
    if out.exists() {
        std::fs::remove_dir_all(&out).at(&out)?;
    }
    std::fs::create_dir_all(&out).at(&out)?;
    let log = std::fs::File::create(scratch.join("log.txt")).ok();
    let clock = std::time::Instant::now();
    let ctx = RunContext::detached(&manifest.identity, &manifest.params, inputs, out.clone(), log);
    let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| stage.run(&ctx)));
    drop(ctx);
    let error = match run {
        Ok(Ok(())) => None,
        Ok(Err(e)) => Some(e.to_string()),
        Err(_) => Some("the stage panicked".to_string()),
    };
    let mut result = ReplayResult {
        identity: manifest.identity.clone(),
        key: manifest.key.to_hex(),
        code_changed: stage.code_version() != manifest.code_version,
        corruption,
        error,
        files_compared: 0,
        differences: Vec::new(),
        seconds: clock.elapsed().as_secs_f64(),
    };
    if result.error.is_none() {
        compare_outputs(manifest, &store.out_dir(&manifest.key), &out, &mut result)?;
    }
    Ok(result)
}

fn compare_outputs(manifest: &Manifest, stored_dir: &Path, replay_dir: &Path, result: &mut ReplayResult) -> Result<()> {
    let replayed: BTreeMap<String, crate::manifest::OutputRecord> =
        Store::hash_outputs(replay_dir)?.into_iter().map(|o| (o.path.clone(), o)).collect();
    let mut seen = BTreeSet::new();
    for stored in &manifest.outputs {
        seen.insert(stored.path.clone());
        let difference = match replayed.get(&stored.path) {
            None => Some(FileDifference::Missing),
            Some(r) if r.blake3 != stored.blake3 || r.size != stored.size => Some(FileDifference::Changed),
            Some(_) => None,
        };
        result.files_compared += 1;
        if let Some(difference) = difference {
            result.differences.push(DifferingFile {
                path: stored.path.clone(),
                difference,
                stored: stored_dir.join(&stored.path),
                replayed: replay_dir.join(&stored.path),
            });
        }
    }
    for path in replayed.keys().filter(|p| !seen.contains(*p)) {
        result.differences.push(DifferingFile {
            path: path.clone(),
            difference: FileDifference::Extra,
            stored: stored_dir.join(path),
            replayed: replay_dir.join(path),
        });
    }
    Ok(())
}
