//! `metrics[run]`: one rollout's MCAP log -> three polars tables and `run.json`.
//!
//! - `episodes`: one row per training episode (`/rl/episode`).
//! - `curve`: one row per evaluation timestep (periodic and final `/rl/eval`), with the mean
//!   returns of the training episodes that ended since the previous evaluation, so the learning
//!   curve can be drawn from evaluation returns (what Fig. 2 and 3 show) or training returns.
//! - `final_eval`: the final evaluation's episodes, what Table I pools.
//! - `train`: one row per training episode (`/rl/train`): losses, entropy coefficient, mean Q
//!   and the returns by source, what SAC users watch (also as TensorBoard events:
//!   [`crate::tensorboard`]).
//!
//! Every table repeats the run's identity (condition, alpha, subject, seed) so tables of many
//! runs can simply be concatenated.

use std::path::Path;

use polars::prelude::{AnyValue, Column, DataFrame, IntoColumn, NamedFrom, Series};
use serde::{Deserialize, Serialize};

use crate::ReportError;
use crate::log::{Condition, EpisodeMessage, EvalMessage, RunLog, RunMessage, StepSummary, TrainMessage, read_log};
use crate::parquet_io::{read_table, write_table};
use crate::schema::Table;

/// The run's identity and settings (the `/rl/run` message) plus the step summary; `run.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunInfo {
    pub run: RunMessage,
    pub steps: StepSummary,
}

impl RunInfo {
    /// The instance label make-paper uses: `sparse/seed1`, `a0.3/s02/seed1`.
    pub fn label(&self) -> String {
        let r = &self.run;
        match (r.condition, &r.subject) {
            (Condition::Rlihf, Some(s)) => format!("a{}/{s}/seed{}", r.alpha, r.seed),
            (Condition::Rlihf, None) => format!("a{}/seed{}", r.alpha, r.seed),
            (Condition::Sparse, _) => format!("sparse/seed{}", r.seed),
        }
    }
}

/// One run's metrics: its identity and the four tables (schemas in `schemas/metrics_*`).
#[derive(Debug, Clone)]
pub struct RunMetrics {
    pub run: RunInfo,
    pub episodes: DataFrame,
    pub curve: DataFrame,
    pub final_eval: DataFrame,
    pub train: DataFrame,
}

/// File name of the run's identity inside a metrics directory.
pub const RUN_FILE: &str = "run.json";

/// Reads a rollout log and builds its metrics tables.
pub fn from_mcap(path: &Path) -> Result<RunMetrics, ReportError> {
    from_log(&read_log(path)?, path)
}

/// The metrics tables of a log read from `source` (named in errors).
pub fn from_log(log: &RunLog, source: &Path) -> Result<RunMetrics, ReportError> {
    let run = RunInfo { run: log.run.clone(), steps: log.steps.clone() };
    let p = |e| ReportError::polars(source, e);
    Ok(RunMetrics {
        episodes: episodes_frame(&run.run, &log.episodes).map_err(p)?,
        curve: curve_frame(&run.run, &curve_rows(log)).map_err(p)?,
        final_eval: final_frame(&run.run, final_evaluation(log)).map_err(p)?,
        train: train_from_log(log, source)?,
        run,
    })
}

/// The training-scalar table alone of a rollout log (what `inspect` shows of a rollout).
pub fn train_from_log(log: &RunLog, source: &Path) -> Result<DataFrame, ReportError> {
    train_frame(&log.run, &log.train).map_err(|e| ReportError::polars(source, e))
}

impl RunMetrics {
    /// Writes `episodes.parquet`, `curve.parquet`, `final.parquet`, `train.parquet` and
    /// `run.json` into `dir`.
    pub fn write(&self, dir: &Path) -> Result<(), ReportError> {
        std::fs::create_dir_all(dir).map_err(|e| ReportError::io(dir, e))?;
        write_table(&self.episodes, Table::Episodes, &dir.join(Table::Episodes.file_name()))?;
        write_table(&self.curve, Table::Curve, &dir.join(Table::Curve.file_name()))?;
        write_table(&self.final_eval, Table::Final, &dir.join(Table::Final.file_name()))?;
        write_table(&self.train, Table::Train, &dir.join(Table::Train.file_name()))?;
        let path = dir.join(RUN_FILE);
        let mut json = serde_json::to_string_pretty(&self.run)
            .map_err(|source| ReportError::RunJson { path: path.clone(), source })?;
        json.push('\n');
        std::fs::write(&path, json).map_err(|e| ReportError::io(&path, e))
    }
}

