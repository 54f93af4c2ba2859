//! `make-paper gc`: deletes the instances that none of the named profiles reaches.

use std::collections::HashSet;
use std::path::PathBuf;

use anyhow::Result;
use engine::Digest;

use super::{existing_store, keys_reached};
use crate::{Global, exit, render};

pub fn gc(global: &Global, profiles: &[String], dataset: Option<PathBuf>, dry_run: bool, json: bool) -> Result<u8> {
    let store = existing_store(global)?;
    let mut seen = HashSet::new();
    let names: Vec<String> = profiles.iter().filter(|n| seen.insert(n.as_str())).cloned().collect();
    let keep: HashSet<Digest> = keys_reached(&names, dataset.as_deref(), &store)?.into_iter().collect();
    let removed = store.gc(&keep, dry_run)?;
    let bytes: u64 = removed.iter().map(|r| r.bytes).sum();
    if json {
        let listed =
            serde_json::json!({ "dry_run": dry_run, "kept_profiles": names, "removed": removed, "bytes": bytes });
        outln!("{}", serde_json::to_string_pretty(&listed)?);
        return Ok(exit::OK);
    }
    let verb = if dry_run { "would remove" } else { "removed" };
    outln!("{verb} {} instances ({}) not reached by {}", removed.len(), render::bytes(bytes), names.join(", "));
    for r in &removed {
        outln!("  {} {} {}", &r.key[..12], r.identity, render::bytes(r.bytes));
    }
    Ok(exit::OK)
}
