//! Table I: success rate, path efficiency and mean collisions per condition, as mean ± SD over
//! **all final-evaluation episodes of all runs** of the condition (the paper does not say over
//! what it averaged; pooling episodes is the reading closest to its large SDs). SD is the
//! population SD (ddof = 0, numpy's default), so a condition of N runs x K episodes gives the
//! SD of N*K numbers.

use crate::data::{CondKey, FinalEpisode, RunView, by_condition, fmt_alpha, parse_label};
use crate::stats::{mean, std_dev};

/// Mean and SD of one cell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stat {
    pub mean: f64,
    pub std: f64,
}

impl Stat {
    fn of(x: &[f64]) -> Option<Stat> {
        Some(Stat { mean: mean(x)?, std: std_dev(x, 0)? })
    }
}

/// One row of Table I.
#[derive(Debug, Clone, PartialEq)]
pub struct Table1Row {
    pub key: CondKey,
    pub method: String,
    pub runs: usize,
    pub episodes: usize,
    /// K when every run has the same number of final-evaluation episodes.
    pub episodes_per_run: Option<usize>,
    pub success: Option<Stat>,
    pub path_efficiency: Option<Stat>,
    pub collisions: Option<Stat>,
    /// Labels of the missing runs that belong to this row.
    pub missing: Vec<String>,
}

/// Our Table I.
#[derive(Debug, Clone, PartialEq)]
pub struct Table1 {
    pub rows: Vec<Table1Row>,
    /// Missing labels that name no condition (not part of Table I).
    pub unattributed_missing: Vec<String>,
}

/// One row of the paper's published Table I.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PaperRow {
    /// `None`: RL sparse.
    pub alpha: Option<f64>,
    pub success: (f64, f64),
    pub path_efficiency: (f64, f64),
    pub collisions: (f64, f64),
}

/// The paper's Table I (mean ± std), from "Accelerating Reinforcement Learning via
/// Error-Related Human Brain Signals" (Kim, Shin, Jang), Table I, as transcribed in
/// shared/ANCHORS.md and paper/rlihf-errp.tex (`tab:table`).
pub const PAPER_TABLE1: [PaperRow; 6] = [
    PaperRow { alpha: None, success: (0.22, 0.38), path_efficiency: (0.64, 0.24), collisions: (2.54, 9.49) },
    PaperRow { alpha: Some(0.1), success: (0.33, 0.43), path_efficiency: (0.65, 0.24), collisions: (2.98, 9.91) },
    PaperRow { alpha: Some(0.2), success: (0.30, 0.43), path_efficiency: (0.71, 0.24), collisions: (3.74, 15.79) },
    PaperRow { alpha: Some(0.3), success: (0.37, 0.45), path_efficiency: (0.69, 0.24), collisions: (2.41, 9.03) },
    PaperRow { alpha: Some(0.4), success: (0.26, 0.42), path_efficiency: (0.77, 0.25), collisions: (3.40, 15.72) },
    PaperRow { alpha: Some(0.5), success: (0.14, 0.32), path_efficiency: (0.73, 0.27), collisions: (1.86, 15.17) },
];

impl PaperRow {
    pub fn key(&self) -> CondKey {
        self.alpha.map_or(CondKey::Sparse, CondKey::alpha)
    }
}

fn row(key: CondKey, runs: &[&RunView], missing: Vec<String>) -> Table1Row {
    let eps: Vec<FinalEpisode> = runs.iter().flat_map(|r| r.final_episodes.iter().copied()).collect();
    let counts: Vec<usize> = runs.iter().map(|r| r.final_episodes.len()).collect();
    let k = counts.first().copied().filter(|k| counts.iter().all(|c| c == k));
    let success: Vec<f64> = eps.iter().map(|e| f64::from(u8::from(e.success))).collect();
    let path: Vec<f64> = eps.iter().map(|e| e.path_efficiency).collect();
    let coll: Vec<f64> = eps.iter().map(|e| e.collisions).collect();
    Table1Row {
        key,
        method: key.method(),
        runs: runs.len(),
        episodes: eps.len(),
        episodes_per_run: k,
        success: Stat::of(&success),
        path_efficiency: Stat::of(&path),
        collisions: Stat::of(&coll),
        missing,
    }
}

impl Table1 {
    /// Pools the final evaluations by condition; conditions named only by missing labels get
    /// an empty row, so the gap shows in the table itself.
    pub fn new(runs: &[RunView], missing: &[String]) -> Table1 {
        let groups = by_condition(runs);
        let mut keys: Vec<CondKey> = groups.keys().copied().collect();
        let mut unattributed = Vec::new();
        let mut missing_of: Vec<(CondKey, String)> = Vec::new();
        for label in missing {
            match parse_label(label).key {
                Some(k) => {
                    missing_of.push((k, label.clone()));
                    keys.push(k);
                }
                None => unattributed.push(label.clone()),
            }
        }
        keys.sort();
        keys.dedup();
        let rows = keys
            .into_iter()
            .map(|k| {
                let m = missing_of.iter().filter(|(mk, _)| *mk == k).map(|(_, l)| l.clone()).collect();
                row(k, groups.get(&k).map_or(&[][..], |v| v.as_slice()), m)
            })
            .collect();
        Table1 { rows, unattributed_missing: unattributed }
    }