/// Reads a metrics directory written by [`RunMetrics::write`].
pub fn read(dir: &Path) -> Result<RunMetrics, ReportError> {
    let path = dir.join(RUN_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| ReportError::io(&path, e))?;
    let run: RunInfo = serde_json::from_str(&text).map_err(|source| ReportError::RunJson { path, source })?;
    Ok(RunMetrics {
        run,
        episodes: read_table(Table::Episodes, &dir.join(Table::Episodes.file_name()))?,
        curve: read_table(Table::Curve, &dir.join(Table::Curve.file_name()))?,
        final_eval: read_table(Table::Final, &dir.join(Table::Final.file_name()))?,
        train: read_table(Table::Train, &dir.join(Table::Train.file_name()))?,
    })
}

/// The last row of a table, column by column, as JSON values (`[]` for an empty table).
pub fn last_row(table: &DataFrame) -> Vec<(String, serde_json::Value)> {
    let Some(last) = table.height().checked_sub(1) else { return Vec::new() };
    let json = |v: AnyValue| match v {
        AnyValue::Null => serde_json::Value::Null,
        AnyValue::Boolean(b) => b.into(),
        AnyValue::String(s) => s.into(),
        AnyValue::UInt32(x) => x.into(),
        AnyValue::UInt64(x) => x.into(),
        AnyValue::Float64(x) => x.into(),
        other => other.to_string().into(),
    };
    table.columns().iter().map(|c| (c.name().to_string(), c.get(last).map(json).unwrap_or_default())).collect()
}

/// The identity columns every table starts with, repeated `n` times.
fn run_columns(run: &RunMessage, n: usize) -> Vec<Column> {
    let subject: Vec<Option<&str>> = vec![run.subject.as_deref(); n];
    vec![
        Series::new("condition".into(), vec![run.condition.as_str(); n]).into_column(),
        Series::new("alpha".into(), vec![run.alpha; n]).into_column(),
        Series::new("subject".into(), subject).into_column(),
        Series::new("seed".into(), vec![run.seed; n]).into_column(),
    ]
}

fn frame(run: &RunMessage, n: usize, rest: Vec<Column>) -> polars::error::PolarsResult<DataFrame> {
    let mut columns = run_columns(run, n);
    columns.extend(rest);
    DataFrame::new(n, columns)
}

fn col<T, P: ?Sized>(name: &str, values: T) -> Column
where
    Series: NamedFrom<T, P>,
{
    Series::new(name.into(), values).into_column()
}

fn episodes_frame(run: &RunMessage, eps: &[EpisodeMessage]) -> polars::error::PolarsResult<DataFrame> {
    let rest = vec![
        col("episode", eps.iter().map(|e| e.episode).collect::<Vec<u32>>()),
        col("timestep", eps.iter().map(|e| e.timestep).collect::<Vec<u64>>()),
        col("success", eps.iter().map(|e| e.success).collect::<Vec<bool>>()),
        col("path_efficiency", eps.iter().map(|e| e.path_efficiency).collect::<Vec<f64>>()),
        col("collisions", eps.iter().map(|e| e.collisions).collect::<Vec<u32>>()),
        col("length", eps.iter().map(|e| e.length).collect::<Vec<u32>>()),
        col("held_steps", eps.iter().map(|e| e.held_steps).collect::<Vec<u32>>()),
        col("lifted_steps", eps.iter().map(|e| e.lifted_steps).collect::<Vec<u32>>()),
        col("success_steps", eps.iter().map(|e| e.success_steps).collect::<Vec<u32>>()),
        col("env_return", eps.iter().map(|e| e.env_return).collect::<Vec<f64>>()),
        col("total_return", eps.iter().map(|e| e.total_return).collect::<Vec<f64>>()),
    ];
    frame(run, eps.len(), rest)
}

fn train_frame(run: &RunMessage, rows: &[TrainMessage]) -> polars::error::PolarsResult<DataFrame> {
    let opt = |f: fn(&TrainMessage) -> Option<f64>| rows.iter().map(f).collect::<Vec<Option<f64>>>();
    let rest = vec![
        col("episode", rows.iter().map(|t| t.episode).collect::<Vec<u32>>()),
        col("timestep", rows.iter().map(|t| t.timestep).collect::<Vec<u64>>()),
        col("updates", rows.iter().map(|t| t.updates).collect::<Vec<u64>>()),
        col("total_updates", rows.iter().map(|t| t.total_updates).collect::<Vec<u64>>()),
        col("actor_loss", opt(|t| t.actor_loss)),
        col("critic_loss", opt(|t| t.critic_loss)),
        col("entropy_coef", opt(|t| t.entropy_coef)),
        col("entropy", opt(|t| t.entropy)),
        col("mean_q", opt(|t| t.mean_q)),
        col("env_return", rows.iter().map(|t| t.env_return).collect::<Vec<f64>>()),
        col("feedback_return", rows.iter().map(|t| t.feedback_return).collect::<Vec<f64>>()),
    ];
    frame(run, rows.len(), rest)
}

