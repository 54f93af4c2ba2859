//! `why`, `inspect`, `verify` and `gc`: reading and checking the store.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use engine::{Digest, Manifest, Store};
use serde::Serialize;

use super::{existing_store, session};
use crate::{Global, Selection, exit, render};

#[derive(Serialize)]
struct WhyReport {
    identity: String,
    key: String,
    status: &'static str,
    /// The cached instance compared against, if any.
    previous_key: Option<String>,
    previous_finished_at: Option<String>,
    changes: Vec<engine::Change>,
}

pub fn why(global: &Global, selection: &Selection, query: &str, json: bool) -> Result<u8> {
    let s = session(global, selection)?;
    let node = s.pipeline.graph.find(query)?;
    let cached = s.store.is_committed(&node.key);
    let previous = if cached { None } else { s.store.latest_by_identity()?.remove(&node.identity) };
    let report = WhyReport {
        identity: node.identity.clone(),
        key: node.key.to_hex(),
        status: if cached { "cached" } else { "run" },
        previous_key: previous.as_ref().map(|m| m.key.to_hex()),
        previous_finished_at: previous.as_ref().map(|m| m.finished_at.clone()),
        changes: previous.as_ref().map(|m| engine::compare(&node.parts, m)).unwrap_or_default(),
    };
    if json {
        outln!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(exit::OK);
    }
    if let Some(note) = s.other_profiles_note() {
        eprintln!("{note}");
    }
    out!("{}", render_why(&report, s.store.failure(&node.key)));
    Ok(exit::OK)
}

fn render_why(r: &WhyReport, failure: Option<String>) -> String {
    let head = format!("{} (key {})", r.identity, &r.key[..12]);
    if r.status == "cached" {
        return format!("{head} is cached: its code, parameters and inputs are those of the stored run.\n");
    }
    let mut out = format!("{head} will run.\n");
    if let Some(error) = failure {
        out.push_str(&format!("  its last attempt failed: {}\n", error.lines().next().unwrap_or_default()));
    }
    match (&r.previous_key, &r.previous_finished_at) {
        (Some(key), Some(at)) => {
            out.push_str(&format!("  compared with the cached run {} (finished {at}):\n", &key[..12]));
            for change in &r.changes {
                out.push_str(&format!("  - {change}\n"));
            }
        }
        _ => out.push_str("  no earlier run of this instance is in the store.\n"),
    }
    out
}

/// Finds the manifest a user means: a path into the store, a key (prefix) in the store, or an
/// identity in the profile's graph.
pub(crate) fn resolve(store: &Store, target: &str, selection: &Selection, global: &Global) -> Result<Manifest> {
    let path = Path::new(target);
    if path.exists() {
        return manifest_at_path(path);
    }
    if target.len() >= engine::MIN_KEY_PREFIX && target.chars().all(|c| c.is_ascii_hexdigit()) {
        let matches: Vec<Digest> =
            store.keys()?.into_iter().filter(|k| k.to_hex().starts_with(&target.to_ascii_lowercase())).collect();
        match matches.len() {
            1 => return Ok(store.manifest(&matches[0])?),
            0 => {}
            n => bail!("key prefix {target} matches {n} instances; give more digits"),
        }
    }
    let s = session(global, selection)?;
    let node = s.pipeline.graph.find(target)?;
    if let (false, Some(note)) = (store.is_committed(&node.key), s.other_profiles_note()) {
        bail!(
            "{} is not in the store yet (key {}); {}",
            node.identity,
            node.key.short(),
            note.trim_start_matches("note: ")
        );
    }
    if !store.is_committed(&node.key) {
        bail!(
            "{} is not in the store yet (key {}); `make-paper why {}` says why",
            node.identity,
            node.key.short(),
            node.identity
        );
    }
    Ok(store.manifest(&node.key)?)
}

fn manifest_at_path(path: &Path) -> Result<Manifest> {
    let mut dir: PathBuf = std::fs::canonicalize(path).with_context(|| format!("{}", path.display()))?;
    loop {
        let candidate = if dir.is_file() && dir.file_name().is_some_and(|n| n == "manifest.json") {
            dir.clone()
        } else {
            dir.join("manifest.json")
        };
        if candidate.is_file() {
            return Manifest::read(&candidate).with_context(|| format!("reading {}", candidate.display()));
        }
        if !dir.pop() {
            bail!("{} is not inside an instance of a make-paper store", path.display());
        }
    }
}

#[derive(Serialize)]
struct Lineage {
    identity: String,
    key: String,
    role: Option<String>,
    inputs: Vec<Lineage>,
}

fn lineage(store: &Store, manifest: &Manifest, role: Option<String>) -> Lineage {
    let inputs = manifest
        .inputs
        .iter()
        .map(|input| match store.manifest(&input.key) {
            Ok(m) => lineage(store, &m, Some(input.role.clone())),
            Err(_) => Lineage {
                identity: format!("{} (missing from the store)", input.identity),
                key: input.key.to_hex(),
                role: Some(input.role.clone()),
                inputs: vec![],
            },
        })
        .collect();
    Lineage { identity: manifest.identity.clone(), key: manifest.key.to_hex(), role, inputs }
}

