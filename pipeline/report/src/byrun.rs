//! Statistics with the **run** as the unit, beside Table I's pooled episodes.
//!
//! Pooling episodes (Table I) says nothing about how much a result moves from one training run
//! to the next, which is what a comparison of conditions needs. Here each run contributes one
//! number per metric (its final success rate, path efficiency, collisions per episode, the
//! normalised AUC of its evaluation-return curve, its timesteps to the return threshold), and:
//!
//! - each condition gets the mean over its runs with a 95 % t-interval across runs;
//! - a comparison of condition A with condition B pairs them **by seed** (same seed: same
//!   initial weights and episode starts): per seed k, d_k is the mean over subjects of
//!   metric(A, s, k) − metric(B, k) when B is sparse RL (which has no subject), or the mean over
//!   the subjects both have at seed k of metric(A, s, k) − metric(B, s, k) when both are RLIHF;
//!   a t-interval and paired t-test over the seeds follow, n = seeds with both. Sparse RL's
//!   run-to-run variance is thereby in the test, not averaged away.
//!
//! Cells of the grid may differ (one alpha with every subject, another with a few) or be
//! missing; a comparison uses what both sides have and says how many seeds that is.

use std::collections::{BTreeMap, BTreeSet};

use crate::data::{CondKey, RunView, by_condition, fmt_alpha};
use crate::stages::TaskStage;
use crate::stats::{MeanTest, mean, mean_test, min_detectable_difference, ols_slope, trapezoid};

/// Two-sided level of every test and interval here.
pub const ALPHA: f64 = 0.05;
/// Power at which the smallest detectable effect is given.
pub const POWER: f64 = 0.80;

/// One per-run number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum RunMetric {
    /// Share of the final evaluation's episodes that succeeded.
    Success,
    /// Mean path efficiency of the final evaluation's episodes.
    PathEfficiency,
    /// Mean collisions per final-evaluation episode.
    Collisions,
    /// Area under the evaluation-return curve / total steps (time-averaged return).
    Auc,
    /// First evaluation timestep whose return reaches the threshold; a run that never reaches
    /// it counts at its total steps (a lower bound: censored).
    TimeToThreshold,
}

impl RunMetric {
    pub const ALL: [RunMetric; 5] = [
        RunMetric::Success,
        RunMetric::PathEfficiency,
        RunMetric::Collisions,
        RunMetric::Auc,
        RunMetric::TimeToThreshold,
    ];

    /// Column name in the CSV files.
    pub fn id(self) -> &'static str {
        match self {
            RunMetric::Success => "success_rate",
            RunMetric::PathEfficiency => "path_efficiency",
            RunMetric::Collisions => "collisions",
            RunMetric::Auc => "auc_normalised",
            RunMetric::TimeToThreshold => "timesteps_to_threshold",
        }
    }

    /// Name in the report's tables.
    pub fn name(self) -> &'static str {
        match self {
            RunMetric::Success => "final success rate",
            RunMetric::PathEfficiency => "path efficiency",
            RunMetric::Collisions => "collisions per episode",
            RunMetric::Auc => "normalised AUC of eval return",
            RunMetric::TimeToThreshold => "timesteps to threshold",
        }
    }

    /// Decimals the report prints.
    pub fn digits(self) -> usize {
        match self {
            RunMetric::TimeToThreshold => 0,
            _ => 3,
        }
    }
}

/// One run's numbers.
#[derive(Debug, Clone, PartialEq)]
pub struct RunStat {
    pub key: CondKey,
    pub label: String,
    pub subject: Option<String>,
    pub seed: u64,
    pub success: Option<f64>,
    pub path_efficiency: Option<f64>,
    pub collisions: Option<f64>,
    pub auc: f64,
    pub timesteps_to_threshold: f64,
    /// Whether the threshold was reached (else `timesteps_to_threshold` is the total steps).
    pub reached: bool,
    /// Largest batch-mean Q of training (`None` without training scalars).
    pub peak_mean_q: Option<f64>,
    /// First timestep at which the critic estimated more than the rewards can pay.
    pub critic_diverged_at: Option<u64>,
    /// Shares of the run's training episodes with at least one step held, lifted and in the
    /// goal ([`crate::stages`]); `None` without training episodes.
    pub held_episode_share: Option<f64>,
    pub lifted_episode_share: Option<f64>,
    pub goal_episode_share: Option<f64>,
}

