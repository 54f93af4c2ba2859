//! Text output of the commands: aligned, stable columns (snapshot-tested in `snapshots/`).

use engine::{Decision, PlanItem};

/// Left-aligned columns, two spaces apart.
pub fn table(header: &[&str], rows: &[Vec<String>]) -> String {
    let mut widths: Vec<usize> = header.iter().map(|h| h.len()).collect();
    for row in rows {
        for (w, cell) in widths.iter_mut().zip(row) {
            *w = (*w).max(cell.chars().count());
        }
    }
    let line = |cells: Vec<String>| {
        let padded: Vec<String> = cells.iter().zip(&widths).map(|(c, w)| format!("{c:<w$}")).collect();
        format!("  {}\n", padded.join("  ").trim_end())
    };
    let mut out = line(header.iter().map(|h| h.to_string()).collect());
    for row in rows {
        out.push_str(&line(row.clone()));
    }
    out
}

pub fn plan(profile: &str, items: &[PlanItem]) -> String {
    let to_run = items.iter().filter(|i| i.status == Decision::Run).count();
    let mut out =
        format!("profile {profile}: {} instances, {} cached, {to_run} to run\n\n", items.len(), items.len() - to_run);
    let rows: Vec<Vec<String>> = items
        .iter()
        .map(|i| {
            let status = match i.status {
                Decision::Cached => "cached",
                Decision::Run => "run",
            };
            vec![status.to_string(), i.identity.clone(), i.key[..12].to_string(), i.reason.clone()]
        })
        .collect();
    out.push_str(&table(&["STATUS", "INSTANCE", "KEY", "REASON"], &rows));
    out
}

pub fn bytes(n: u64) -> String {
    match n {
        n if n >= 1 << 30 => format!("{:.1} GiB", n as f64 / (1u64 << 30) as f64),
        n if n >= 1 << 20 => format!("{:.1} MiB", n as f64 / (1u64 << 20) as f64),
        n if n >= 1 << 10 => format!("{:.1} KiB", n as f64 / 1024.0),
        n => format!("{n} B"),
    }
}