/// The lineage as a tree, `depth` levels of inputs deep; below that, a count of what is left
/// out (a report's full lineage runs to thousands of lines).
fn render_lineage(l: &Lineage, prefix: &str, depth: usize, out: &mut String) {
    if depth == 0 {
        if !l.inputs.is_empty() {
            out.push_str(&format!(
                "{prefix}└── ... {} more instances upstream (--depth shows more levels)\n",
                upstream_count(l)
            ));
        }
        return;
    }
    for (i, input) in l.inputs.iter().enumerate() {
        let last = i + 1 == l.inputs.len();
        let role = input.role.as_deref().unwrap_or("");
        out.push_str(&format!(
            "{prefix}{} {role}: {} {}\n",
            if last { "└──" } else { "├──" },
            input.identity,
            &input.key[..12]
        ));
        render_lineage(input, &format!("{prefix}{}", if last { "    " } else { "│   " }), depth - 1, out);
    }
}

/// The distinct instances upstream of `l`.
fn upstream_count(l: &Lineage) -> usize {
    fn collect<'a>(l: &'a Lineage, seen: &mut HashSet<&'a str>) {
        for input in &l.inputs {
            if seen.insert(input.key.as_str()) {
                collect(input, seen);
            }
        }
    }
    let mut seen = HashSet::new();
    collect(l, &mut seen);
    seen.len()
}

pub fn inspect(global: &Global, selection: &Selection, target: &str, json: bool, depth: usize) -> Result<u8> {
    let store = existing_store(global)?;
    let manifest = resolve(&store, target, selection, global)?;
    let tree = lineage(&store, &manifest, None);
    let training = last_training(&store.out_dir(&manifest.key), &manifest.stage)?;
    if json {
        let value = serde_json::json!({
            "manifest": manifest,
            "path": store.instance_dir(&manifest.key),
            "last_training": training.as_ref().map(|t| t.iter().cloned().collect::<serde_json::Map<_, _>>()),
            "lineage": tree,
        });
        outln!("{}", serde_json::to_string_pretty(&value)?);
        return Ok(exit::OK);
    }
    let m = &manifest;
    let mut out = format!("{}  key {}\n", m.identity, m.key);
    out.push_str(&format!("  path      {}\n", store.instance_dir(&m.key).display()));
    out.push_str(&format!(
        "  status    {:?}, {:.2} s, finished {} on {}\n",
        m.status, m.duration_s, m.finished_at, m.host
    ));
    out.push_str(&format!("  code      {} (explicit version + source digest)\n", m.code_version.label()));
    out.push_str(&format!("  params    {}\n", engine::canonical_json(&m.params)));
    if !m.seeds.is_empty() {
        out.push_str(&format!(
            "  seeds     {}\n",
            m.seeds.iter().map(|(k, v)| format!("{k}={v}")).collect::<Vec<_>>().join(" ")
        ));
    }
    out.push_str("  outputs\n");
    for o in &m.outputs {
        out.push_str(&format!("    {:<28} {:>10}  blake3 {}\n", o.path, render::bytes(o.size), o.blake3.short()));
    }
    if let Some(values) = &training {
        out.push_str("  training  (the last finished training episode)\n");
        for (name, value) in values {
            let value = value.as_str().map_or_else(|| value.to_string(), str::to_string);
            out.push_str(&format!("    {name:<28} {value}\n"));
        }
    }
    out.push_str(&format!("  lineage\n    {} {}\n", m.identity, m.key.short()));
    render_lineage(&tree, "    ", depth, &mut out);
    out!("{out}");
    Ok(exit::OK)
}

/// The last row of a run's training-scalar table (`train.parquet`): read from a metrics
/// instance, or built from a rollout's log; `None` for other stages.
fn last_training(dir: &Path, stage: &str) -> Result<Option<Vec<(String, serde_json::Value)>>> {
    let train = match stage {
        crate::stages::rollout::NAME => {
            let path = dir.join(crate::stages::rollout::LOG_FILE);
            let log = report::log::read_log(&path).with_context(|| format!("reading {}", path.display()))?;
            report::metrics::train_from_log(&log, &path)?
        }
        crate::stages::metrics::NAME => {
            report::metrics::read(dir).with_context(|| format!("reading the metrics in {}", dir.display()))?.train
        }
        _ => return Ok(None),
    };
    Ok(Some(report::metrics::last_row(&train)))
}

pub fn verify(global: &Global, json: bool, repair: bool) -> Result<u8> {
    let store = existing_store(global)?;
    let (checked, problems) = store.verify()?;
    let mut corrupt_keys: Vec<&str> = problems.iter().map(|p| p.key.as_str()).collect();
    corrupt_keys.dedup();
    let mut quarantined = Vec::new();
    if repair {
        for hex in &corrupt_keys {
            let key = Digest::from_hex(hex).with_context(|| format!("{hex} is not a store key"))?;
            quarantined.push(store.quarantine(&key)?);
        }
    }
    if json {
        let moved: Vec<String> = quarantined.iter().map(|p| p.display().to_string()).collect();
        outln!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({ "checked": checked, "problems": problems, "quarantined": moved })
            )?
        );
    } else if problems.is_empty() {
        outln!("verified {checked} instances in {}: every output matches its manifest", store.root().display());
    } else {
        outln!("verified {checked} instances in {}: {} problems", store.root().display(), problems.len());
        for p in &problems {
            outln!("  {} {} {}: {}", p.identity, &p.key[..12], p.path, p.problem);
        }
        if repair {
            outln!(
                "set aside {} corrupt instances; the next `make-paper reproduce` recomputes them:",
                quarantined.len()
            );
            for dir in &quarantined {
                outln!("  {}", dir.display());
            }
        } else {
            outln!(
                "`make-paper verify --repair` sets the corrupt instances aside (in {}), and the next `reproduce` recomputes them",
                store.root().join("quarantine").display()
            );
        }
    }
    let repaired = repair && quarantined.len() == corrupt_keys.len();
    Ok(if problems.is_empty() || repaired { exit::OK } else { exit::FAILURE })
}