impl RunStat {
    /// The run's value of `m`; `None` when it has no final-evaluation episode.
    pub fn get(&self, m: RunMetric) -> Option<f64> {
        match m {
            RunMetric::Success => self.success,
            RunMetric::PathEfficiency => self.path_efficiency,
            RunMetric::Collisions => self.collisions,
            RunMetric::Auc => Some(self.auc),
            RunMetric::TimeToThreshold => Some(self.timesteps_to_threshold),
        }
    }
}

fn run_stat(r: &RunView, threshold: f64) -> RunStat {
    let t: Vec<f64> = r.curve.iter().map(|p| p.0).collect();
    let y: Vec<f64> = r.curve.iter().map(|p| p.1).collect();
    let total = (r.info.run.total_steps as f64).max(t.last().copied().unwrap_or(0.0)).max(1.0);
    let first = r.curve.iter().find(|p| p.1 >= threshold).map(|p| p.0);
    let eps = &r.final_episodes;
    RunStat {
        key: r.key,
        label: r.label(),
        subject: r.info.run.subject.clone(),
        seed: r.info.run.seed,
        success: mean(&eps.iter().map(|e| f64::from(u8::from(e.success))).collect::<Vec<_>>()),
        path_efficiency: mean(&eps.iter().map(|e| e.path_efficiency).collect::<Vec<_>>()),
        collisions: mean(&eps.iter().map(|e| e.collisions).collect::<Vec<_>>()),
        auc: trapezoid(&t, &y) / total,
        timesteps_to_threshold: first.unwrap_or(total),
        reached: first.is_some(),
        peak_mean_q: r.critic.peak_mean_q,
        critic_diverged_at: r.critic.diverged.map(|d| d.timestep),
        held_episode_share: r.progress.whole.episode_share(TaskStage::Held),
        lifted_episode_share: r.progress.whole.episode_share(TaskStage::Lifted),
        goal_episode_share: r.progress.whole.episode_share(TaskStage::Goal),
    }
}

/// Values of one condition and metric: seed -> subject (`None` for sparse RL) -> value.
type Cells = BTreeMap<u64, BTreeMap<Option<String>, f64>>;

/// The per-run numbers of every run, and the tests built on them.
#[derive(Debug, Clone, PartialEq)]
pub struct ByRun {
    pub threshold: f64,
    /// By condition, then subject, then seed.
    pub runs: Vec<RunStat>,
}

/// One condition's runs: which cells exist, and the mean of each metric across runs.
#[derive(Debug, Clone, PartialEq)]
pub struct ConditionStats {
    pub key: CondKey,
    pub runs: usize,
    pub subjects: Vec<String>,
    pub seeds: Vec<u64>,
    /// Runs that never reached the return threshold.
    pub censored: usize,
    /// Mean and 95 % t-interval across runs, per metric (in [`RunMetric::ALL`] order).
    pub metrics: Vec<(RunMetric, Option<MeanTest>)>,
}

/// One seed's paired difference.
#[derive(Debug, Clone, PartialEq)]
pub struct SeedDiff {
    pub seed: u64,
    pub d: f64,
    /// Subjects averaged at this seed.
    pub subjects: usize,
}

/// Condition `a` against condition `b`, paired by seed.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    pub a: CondKey,
    pub b: CondKey,
    pub metric: RunMetric,
    pub diffs: Vec<SeedDiff>,
    /// Mean difference, 95 % t-interval and paired t-test over the seeds.
    pub test: Option<MeanTest>,
    /// Smallest mean difference this design detects (80 % power, 5 % two-sided).
    pub mde: Option<f64>,
}

/// The per-seed least-squares slope of a metric on alpha (sparse RL at alpha 0), tested over
/// seeds.
#[derive(Debug, Clone, PartialEq)]
pub struct SlopeTest {
    pub metric: RunMetric,
    /// (seed, slope, conditions in the fit, subjects averaged).
    pub slopes: Vec<(u64, f64, usize, usize)>,
    pub test: Option<MeanTest>,
    pub mde: Option<f64>,
}

/// One subject's difference from sparse RL, averaged over the seeds both have.
#[derive(Debug, Clone, PartialEq)]
pub struct SubjectDiff {
    pub subject: String,
    pub seeds: Vec<u64>,
    pub d: f64,
}

fn mde_of(test: &Option<MeanTest>) -> Option<f64> {
    test.and_then(|t| t.sd.and_then(|sd| min_detectable_difference(sd, t.n, ALPHA, POWER)))
}