/// One point of the learning curve.
#[derive(Debug, Clone, PartialEq)]
pub struct CurveRow {
    pub timestep: u64,
    pub is_final: bool,
    pub eval_episodes: u32,
    pub eval_env_return: f64,
    pub eval_success_rate: f64,
    pub eval_path_efficiency: f64,
    pub eval_collisions: f64,
    pub train_episodes: u32,
    pub train_env_return: Option<f64>,
    pub train_total_return: Option<f64>,
}

fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

/// The evaluation grid, one evaluation per timestep: where a periodic evaluation and the final
/// one share a timestep, the final one stands for it.
fn grid(evaluations: &[EvalMessage]) -> Vec<&EvalMessage> {
    let mut out: Vec<&EvalMessage> = Vec::with_capacity(evaluations.len());
    for e in evaluations {
        match out.last_mut() {
            Some(last) if last.timestep == e.timestep => {
                if e.is_final {
                    *last = e;
                }
            }
            _ => out.push(e),
        }
    }
    out
}

/// Curve rows: each evaluation with the training episodes that ended in
/// (previous grid timestep, this timestep].
pub fn curve_rows(log: &RunLog) -> Vec<CurveRow> {
    let mut prev: Option<u64> = None;
    let mut rows = Vec::new();
    for e in grid(&log.evaluations) {
        let window: Vec<&EpisodeMessage> = log
            .episodes
            .iter()
            .filter(|ep| ep.timestep <= e.timestep && prev.is_none_or(|p| ep.timestep > p))
            .collect();
        rows.push(curve_row(e, &window));
        prev = Some(e.timestep);
    }
    rows
}

fn curve_row(e: &EvalMessage, window: &[&EpisodeMessage]) -> CurveRow {
    CurveRow {
        timestep: e.timestep,
        is_final: e.is_final,
        eval_episodes: e.episodes.len() as u32,
        eval_env_return: e.mean_env_return,
        eval_success_rate: e.success_rate,
        eval_path_efficiency: mean(e.episodes.iter().map(|x| x.path_efficiency)).unwrap_or(f64::NAN),
        eval_collisions: mean(e.episodes.iter().map(|x| f64::from(x.collisions))).unwrap_or(f64::NAN),
        train_episodes: window.len() as u32,
        train_env_return: mean(window.iter().map(|x| x.env_return)),
        train_total_return: mean(window.iter().map(|x| x.total_return)),
    }
}

fn curve_frame(run: &RunMessage, rows: &[CurveRow]) -> polars::error::PolarsResult<DataFrame> {
    let rest = vec![
        col("timestep", rows.iter().map(|r| r.timestep).collect::<Vec<u64>>()),
        col("final", rows.iter().map(|r| r.is_final).collect::<Vec<bool>>()),
        col("eval_episodes", rows.iter().map(|r| r.eval_episodes).collect::<Vec<u32>>()),
        col("eval_env_return", rows.iter().map(|r| r.eval_env_return).collect::<Vec<f64>>()),
        col("eval_success_rate", rows.iter().map(|r| r.eval_success_rate).collect::<Vec<f64>>()),
        col("eval_path_efficiency", rows.iter().map(|r| r.eval_path_efficiency).collect::<Vec<f64>>()),
        col("eval_collisions", rows.iter().map(|r| r.eval_collisions).collect::<Vec<f64>>()),
        col("train_episodes", rows.iter().map(|r| r.train_episodes).collect::<Vec<u32>>()),
        col("train_env_return", rows.iter().map(|r| r.train_env_return).collect::<Vec<Option<f64>>>()),
        col("train_total_return", rows.iter().map(|r| r.train_total_return).collect::<Vec<Option<f64>>>()),
    ];
    frame(run, rows.len(), rest)
}

/// The one final evaluation ([`read_log`] has checked there is exactly one).
fn final_evaluation(log: &RunLog) -> &EvalMessage {
    log.evaluations.iter().find(|e| e.is_final).unwrap_or(&log.evaluations[log.evaluations.len() - 1])
}

fn final_frame(run: &RunMessage, e: &EvalMessage) -> polars::error::PolarsResult<DataFrame> {
    let eps = &e.episodes;
    let rest = vec![
        col("timestep", vec![e.timestep; eps.len()]),
        col("eval_episode", (0..eps.len() as u32).collect::<Vec<u32>>()),
        col("success", eps.iter().map(|x| x.success).collect::<Vec<bool>>()),
        col("path_efficiency", eps.iter().map(|x| x.path_efficiency).collect::<Vec<f64>>()),
        col("collisions", eps.iter().map(|x| x.collisions).collect::<Vec<u32>>()),
        col("length", eps.iter().map(|x| x.length).collect::<Vec<u32>>()),
        col("env_return", eps.iter().map(|x| x.env_return).collect::<Vec<f64>>()),
    ];
    frame(run, eps.len(), rest)
}
