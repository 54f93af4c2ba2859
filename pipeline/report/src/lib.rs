//! Metrics tables, Table I, the figures and REPORT.md.
//!
//! Two stages of make-paper live here:
//! - `metrics[run]` ([`metrics::from_log`], [`metrics::RunMetrics::write`],
//!   [`tensorboard::events`]): one rollout's MCAP log to Parquet tables, so the report never
//!   has to reread the (large) logs, and to a TensorBoard event file of its training scalars;
//! - `report` ([`build`]): every run's metrics and every decoder's held-out scores to Table I
//!   (Markdown, LaTeX, CSV), Fig. 2, Fig. 3, the decoder figure, the learning-speed table, the
//!   statistics by run with a verdict per claim of the paper (`claims.csv`) and REPORT.md,
//!   which sets our numbers beside the paper's, and REPORT.html, the same text as one
//!   self-contained page with the figures interactive ([`html`]). Missing runs shrink the report and are named
//!   in it; they never stop it.
//!
//! All outputs are deterministic: the same inputs give byte-identical files.

pub mod byrun;
pub mod claims;
pub mod csv;
pub mod data;
mod error;
pub mod figures;
pub mod fixture;
pub mod health;
pub mod html;
pub mod log;
mod markdown;
pub mod metrics;
mod parquet_io;
pub mod schema;
pub mod speed;
pub mod stages;
pub mod stats;
pub mod table1;
pub mod tensorboard;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

pub use error::ReportError;
pub use metrics::{RunInfo, RunMetrics};

/// Everything the report is built from.
#[derive(Debug, Clone)]
pub struct ReportInputs {
    pub runs: Vec<RunMetrics>,
    /// Labels of runs in the grid that failed or have no metrics (`sparse/seed1`,
    /// `a0.3/s02/seed1`, ...): the report names them and the Table I cells they leave out.
    pub missing_runs: Vec<String>,
    pub decoders: Vec<DecoderSummary>,
    pub provenance: Provenance,
    pub options: ReportOptions,
    /// Where this reproduction's setting departs from the paper's (the profile says), shown as
    /// a table so no number is read as the paper's setting when it is not.
    pub deviations: Vec<Deviation>,
}

/// One way the reproduction departs from the paper: `aspect` (`task`, `timesteps per run`),
/// what the paper did, what we did.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Deviation {
    pub aspect: String,
    pub paper: String,
    pub ours: String,
}

/// One LOSO decoder's held-out scores (from the decoder stage's `metrics.json`).
#[derive(Debug, Clone, PartialEq)]
pub struct DecoderSummary {
    pub subject: String,
    pub balanced_accuracy: Option<f64>,
    pub auc: Option<f64>,
    pub tpr: Option<f64>,
    pub tnr: Option<f64>,
    pub n_epochs: usize,
    pub n_error: usize,
}

/// Where the numbers come from.
#[derive(Debug, Clone, PartialEq)]
pub struct Provenance {
    pub profile: String,
    pub profile_description: String,
    pub dataset: String,
    pub task: String,
    /// Instance label -> store key.
    pub keys: Vec<(String, String)>,
}

/// Report settings (the profile's `[report]` section).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReportOptions {
    /// Learning speed: the first timestep whose evaluation return reaches this.
    pub return_threshold: f64,
    /// The alpha Fig. 3 sets against sparse RL per subject (the paper: 0.3).
    pub fig3_alpha: f64,
    /// The runs' SAC discount, which bounds what an honest critic estimates ([`health`]).
    pub gamma: f64,
}

/// What [`build`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportOutputs {
    pub dir: PathBuf,
    /// File names inside `dir`, in writing order.
    pub files: Vec<String>,
    pub table1_rows: usize,
    pub runs: usize,
    pub missing_runs: usize,
}

/// Writes every report output into `out` (created if needed).
pub fn build(inputs: &ReportInputs, out: &Path) -> Result<ReportOutputs, ReportError> {
    std::fs::create_dir_all(out).map_err(|e| ReportError::io(out, e))?;
    let runs =
        inputs.runs.iter().map(|m| data::RunView::new(m, inputs.options.gamma)).collect::<Result<Vec<_>, _>>()?;
    let mut w = Writer { dir: out.to_path_buf(), files: Vec::new() };
    let table = table1::Table1::new(&runs, &inputs.missing_runs);
    w.text("table1.md", &table.markdown())?;
    w.text("table1.tex", &table.latex())?;
    w.text("table1.csv", &table.csv())?;
    let speed = speed::LearningSpeed::new(&runs, inputs.options.return_threshold);
    w.text("learning_speed.csv", &speed.csv())?;
    let decoders = markdown::sorted_decoders(&inputs.decoders);
    w.text("decoders.md", &markdown::decoders_markdown(&decoders))?;
    w.text("decoders.csv", &markdown::decoders_csv(&decoders))?;
    let figs = figures::Figures::new(&runs, &decoders, inputs.options.fig3_alpha);
    for name in figs.write_all(out)? {
        w.files.push(name);
    }
    let by_run = byrun::ByRun::new(&runs, inputs.options.return_threshold);
    w.text("run_stats.csv", &by_run.csv())?;
    let comparisons = sparse_comparisons(&by_run);
    w.text("comparisons.csv", &byrun::comparisons_csv(&comparisons))?;
    let claims = claims::claims(&by_run, inputs.options.fig3_alpha);
    w.text("claims.csv", &claims::csv(&claims))?;
    let parts = markdown::Parts {
        runs: &runs,
        table: &table,
        speed: &speed,
        by_run: &by_run,
        comparisons: &comparisons,
        claims: &claims,
        decoders: &decoders,
    };
    let report = markdown::report(inputs, &parts);
    w.text("REPORT.md", &report)?;
    let title = format!("make-paper report: profile {}", inputs.provenance.profile);
    w.text("REPORT.html", &html::page(&title, &report, &figs, &runs))?;
    Ok(ReportOutputs {
        dir: out.to_path_buf(),
        files: w.files,
        table1_rows: table.rows.len(),
        runs: runs.len(),
        missing_runs: inputs.missing_runs.len(),
    })
}

/// Every RLIHF condition against sparse RL on every per-run metric, paired by seed.
fn sparse_comparisons(by_run: &byrun::ByRun) -> Vec<byrun::Comparison> {
    let alphas: Vec<data::CondKey> = by_run.keys().into_iter().filter(|k| *k != data::CondKey::Sparse).collect();
    byrun::RunMetric::ALL
        .iter()
        .flat_map(|&m| alphas.iter().map(move |&k| (k, m)))
        .map(|(k, m)| by_run.compare(k, data::CondKey::Sparse, m))
        .collect()
}

struct Writer {
    dir: PathBuf,
    files: Vec<String>,
}

impl Writer {
    fn text(&mut self, name: &str, text: &str) -> Result<(), ReportError> {
        let path = self.dir.join(name);
        std::fs::write(&path, text).map_err(|e| ReportError::io(&path, e))?;
        self.files.push(name.to_string());
        Ok(())
    }
}