/// The difference a − b at one seed: sparse RL (subject `None`) is every subject's baseline;
/// between two RLIHF cells only the subjects both have count.
fn seed_diff(a: &BTreeMap<Option<String>, f64>, b: &BTreeMap<Option<String>, f64>) -> Option<(f64, usize)> {
    let base = |m: &BTreeMap<Option<String>, f64>| m.get(&None).copied().filter(|_| m.len() == 1);
    if let Some(bv) = base(b) {
        return mean(&a.values().copied().collect::<Vec<_>>()).map(|am| (am - bv, a.len()));
    }
    if let Some(av) = base(a) {
        return mean(&b.values().copied().collect::<Vec<_>>()).map(|bm| (av - bm, b.len()));
    }
    let d: Vec<f64> = a.iter().filter_map(|(s, av)| b.get(s).map(|bv| av - bv)).collect();
    mean(&d).map(|m| (m, d.len()))
}

impl ByRun {
    pub fn new(runs: &[RunView], threshold: f64) -> ByRun {
        let runs = by_condition(runs).values().flatten().map(|r| run_stat(r, threshold)).collect();
        ByRun { threshold, runs }
    }

    /// Conditions that have runs, in Table I order.
    pub fn keys(&self) -> Vec<CondKey> {
        self.runs.iter().map(|r| r.key).collect::<BTreeSet<_>>().into_iter().collect()
    }

    fn cells(&self, key: CondKey, m: RunMetric) -> Cells {
        let mut out = Cells::new();
        for r in self.runs.iter().filter(|r| r.key == key) {
            if let Some(v) = r.get(m).filter(|v| v.is_finite()) {
                out.entry(r.seed).or_default().insert(r.subject.clone(), v);
            }
        }
        out
    }

    /// Every condition's cells and per-run means.
    pub fn conditions(&self) -> Vec<ConditionStats> {
        self.keys().into_iter().map(|k| self.condition(k)).collect()
    }

    fn condition(&self, key: CondKey) -> ConditionStats {
        let rs: Vec<&RunStat> = self.runs.iter().filter(|r| r.key == key).collect();
        let metrics = RunMetric::ALL
            .iter()
            .map(|&m| {
                (
                    m,
                    mean_test(
                        &rs.iter().filter_map(|r| r.get(m)).filter(|v| v.is_finite()).collect::<Vec<_>>(),
                        1.0 - ALPHA,
                    ),
                )
            })
            .collect();
        ConditionStats {
            key,
            runs: rs.len(),
            subjects: rs.iter().filter_map(|r| r.subject.clone()).collect::<BTreeSet<_>>().into_iter().collect(),
            seeds: rs.iter().map(|r| r.seed).collect::<BTreeSet<_>>().into_iter().collect(),
            censored: rs.iter().filter(|r| !r.reached).count(),
            metrics,
        }
    }

    /// Condition `a` against `b` on `m`, paired by seed (see the module doc).
    pub fn compare(&self, a: CondKey, b: CondKey, m: RunMetric) -> Comparison {
        let (ca, cb) = (self.cells(a, m), self.cells(b, m));
        let diffs: Vec<SeedDiff> = ca
            .iter()
            .filter_map(|(seed, av)| {
                cb.get(seed).and_then(|bv| seed_diff(av, bv)).map(|(d, subjects)| SeedDiff { seed: *seed, d, subjects })
            })
            .collect();
        let test = mean_test(&diffs.iter().map(|d| d.d).collect::<Vec<_>>(), 1.0 - ALPHA);
        Comparison { a, b, metric: m, mde: mde_of(&test), diffs, test }
    }

    /// Per seed: the slope of `m` on alpha over the conditions present at that seed (sparse RL
    /// at alpha 0, each RLIHF alpha by its mean over the subjects **every** RLIHF condition at
    /// that seed has, so the fit compares like with like); t over the seeds' slopes.
    pub fn slope_on_alpha(&self, m: RunMetric) -> SlopeTest {
        let cells: BTreeMap<CondKey, Cells> = self.keys().into_iter().map(|k| (k, self.cells(k, m))).collect();
        let seeds: BTreeSet<u64> = cells.values().flat_map(|c| c.keys().copied()).collect();
        let slopes: Vec<(u64, f64, usize, usize)> =
            seeds.into_iter().filter_map(|seed| seed_slope(&cells, seed)).collect();
        let test = mean_test(&slopes.iter().map(|s| s.1).collect::<Vec<_>>(), 1.0 - ALPHA);
        SlopeTest { metric: m, mde: mde_of(&test), slopes, test }
    }

