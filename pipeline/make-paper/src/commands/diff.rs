//! `make-paper diff A B`: what differs between two stores or profiles, instance by instance
//! (keys and what made them differ), and cell by cell in their reports' CSV tables.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Result;
use engine::{DiffEntry, InstanceSet, Store};
use report::csv::Rows;
use serde::Serialize;

use super::session;
use crate::{Global, Selection, exit};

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

/// Every CSV table of the report on one side (Table I, decoders, statistics...), by file name,
/// if that side's report instance is in its store.
fn report_tables(set: &InstanceSet, store: &Store) -> Option<BTreeMap<String, Rows>> {
    let (_, (key, _)) = set.iter().find(|(identity, _)| identity.starts_with("report["))?;
    let dir = store.out_dir(key);
    let mut tables = BTreeMap::new();
    for entry in std::fs::read_dir(&dir).ok()?.flatten() {
        let name = entry.file_name().to_string_lossy().to_string();
        if name.ends_with(".csv") {
            tables.insert(name, report::csv::parse(&std::fs::read_to_string(entry.path()).ok()?));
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
        outln!("{}", serde_json::to_string_pretty(&value)?);
        return Ok(exit::OK);
    }
    out!("{}", render_diff(&label_a, set_a.len(), &label_b, set_b.len(), &entries));
    let Some(tables) = tables else {
        outln!("Report tables: not compared (a side has no finished report)");
        return Ok(exit::OK);
    };
    let differing: Vec<(&String, &Vec<CellChange>)> = tables.iter().filter(|(_, c)| !c.is_empty()).collect();
    if differing.is_empty() {
        outln!("Report tables: all {} equal, cell for cell", tables.len());
        return Ok(exit::OK);
    }
    outln!("Report tables: {} of {} differ", differing.len(), tables.len());
    for (name, cells) in differing {
        outln!("  {name}: {} cells differ", cells.len());
        let show = |v: &Option<String>| v.clone().unwrap_or_else(|| "-".into());
        for c in cells.iter().take(CELLS_SHOWN) {
            outln!("    {}: {} {} -> {}", c.row, c.column, show(&c.a), show(&c.b));
        }
        if cells.len() > CELLS_SHOWN {
            outln!("    ... {} more (--json lists every cell)", cells.len() - CELLS_SHOWN);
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
    fn table_changes_match_rows_by_as_few_leading_columns_as_tell_them_apart() {
        let a = report::csv::parse("subject,auc\ns02,0.9\ns03,0.7\n");
        let b = report::csv::parse("subject,auc\ns03,0.7\ns02,0.8\ns04,0.6\n");
        let changes: Vec<String> =
            table_changes(&a, &b).iter().map(|c| format!("{} {} {:?} {:?}", c.row, c.column, c.a, c.b)).collect();
        assert_eq!(
            changes,
            ["s02 auc Some(\"0.9\") Some(\"0.8\")", "s04 auc None Some(\"0.6\")", "s04 subject None Some(\"s04\")"]
        );
        let a = report::csv::parse("condition,seed,auc\nrlihf,1,0.5\nrlihf,2,0.6\n");
        let b = report::csv::parse("condition,seed,auc\nrlihf,1,0.5\nrlihf,2,0.7\n");
        let changes: Vec<String> = table_changes(&a, &b).iter().map(|c| format!("{} {}", c.row, c.column)).collect();
        assert_eq!(changes, ["rlihf/2 auc"]);
    }
}