    /// Table I as Markdown, with its caption.
    pub fn markdown(&self) -> String {
        let mut s = String::from(CAPTION_MD);
        s.push_str("\n\n| Method | Success rate | Path efficiency | Mean collision | N runs × K episodes |\n");
        s.push_str("|---|---|---|---|---|\n");
        for r in &self.rows {
            s.push_str(&format!(
                "| {} | {} | {} | {} | {} |\n",
                r.method,
                cell(r.success, "—"),
                cell(r.path_efficiency, "—"),
                cell(r.collisions, "—"),
                size(r)
            ));
        }
        s
    }

    /// Table I as LaTeX (booktabs), laid out as the paper's `tab:table`.
    pub fn latex(&self) -> String {
        let mut s = String::new();
        s.push_str("% Table I, generated by make-paper (report crate). Needs \\usepackage{booktabs}.\n");
        s.push_str("\\begin{table}[t]\n    \\centering\n");
        s.push_str(&format!("    \\caption{{{}}}\n", self.latex_caption()));
        s.push_str("    \\label{tab:table}\n    \\renewcommand{\\arraystretch}{1.2}\n");
        s.push_str("    \\begin{tabular}{l c c c}\n        \\toprule\n");
        s.push_str(
            "        \\textbf{Method} & \\textbf{Success Rate} & \\textbf{Path Eff.} & \\textbf{Mean Collision} \\\\\n",
        );
        s.push_str("        \\midrule\n");
        for r in &self.rows {
            s.push_str(&format!(
                "        {} & {} & {} & {} \\\\\n",
                latex_method(r.key),
                latex_cell(r.success),
                latex_cell(r.path_efficiency),
                latex_cell(r.collisions)
            ));
        }
        s.push_str("        \\bottomrule\n    \\end{tabular}\n\\end{table}\n");
        s
    }

    fn latex_caption(&self) -> String {
        let sizes: Vec<String> = self
            .rows
            .iter()
            .map(|r| format!("{}: {}", latex_method(r.key), size(r).replace('×', "$\\times$")))
            .collect();
        format!(
            "Comparison of success rate, path efficiency, and mean collision between sparse and RLIHF reward settings. \
             Mean $\\pm$ SD (population) over all final-evaluation episodes of all runs of each condition \
             (N runs $\\times$ K episodes; {}).",
            sizes.join("; ")
        )
    }

    /// Table I as CSV: full precision, one row per condition.
    pub fn csv(&self) -> String {
        let mut s = String::from(
            "method,condition,alpha,runs,episodes,episodes_per_run,success_mean,success_std,path_efficiency_mean,path_efficiency_std,collisions_mean,collisions_std,missing_runs\n",
        );
        for r in &self.rows {
            let cond = if r.key == CondKey::Sparse { "sparse" } else { "rlihf" };
            s.push_str(&format!(
                "{},{},{},{},{},{},{},{},{},{}\n",
                r.method,
                cond,
                fmt_alpha(r.key.alpha_value()),
                r.runs,
                r.episodes,
                r.episodes_per_run.map_or(String::new(), |k| k.to_string()),
                csv_stat(r.success),
                csv_stat(r.path_efficiency),
                csv_stat(r.collisions),
                r.missing.len()
            ));
        }
        s
    }
}

const CAPTION_MD: &str = "**Table I (ours).** Success rate, path efficiency and mean collisions at the final \
evaluation. Each cell: mean ± SD (population SD, ddof = 0) over **all final-evaluation episodes of all runs** of \
the condition; the last column gives N runs × K episodes per run. The paper does not say what its ± is over.";

/// `0.22 ± 0.38`, or `empty` without data.
pub fn cell(s: Option<Stat>, empty: &str) -> String {
    s.map_or(empty.to_string(), |s| format!("{:.2} ± {:.2}", s.mean, s.std))
}

fn latex_cell(s: Option<Stat>) -> String {
    s.map_or("--".to_string(), |s| format!("{:.2} $\\pm$ {:.2}", s.mean, s.std))
}

fn latex_method(k: CondKey) -> String {
    match k {
        CondKey::Sparse => "RL sparse".into(),
        CondKey::Alpha(_) => format!("RLIHF (\\( \\alpha={} \\))", fmt_alpha(k.alpha_value())),
    }
}

fn csv_stat(s: Option<Stat>) -> String {
    s.map_or(",".to_string(), |s| format!("{},{}", s.mean, s.std))
}

/// `2 × 3`, `2 runs, 7 episodes`, with `, 1 missing` when runs of the row are missing.
pub fn size(r: &Table1Row) -> String {
    let mut s = match r.episodes_per_run {
        Some(k) => format!("{} × {k}", r.runs),
        None => format!("{} runs, {} episodes", r.runs, r.episodes),
    };
    if !r.missing.is_empty() {
        s.push_str(&format!(", {} missing", r.missing.len()));
    }
    s
}
