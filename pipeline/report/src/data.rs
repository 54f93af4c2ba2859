//! What the report reads from each run's metrics, as plain vectors, and the grouping of runs
//! into the conditions of Table I (sparse, and one row per RLIHF alpha).

use std::collections::BTreeMap;
use std::fmt;
use std::path::PathBuf;

use polars::prelude::DataFrame;

use crate::ReportError;
use crate::health::{CriticHealth, train_rows};
use crate::log::Condition;
use crate::metrics::{RunInfo, RunMetrics};
use crate::stages::{TaskProgress, episode_stages};

/// A Table I row: sparse RL, or RLIHF at one alpha (kept in millionths so it can be a key).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum CondKey {
    Sparse,
    Alpha(i64),
}

impl CondKey {
    /// The key of an RLIHF alpha.
    pub fn alpha(a: f64) -> CondKey {
        CondKey::Alpha((a * 1e6).round() as i64)
    }

    /// The key of a run.
    pub fn of(run: &RunInfo) -> CondKey {
        match run.run.condition {
            Condition::Sparse => CondKey::Sparse,
            Condition::Rlihf => CondKey::alpha(run.run.alpha),
        }
    }

    /// Alpha (0 for sparse).
    pub fn alpha_value(self) -> f64 {
        match self {
            CondKey::Sparse => 0.0,
            CondKey::Alpha(m) => m as f64 / 1e6,
        }
    }

    /// `RL sparse`, `RLIHF alpha = 0.3`.
    pub fn method(self) -> String {
        match self {
            CondKey::Sparse => "RL sparse".into(),
            CondKey::Alpha(_) => format!("RLIHF alpha = {}", fmt_alpha(self.alpha_value())),
        }
    }

    /// Short form for legends: `sparse`, `α = 0.3`.
    pub fn legend(self) -> String {
        match self {
            CondKey::Sparse => "sparse".into(),
            CondKey::Alpha(_) => format!("α = {}", fmt_alpha(self.alpha_value())),
        }
    }
}

impl fmt::Display for CondKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.method())
    }
}

/// Alpha without float noise: 0.3, not 0.30000000000000004.
pub fn fmt_alpha(a: f64) -> String {
    format!("{}", (a * 1e6).round() / 1e6)
}

/// One final-evaluation episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FinalEpisode {
    pub success: bool,
    pub path_efficiency: f64,
    pub collisions: f64,
}

/// A run as the report sees it.
#[derive(Debug, Clone)]
pub struct RunView {
    pub info: RunInfo,
    pub key: CondKey,
    /// (timestep, mean evaluation env return), by timestep.
    pub curve: Vec<(f64, f64)>,
    pub final_episodes: Vec<FinalEpisode>,
    /// Whether its critic stayed within what its rewards can pay.
    pub critic: CriticHealth,
    /// How far its training episodes got through the task's stages.
    pub progress: TaskProgress,
}

fn err(run: &RunInfo, e: polars::error::PolarsError) -> ReportError {
    ReportError::polars(PathBuf::from(format!("metrics[{}]", run.label())), e)
}

fn f64s(df: &DataFrame, name: &str) -> polars::error::PolarsResult<Vec<f64>> {
    Ok(df.column(name)?.f64()?.iter().map(|v| v.unwrap_or(f64::NAN)).collect())
}

fn curve_of(df: &DataFrame) -> polars::error::PolarsResult<Vec<(f64, f64)>> {
    let t: Vec<f64> = df.column("timestep")?.u64()?.iter().map(|v| v.unwrap_or(0) as f64).collect();
    let mut pts: Vec<(f64, f64)> = t.into_iter().zip(f64s(df, "eval_env_return")?).collect();
    pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    Ok(pts)
}

fn finals_of(df: &DataFrame) -> polars::error::PolarsResult<Vec<FinalEpisode>> {
    let success: Vec<bool> = df.column("success")?.bool()?.iter().map(|v| v.unwrap_or(false)).collect();
    let path = f64s(df, "path_efficiency")?;
    let coll: Vec<f64> = df.column("collisions")?.u32()?.iter().map(|v| f64::from(v.unwrap_or(0))).collect();
    Ok((0..success.len())
        .map(|i| FinalEpisode { success: success[i], path_efficiency: path[i], collisions: coll[i] })
        .collect())
}

impl RunView {
    /// Reads the columns the report needs; `gamma` is the discount the run's SAC used.
    pub fn new(m: &RunMetrics, gamma: f64) -> Result<RunView, ReportError> {
        let rows = train_rows(&m.train).map_err(|e| err(&m.run, e))?;
        let episodes = episode_stages(&m.episodes).map_err(|e| err(&m.run, e))?;
        Ok(RunView {
            info: m.run.clone(),
            key: CondKey::of(&m.run),
            curve: curve_of(&m.curve).map_err(|e| err(&m.run, e))?,
            final_episodes: finals_of(&m.final_eval).map_err(|e| err(&m.run, e))?,
            critic: CriticHealth::new(&rows, m.run.steps.max_reward, gamma),
            progress: TaskProgress::new(&episodes),
        })
    }

    pub fn label(&self) -> String {
        self.info.label()
    }
}

/// Runs by condition, each group sorted by (subject, seed), for deterministic output.
pub fn by_condition(runs: &[RunView]) -> BTreeMap<CondKey, Vec<&RunView>> {
    let mut out: BTreeMap<CondKey, Vec<&RunView>> = BTreeMap::new();
    for r in runs {
        out.entry(r.key).or_default().push(r);
    }
    for group in out.values_mut() {
        group.sort_by(|a, b| (&a.info.run.subject, a.info.run.seed).cmp(&(&b.info.run.subject, b.info.run.seed)));
    }
    out
}

/// What a run label (`sparse/seed1`, `a0.3/s02/seed1`, possibly wrapped as
/// `metrics[a0.3/s02/seed1]`) says about the run; fields it does not name are `None`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LabelParts {
    pub key: Option<CondKey>,
    pub subject: Option<String>,
    pub seed: Option<u64>,
}

/// Parses a run label leniently: tokens `sparse`, `a<alpha>` or `alpha=<alpha>`,
/// `s<digits>` (subject) and `seed<n>` or `seed=<n>`, separated by `/`, `,`, spaces or brackets.
pub fn parse_label(label: &str) -> LabelParts {
    let mut parts = LabelParts { key: None, subject: None, seed: None };
    for tok in label.split(['/', ',', ' ', '[', ']', '(', ')']) {
        let tok = tok.trim();
        if tok == "sparse" {
            parts.key = Some(CondKey::Sparse);
        } else if let Some(n) = tok.strip_prefix("seed").map(|r| r.trim_start_matches('=')) {
            parts.seed = n.parse().ok().or(parts.seed);
        } else if let Some(a) = tok.strip_prefix("alpha=").or_else(|| tok.strip_prefix('a')) {
            if let Ok(a) = a.parse::<f64>() {
                parts.key = Some(CondKey::alpha(a));
            }
        } else if tok.len() > 1 && tok.starts_with('s') && tok[1..].bytes().all(|b| b.is_ascii_digit()) {
            parts.subject = Some(tok.to_string());
        }
    }
    parts
}