    /// Per subject of condition `a`: the mean over seeds of metric(a, s, k) − metric(sparse, k).
    pub fn subject_diffs(&self, a: CondKey, m: RunMetric) -> Vec<SubjectDiff> {
        let (ca, sparse) = (self.cells(a, m), self.cells(CondKey::Sparse, m));
        let mut by_subject: BTreeMap<String, Vec<(u64, f64)>> = BTreeMap::new();
        for (seed, subjects) in &ca {
            let Some(base) = sparse.get(seed).and_then(|c| c.get(&None)) else { continue };
            for (s, v) in subjects {
                by_subject.entry(s.clone().unwrap_or_default()).or_default().push((*seed, v - base));
            }
        }
        by_subject
            .into_iter()
            .filter_map(|(subject, ds)| {
                let d = mean(&ds.iter().map(|x| x.1).collect::<Vec<_>>())?;
                Some(SubjectDiff { subject, seeds: ds.iter().map(|x| x.0).collect(), d })
            })
            .collect()
    }

    /// `run_stats.csv`: one row per run.
    pub fn csv(&self) -> String {
        let mut s = String::from("condition,alpha,subject,seed,");
        s.push_str(&RunMetric::ALL.map(RunMetric::id).join(","));
        s.push_str(",reached_threshold,peak_mean_q,critic_diverged_at");
        s.push_str(",held_episode_share,lifted_episode_share,goal_episode_share\n");
        let cell = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
        for r in &self.runs {
            let vals: Vec<String> = RunMetric::ALL.iter().map(|&m| cell(r.get(m))).collect();
            let shares = [r.held_episode_share, r.lifted_episode_share, r.goal_episode_share].map(cell);
            s.push_str(&format!(
                "{},{},{},{},{},{},{},{},{}\n",
                if r.key == CondKey::Sparse { "sparse" } else { "rlihf" },
                fmt_alpha(r.key.alpha_value()),
                r.subject.as_deref().unwrap_or(""),
                r.seed,
                vals.join(","),
                r.reached,
                r.peak_mean_q.map_or(String::new(), |v| v.to_string()),
                r.critic_diverged_at.map_or(String::new(), |v| v.to_string()),
                shares.join(",")
            ));
        }
        s
    }
}

fn seed_slope(cells: &BTreeMap<CondKey, Cells>, seed: u64) -> Option<(u64, f64, usize, usize)> {
    let at: Vec<(CondKey, &BTreeMap<Option<String>, f64>)> =
        cells.iter().filter_map(|(k, c)| c.get(&seed).map(|v| (*k, v))).collect();
    let rlihf: Vec<&BTreeMap<Option<String>, f64>> =
        at.iter().filter(|(k, _)| *k != CondKey::Sparse).map(|(_, v)| *v).collect();
    let common: BTreeSet<&Option<String>> = rlihf
        .first()
        .map(|f| f.keys().filter(|s| rlihf.iter().all(|c| c.contains_key(*s))).collect())
        .unwrap_or_default();
    let (mut x, mut y) = (Vec::new(), Vec::new());
    for (k, v) in &at {
        let value = if *k == CondKey::Sparse {
            v.get(&None).copied()
        } else {
            mean(&common.iter().filter_map(|s| v.get(*s).copied()).collect::<Vec<_>>())
        };
        if let Some(value) = value {
            x.push(k.alpha_value());
            y.push(value);
        }
    }
    ols_slope(&x, &y).map(|b| (seed, b, x.len(), common.len()))
}

/// `comparisons.csv`: every comparison, full precision.
pub fn comparisons_csv(cs: &[Comparison]) -> String {
    let mut s = String::from("a,b,metric,seeds,mean_diff,sd_diff,ci_low,ci_high,t,p,mde\n");
    let f = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
    for c in cs {
        let t = c.test.as_ref();
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{}\n",
            c.a.method(),
            c.b.method(),
            c.metric.id(),
            c.diffs.len(),
            f(t.map(|t| t.mean)),
            f(t.and_then(|t| t.sd)),
            f(t.and_then(|t| t.ci).map(|c| c.0)),
            f(t.and_then(|t| t.ci).map(|c| c.1)),
            f(t.and_then(|t| t.t)),
            f(t.and_then(|t| t.p)),
            f(c.mde)
        ));
    }
    s
}
