//! Learning speed: how soon and how much evaluation return a run collects (the tests of it are
//! in [`crate::byrun`] and [`crate::claims`], with the run as the unit).
//!
//! Per run: the first evaluation timestep whose mean evaluation env return reaches the
//! threshold (or "never"), and the area under the evaluation-return curve (trapezoids over the
//! evaluation grid) divided by the run's total steps: the time-averaged evaluation return,
//! larger for a run that learns sooner.

use crate::data::{CondKey, RunView, by_condition, fmt_alpha};
use crate::stats::{mean, median, trapezoid};

/// One run's learning speed.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSpeed {
    pub key: CondKey,
    pub label: String,
    pub subject: Option<String>,
    pub seed: u64,
    /// First evaluation timestep with return >= threshold; `None`: never reached.
    pub first_reach: Option<u64>,
    /// Area under the evaluation-return curve / total steps.
    pub auc_normalised: f64,
    /// Evaluation return at the last grid point (the final evaluation).
    pub final_return: f64,
}

/// Learning speed of every run.
#[derive(Debug, Clone, PartialEq)]
pub struct LearningSpeed {
    pub threshold: f64,
    /// By condition, then subject, then seed.
    pub runs: Vec<RunSpeed>,
}

fn run_speed(r: &RunView, threshold: f64) -> RunSpeed {
    let t: Vec<f64> = r.curve.iter().map(|p| p.0).collect();
    let y: Vec<f64> = r.curve.iter().map(|p| p.1).collect();
    let total = (r.info.run.total_steps as f64).max(t.last().copied().unwrap_or(0.0)).max(1.0);
    RunSpeed {
        key: r.key,
        label: r.label(),
        subject: r.info.run.subject.clone(),
        seed: r.info.run.seed,
        first_reach: r.curve.iter().find(|p| p.1 >= threshold).map(|p| p.0 as u64),
        auc_normalised: trapezoid(&t, &y) / total,
        final_return: y.last().copied().unwrap_or(f64::NAN),
    }
}

impl LearningSpeed {
    pub fn new(runs: &[RunView], threshold: f64) -> LearningSpeed {
        let runs = by_condition(runs).values().flatten().map(|r| run_speed(r, threshold)).collect();
        LearningSpeed { threshold, runs }
    }

    /// `learning_speed.csv`: one row per run; `timesteps_to_threshold` is empty for a run that
    /// never reached the threshold.
    pub fn csv(&self) -> String {
        let mut s = String::from(
            "condition,alpha,subject,seed,threshold,reached,timesteps_to_threshold,auc_normalised,final_eval_return\n",
        );
        for r in &self.runs {
            s.push_str(&format!(
                "{},{},{},{},{},{},{},{},{}\n",
                if r.key == CondKey::Sparse { "sparse" } else { "rlihf" },
                fmt_alpha(r.key.alpha_value()),
                r.subject.as_deref().unwrap_or(""),
                r.seed,
                self.threshold,
                r.first_reach.is_some(),
                r.first_reach.map_or(String::new(), |t| t.to_string()),
                r.auc_normalised,
                r.final_return
            ));
        }
        s
    }

    /// Per condition: (runs, runs that reached, median steps of those, mean normalised AUC).
    pub fn summary(&self) -> Vec<ConditionSpeed> {
        let mut keys: Vec<CondKey> = self.runs.iter().map(|r| r.key).collect();
        keys.dedup();
        keys.into_iter().map(|k| ConditionSpeed::new(k, self.runs.iter().filter(|r| r.key == k).collect())).collect()
    }
}

/// Learning speed of one condition.
#[derive(Debug, Clone, PartialEq)]
pub struct ConditionSpeed {
    pub key: CondKey,
    pub runs: usize,
    pub reached: usize,
    pub median_steps: Option<f64>,
    pub auc_mean: Option<f64>,
    pub auc_std: Option<f64>,
    /// Labels of the runs that never reached the threshold.
    pub never: Vec<String>,
}

impl ConditionSpeed {
    fn new(key: CondKey, runs: Vec<&RunSpeed>) -> ConditionSpeed {
        let steps: Vec<f64> = runs.iter().filter_map(|r| r.first_reach.map(|t| t as f64)).collect();
        let auc: Vec<f64> = runs.iter().map(|r| r.auc_normalised).collect();
        ConditionSpeed {
            key,
            runs: runs.len(),
            reached: steps.len(),
            median_steps: median(&steps),
            auc_mean: mean(&auc),
            auc_std: crate::stats::std_dev(&auc, 1),
            never: runs.iter().filter(|r| r.first_reach.is_none()).map(|r| r.label.clone()).collect(),
        }
    }
}
