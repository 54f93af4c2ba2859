//! `replay` and `diff`: the audit of "each stage can be cached and replayed".

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use engine::{Digest, Manifest, ReplayResult, Stage, Store};
use serde::Serialize;

use super::{Session, audit::resolve, session};
use crate::{Global, Selection, compare, exit};

/// The stages of the current binary, by name: replay runs today's code on yesterday's inputs.
fn stages_by_name(s: &Session) -> BTreeMap<String, Arc<dyn Stage>> {
    s.pipeline.graph.nodes().iter().map(|n| (n.parts.stage.clone(), n.stage.clone())).collect()
}

/// `firsts` and every committed instance that reads them, directly or not, in dependency order
/// (by depth below `first`, then identity, so the order does not depend on run timing).
fn with_downstream(store: &Store, firsts: Vec<Manifest>) -> Result<Vec<Manifest>> {
    let mut all = store.manifests()?;
    all.sort_by(|a, b| a.finished_at.cmp(&b.finished_at));
    let mut depth: HashMap<Digest, usize> = firsts.iter().map(|m| (m.key, 0)).collect();
    let mut reached = firsts;
    // A manifest reads instances that finished before it, so passes in finishing order reach
    // everything downstream in one pass, or a second when two finished in the same millisecond.
    loop {
        let before = reached.len();
        for m in &all {
            let below = m.inputs.iter().filter_map(|i| depth.get(&i.key)).max().copied();
            if let (Some(d), false) = (below, depth.contains_key(&m.key)) {
                depth.insert(m.key, d + 1);
                reached.push(m.clone());
            }
        }
        if reached.len() == before {
            break;
        }
    }
    reached.sort_by(|a, b| (depth[&a.key], &a.identity).cmp(&(depth[&b.key], &b.identity)));
    Ok(reached)
}

/// A stage name means every committed instance of it (`replay dataset --downstream` replays
/// the whole profile); anything else is one instance, as `inspect` takes it.
fn targets(s: &Session, target: &str, selection: &Selection, global: &Global) -> Result<Vec<Manifest>> {
    let of_stage: Vec<&engine::Node> = s.pipeline.graph.nodes().iter().filter(|n| n.parts.stage == target).collect();
    if of_stage.len() > 1 {
        let missing: Vec<&str> =
            of_stage.iter().filter(|n| !s.store.is_committed(&n.key)).map(|n| n.identity.as_str()).collect();
        if !missing.is_empty() {
            bail!("not in the store yet: {} (run `make-paper reproduce` first)", missing.join(", "));
        }
        return of_stage.iter().map(|n| Ok(s.store.manifest(&n.key)?)).collect();
    }
    Ok(vec![resolve(&s.store, target, selection, global)?])
}

#[derive(Serialize)]
struct ReplayReport {
    identical: bool,
    instances: Vec<ReplayEntry>,
}

#[derive(Serialize)]
struct ReplayEntry {
    #[serde(flatten)]
    result: ReplayResult,
    /// Format-aware detail per differing file (Parquet columns and rows, MCAP channels).
    details: BTreeMap<String, String>,
}

pub fn replay(global: &Global, selection: &Selection, target: &str, downstream: bool, json: bool) -> Result<u8> {
    let s = session(global, selection)?;
    let firsts = targets(&s, target, selection, global)?;
    let manifests = if downstream { with_downstream(&s.store, firsts)? } else { firsts };
    let stages = stages_by_name(&s);
    let scratch = tempfile::Builder::new()
        .prefix("replay-")
        .tempdir_in(s.store.root())
        .context("creating a scratch directory in the store")?;
    let mut entries = Vec::new();
    for (i, manifest) in manifests.iter().enumerate() {
        let Some(stage) = stages.get(&manifest.stage) else {
            bail!(
                "{}: this profile has no `{}` stage to replay it with (pass the --profile that made it)",
                manifest.identity,
                manifest.stage
            );
        };
        if stage.code_version() != manifest.code_version && !json {
            eprintln!(
                "note: {}: the code changed since it was made ({} then, {} now): differences may be expected",
                manifest.identity,
                manifest.code_version.label(),
                stage.code_version().label()
            );
        }
        if !json && !global.quiet {
            eprintln!("[{}/{}] replaying {} ...", i + 1, manifests.len(), manifest.identity);
        }
        let result = engine::replay(stage.as_ref(), manifest, &s.store, &scratch.path().join(manifest.key.short()))?;
        let details = result.differences.iter().map(|d| (d.path.clone(), compare::describe(d))).collect();
        entries.push(ReplayEntry { result, details });
    }
    let identical = entries.iter().all(|e| e.result.identical());
    if json {
        outln!("{}", serde_json::to_string_pretty(&ReplayReport { identical, instances: entries })?);
    } else {
        out!("{}", render_replay(&entries));
    }
    Ok(if identical { exit::OK } else { exit::FAILURE })
}

fn render_replay(entries: &[ReplayEntry]) -> String {
    let mut out = String::new();
    for e in entries {
        let r = &e.result;
        for c in &r.corruption {
            out.push_str(&format!("CORRUPT    {}: stored {} {}: {}\n", r.identity, c.identity, c.path, c.problem));
        }
        if let Some(error) = &r.error {
            out.push_str(&format!("FAILED     {}: {error}\n", r.identity));
        } else if r.differences.is_empty() {
            out.push_str(&format!("identical  {} ({} files)\n", r.identity, r.files_compared));
        } else {
            out.push_str(&format!(
                "DIFFERS    {} ({} of {} files)\n",
                r.identity,
                r.differences.len(),
                r.files_compared
            ));
            for d in &r.differences {
                out.push_str(&format!("  {}: {}\n", d.path, e.details.get(&d.path).map(String::as_str).unwrap_or("")));
            }
        }
    }
    let same = entries.iter().filter(|e| e.result.identical()).count();
    out.push_str(&format!("{same} of {} instances replayed byte for byte\n", entries.len()));
    if entries.iter().any(|e| !e.result.corruption.is_empty()) {
        out.push_str("the store is damaged (CORRUPT above): `make-paper verify --repair` sets corrupt instances aside, and the next `reproduce` recomputes them\n");
    }
    out
}
