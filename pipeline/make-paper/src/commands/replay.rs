//! `replay` and `diff`: the audit of "each stage can be cached and replayed".

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use engine::{DiffEntry, Digest, InstanceSet, Manifest, ReplayResult, Stage, Store};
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
        println!("{}", serde_json::to_string_pretty(&ReplayReport { identical, instances: entries })?);
    } else {
        print!("{}", render_replay(&entries));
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

/// A side of `diff`: a store directory, or a profile's graph on the `--store`.
fn side(global: &Global, selection: &Selection, spec: &str) -> Result<(String, InstanceSet, Store)> {
    let path = Path::new(spec);
    if path.join("objects").is_dir() {
        let store = Store::open(path)?;
        let set = engine::instances_of_store(&store)?;
        return Ok((format!("store {spec}"), set, store));
    }
    let selection =
        Selection { profile: spec.to_string(), dataset: selection.dataset.clone(), set: selection.set.clone() };
    let s = session(global, &selection)?;
    Ok((format!("profile {}", s.profile.name), engine::instances_of_graph(&s.pipeline.graph), s.store))
}

/// A CSV file of the report, as rows of (column, value) in file order. Quoted fields (which
/// may hold commas and doubled quotes) are read as RFC 4180 has them.
type Rows = Vec<Vec<(String, String)>>;

fn parse_csv(text: &str) -> Rows {
    let mut records: Vec<Vec<String>> = Vec::new();
    let (mut record, mut field, mut quoted) = (Vec::new(), String::new(), false);
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        match (c, quoted) {
            ('"', true) if chars.peek() == Some(&'"') => {
                field.push('"');
                chars.next();
            }
            ('"', _) => quoted = !quoted,
            (',', false) => record.push(std::mem::take(&mut field)),
            ('\n', false) => {
                record.push(std::mem::take(&mut field));
                records.push(std::mem::take(&mut record));
            }
            ('\r', false) => {}
            (c, _) => field.push(c),
        }
    }
    if !field.is_empty() || !record.is_empty() {
        record.push(field);
        records.push(record);
    }
    let mut records = records.into_iter();
    let header = records.next().unwrap_or_default();
    records.map(|r| header.iter().cloned().zip(r).collect()).collect()
}

/// Every CSV table of the report on one side (Table I, decoders, statistics...), by file name,
/// if that side's report instance is in its store.
fn report_tables(set: &InstanceSet, store: &Store) -> Option<BTreeMap<String, Rows>> {
    let (_, (key, _)) = set.iter().find(|(identity, _)| identity.starts_with("report["))?;
    let dir = store.out_dir(key);
    let mut tables = BTreeMap::new();
    for entry in std::fs::read_dir(&dir).ok()?.flatten() {
        let name = entry.file_name().to_string_lossy().to_string();
        if name.ends_with(".csv") {
            tables.insert(name, parse_csv(&std::fs::read_to_string(entry.path()).ok()?));
        }
    }
    Some(tables)
}

/// A cell that differs between two reports' tables: the row (its first column's value), the
/// column, and the two values.
#[derive(Serialize)]
struct CellChange {
    row: String,
    column: String,
    a: Option<String>,
    b: Option<String>,
}

/// Rows are matched by their leading columns, as few as tell every row of both tables apart
/// (Table I's method; run_stats' condition, alpha and seed; ...).
fn table_changes(a: &Rows, b: &Rows) -> Vec<CellChange> {
    let label =
        |row: &Vec<(String, String)>, k: usize| row.iter().take(k).map(|c| c.1.as_str()).collect::<Vec<_>>().join("/");
    let unique = |rows: &Rows, k: usize| {
        rows.iter().map(|r| label(r, k)).collect::<std::collections::HashSet<_>>().len() == rows.len()
    };
    let widest = a.iter().chain(b).map(Vec::len).max().unwrap_or(1);
    let k = (1..=widest).find(|&k| unique(a, k) && unique(b, k)).unwrap_or(widest);
    let by_row = |rows: &Rows| -> BTreeMap<String, BTreeMap<String, String>> {
        rows.iter().map(|r| (label(r, k), r.iter().cloned().collect())).collect()
    };
    let (a, b) = (by_row(a), by_row(b));
    let mut changes = Vec::new();
    let rows: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    for row in rows {
        let (ra, rb) = (a.get(row), b.get(row));
        let columns: std::collections::BTreeSet<&String> = ra.into_iter().chain(rb).flat_map(|r| r.keys()).collect();
        for column in columns {
            let (va, vb) = (ra.and_then(|r| r.get(column)).cloned(), rb.and_then(|r| r.get(column)).cloned());
            if va != vb {
                changes.push(CellChange { row: row.clone(), column: column.clone(), a: va, b: vb });
            }
        }
    }
    changes
}

/// Each table's differing cells, for every table either report has.
fn tables_changes(a: &BTreeMap<String, Rows>, b: &BTreeMap<String, Rows>) -> BTreeMap<String, Vec<CellChange>> {
    let empty = Rows::new();
    let names: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    names
        .into_iter()
        .map(|n| (n.clone(), table_changes(a.get(n).unwrap_or(&empty), b.get(n).unwrap_or(&empty))))
        .collect()
}

/// Differing cells shown per table before the rest is counted.
const CELLS_SHOWN: usize = 12;

pub fn diff(global: &Global, selection: &Selection, a: &str, b: &str, json: bool) -> Result<u8> {
    let (label_a, set_a, store_a) = side(global, selection, a)?;
    let (label_b, set_b, store_b) = side(global, selection, b)?;
    let entries = engine::diff(&set_a, &set_b);
    let tables = match (report_tables(&set_a, &store_a), report_tables(&set_b, &store_b)) {
        (Some(ta), Some(tb)) => Some(tables_changes(&ta, &tb)),
        _ => None,
    };
    if json {
        let value = serde_json::json!({ "a": label_a, "b": label_b, "differences": entries, "tables": tables });
        println!("{}", serde_json::to_string_pretty(&value)?);
        return Ok(exit::OK);
    }
    print!("{}", render_diff(&label_a, set_a.len(), &label_b, set_b.len(), &entries));
    let Some(tables) = tables else {
        println!("Report tables: not compared (a side has no finished report)");
        return Ok(exit::OK);
    };
    let differing: Vec<(&String, &Vec<CellChange>)> = tables.iter().filter(|(_, c)| !c.is_empty()).collect();
    if differing.is_empty() {
        println!("Report tables: all {} equal, cell for cell", tables.len());
        return Ok(exit::OK);
    }
    println!("Report tables: {} of {} differ", differing.len(), tables.len());
    for (name, cells) in differing {
        println!("  {name}: {} cells differ", cells.len());
        let show = |v: &Option<String>| v.clone().unwrap_or_else(|| "-".into());
        for c in cells.iter().take(CELLS_SHOWN) {
            println!("    {}: {} {} -> {}", c.row, c.column, show(&c.a), show(&c.b));
        }
        if cells.len() > CELLS_SHOWN {
            println!("    ... {} more (--json lists every cell)", cells.len() - CELLS_SHOWN);
        }
    }
    Ok(exit::OK)
}

fn render_diff(label_a: &str, n_a: usize, label_b: &str, n_b: usize, entries: &[DiffEntry]) -> String {
    let mut out = format!("A: {label_a} ({n_a} instances)\nB: {label_b} ({n_b} instances)\n");
    if entries.is_empty() {
        out.push_str("no differences: every instance has the same key on both sides\n");
        return out;
    }
    for entry in entries {
        match entry {
            DiffEntry::OnlyInA { identity, key } => out.push_str(&format!("  only in A  {identity} {}\n", &key[..12])),
            DiffEntry::OnlyInB { identity, key } => out.push_str(&format!("  only in B  {identity} {}\n", &key[..12])),
            DiffEntry::Changed { identity, key_a, key_b, parts, changes } => {
                out.push_str(&format!(
                    "  changed    {identity} {} -> {} ({})\n",
                    &key_a[..12],
                    &key_b[..12],
                    parts.join(", ")
                ));
                for c in changes {
                    out.push_str(&format!("             - {c}\n"));
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_fields_may_be_quoted_with_commas_and_doubled_quotes() {
        let rows = parse_csv("claim,verdict\r\n\"(a) faster, sooner\",\"says \"\"no\"\"\"\nb,yes\n");
        assert_eq!(rows.len(), 2);
        assert_eq!(
            rows[0],
            [
                ("claim".to_string(), "(a) faster, sooner".to_string()),
                ("verdict".to_string(), "says \"no\"".to_string())
            ]
        );
        assert_eq!(rows[1][1].1, "yes");
    }

    #[test]
    fn table_changes_match_rows_by_as_few_leading_columns_as_tell_them_apart() {
        let a = parse_csv("subject,auc\ns02,0.9\ns03,0.7\n");
        let b = parse_csv("subject,auc\ns03,0.7\ns02,0.8\ns04,0.6\n");
        let changes: Vec<String> =
            table_changes(&a, &b).iter().map(|c| format!("{} {} {:?} {:?}", c.row, c.column, c.a, c.b)).collect();
        assert_eq!(
            changes,
            ["s02 auc Some(\"0.9\") Some(\"0.8\")", "s04 auc None Some(\"0.6\")", "s04 subject None Some(\"s04\")"]
        );
        let a = parse_csv("condition,seed,auc\nrlihf,1,0.5\nrlihf,2,0.6\n");
        let b = parse_csv("condition,seed,auc\nrlihf,1,0.5\nrlihf,2,0.7\n");
        let changes: Vec<String> = table_changes(&a, &b).iter().map(|c| format!("{} {}", c.row, c.column)).collect();
        assert_eq!(changes, ["rlihf/2 auc"]);
    }
}
