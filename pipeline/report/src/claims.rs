//! The paper's claims, each as an explicit test with a verdict.
//!
//! Rule: **reproduced** when the test is significant (two-sided p < 0.05) with the estimate in
//! the claimed direction; **not reproduced** when it is significant in the opposite direction;
//! otherwise **inconclusive at this n**, with the smallest effect this design detects (80 %
//! power, 5 % two-sided) so a reader can tell "no effect" from "too few runs to see one". An
//! estimate on the wrong side that is not significant stays inconclusive: at small n a sign
//! alone is noise.
//!
//! The tests (see [`crate::byrun`] for the pairing by seed):
//! - (a) per alpha, RLIHF − sparse in normalised AUC (> 0) and in timesteps to the threshold
//!   (< 0): learns sooner;
//! - (b) final success at alpha 0.3 − alpha 0.1 and − alpha 0.5 (> 0);
//! - (c) final success at alpha 0.5 − sparse (< 0), and the per-seed slope of collisions on
//!   alpha (< 0: the highest alpha has the fewest);
//! - (d) at the Fig. 3 alpha, per subject, AUC − the seed-paired sparse AUC averaged over seeds;
//!   the count of subjects with a positive difference, exact sign test (most subjects > 0).

use crate::byrun::{ALPHA, ByRun, Comparison, POWER, RunMetric, SlopeTest};
use crate::data::{CondKey, fmt_alpha};
use crate::stats::{MeanTest, SignTest, sign_test, sign_test_min_positive};

/// The alphas of the paper's sweep (claims (a) get a row for each, present or not).
pub const PAPER_ALPHAS: [f64; 5] = [0.1, 0.2, 0.3, 0.4, 0.5];

/// What a claim's test concluded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Reproduced,
    NotReproduced,
    Inconclusive,
}

impl Verdict {
    pub fn as_str(self) -> &'static str {
        match self {
            Verdict::Reproduced => "reproduced",
            Verdict::NotReproduced => "not reproduced",
            Verdict::Inconclusive => "inconclusive at this n",
        }
    }
}

/// The sign the paper claims for the estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Claimed {
    Positive,
    Negative,
}

impl Claimed {
    pub fn symbol(self) -> &'static str {
        match self {
            Claimed::Positive => "> 0",
            Claimed::Negative => "< 0",
        }
    }
}

/// The evidence behind a verdict.
#[derive(Debug, Clone, PartialEq)]
pub enum Evidence {
    /// A t-test over seeds of per-seed differences (or slopes), with the smallest detectable
    /// mean difference.
    T { n: usize, test: Option<MeanTest>, mde: Option<f64> },
    /// An exact sign test over subjects, with the fewest positive subjects that would be
    /// significant.
    Sign { subjects: usize, test: Option<SignTest>, min_positive: Option<usize> },
}

/// One claim with its test and verdict.
#[derive(Debug, Clone, PartialEq)]
pub struct ClaimResult {
    /// `a`, `b`, `c`, `d`: the claim's letter.
    pub id: &'static str,
    /// The paper's claim, in a few words.
    pub claim: String,
    /// What is compared: `RLIHF alpha = 0.3 − RL sparse`.
    pub comparison: String,
    pub metric: RunMetric,
    pub claimed: Claimed,
    pub evidence: Evidence,
    pub verdict: Verdict,
}

fn decide(claimed: Claimed, estimate: Option<f64>, p: Option<f64>) -> Verdict {
    match (estimate, p) {
        (Some(e), Some(p)) if p < ALPHA && e != 0.0 => {
            if (e > 0.0) == (claimed == Claimed::Positive) {
                Verdict::Reproduced
            } else {
                Verdict::NotReproduced
            }
        }
        _ => Verdict::Inconclusive,
    }
}

impl ClaimResult {
    fn t_evidence(n: usize, test: Option<MeanTest>, mde: Option<f64>) -> Evidence {
        Evidence::T { n, test, mde }
    }

    fn new(
        id: &'static str,
        claim: String,
        comparison: String,
        metric: RunMetric,
        claimed: Claimed,
        evidence: Evidence,
    ) -> Self {
        let (estimate, p) = match &evidence {
            Evidence::T { test, .. } => (test.map(|t| t.mean), test.and_then(|t| t.p)),
            Evidence::Sign { test, .. } => (test.map(|t| t.positive as f64 - t.negative as f64), test.map(|t| t.p)),
        };
        ClaimResult { id, claim, comparison, metric, claimed, verdict: decide(claimed, estimate, p), evidence }
    }

    fn from_comparison(id: &'static str, claim: String, c: &Comparison, claimed: Claimed) -> Self {
        let comparison = format!("{} − {}", c.a.method(), c.b.method());
        Self::new(id, claim, comparison, c.metric, claimed, Self::t_evidence(c.diffs.len(), c.test, c.mde))
    }

    fn from_slope(id: &'static str, claim: String, s: &SlopeTest, claimed: Claimed) -> Self {
        let comparison = "slope on alpha (sparse RL at alpha 0)".to_string();
        Self::new(id, claim, comparison, s.metric, claimed, Self::t_evidence(s.slopes.len(), s.test, s.mde))
    }

    /// Units of n: seeds for the t-tests, subjects for the sign test.
    pub fn n(&self) -> (usize, &'static str) {
        match &self.evidence {
            Evidence::T { n, .. } => (*n, "seeds"),
            Evidence::Sign { subjects, .. } => (*subjects, "subjects"),
        }
    }

    /// The test's name.
    pub fn test_name(&self) -> &'static str {
        match &self.evidence {
            Evidence::T { .. } if self.comparison.starts_with("slope") => "t over per-seed slopes",
            Evidence::T { .. } => "paired t over seeds",
            Evidence::Sign { .. } => "exact sign test over subjects",
        }
    }

    pub fn p(&self) -> Option<f64> {
        match &self.evidence {
            Evidence::T { test, .. } => test.and_then(|t| t.p),
            Evidence::Sign { test, .. } => test.map(|t| t.p),
        }
    }
}

fn sign_claim(by_run: &ByRun, alpha: f64) -> ClaimResult {
    let key = CondKey::alpha(alpha);
    let diffs = by_run.subject_diffs(key, RunMetric::Auc);
    let test = sign_test(&diffs.iter().map(|d| d.d).collect::<Vec<_>>());
    let evidence = Evidence::Sign {
        subjects: diffs.len(),
        test,
        min_positive: test.and_then(|t| sign_test_min_positive(t.n, ALPHA)),
    };
    ClaimResult::new(
        "d",
        format!("RLIHF accelerates learning for most subjects at alpha = {}", fmt_alpha(alpha)),
        format!("per subject: {} − RL sparse (seed-paired; mean over seeds)", key.method()),
        RunMetric::Auc,
        Claimed::Positive,
        evidence,
    )
}

/// Every claim's test, in the order (a) per alpha, (b), (c), (d).
pub fn claims(by_run: &ByRun, fig3_alpha: f64) -> Vec<ClaimResult> {
    let a = CondKey::alpha;
    let mut alphas: Vec<CondKey> = PAPER_ALPHAS.iter().map(|x| a(*x)).collect();
    alphas.extend(by_run.keys().into_iter().filter(|k| *k != CondKey::Sparse));
    alphas.sort();
    alphas.dedup();
    let mut out = Vec::new();
    for k in alphas {
        let claim = format!("RLIHF alpha = {} learns sooner than sparse RL", fmt_alpha(k.alpha_value()));
        out.push(ClaimResult::from_comparison(
            "a",
            claim.clone(),
            &by_run.compare(k, CondKey::Sparse, RunMetric::Auc),
            Claimed::Positive,
        ));
        out.push(ClaimResult::from_comparison(
            "a",
            claim,
            &by_run.compare(k, CondKey::Sparse, RunMetric::TimeToThreshold),
            Claimed::Negative,
        ));
    }
    for other in [0.1, 0.5] {
        let claim = format!("final success at alpha = 0.3 is above alpha = {other}");
        out.push(ClaimResult::from_comparison(
            "b",
            claim,
            &by_run.compare(a(0.3), a(other), RunMetric::Success),
            Claimed::Positive,
        ));
    }
    let c = by_run.compare(a(0.5), CondKey::Sparse, RunMetric::Success);
    out.push(ClaimResult::from_comparison(
        "c",
        "final success at alpha = 0.5 is below sparse RL".into(),
        &c,
        Claimed::Negative,
    ));
    let slope = by_run.slope_on_alpha(RunMetric::Collisions);
    out.push(ClaimResult::from_slope(
        "c",
        "collisions fall with alpha (alpha = 0.5 has the fewest)".into(),
        &slope,
        Claimed::Negative,
    ));
    out.push(sign_claim(by_run, fig3_alpha));
    out
}

/// `claims.csv`: one row per claim. For the t-tests `estimate` is the mean difference (or
/// slope), `statistic` t and `min_detectable` the smallest detectable mean difference; for the
/// sign test `estimate` is the share of subjects with a positive difference, `statistic` their
/// count and `min_detectable` the fewest positive subjects that would be significant.
pub fn csv(claims: &[ClaimResult]) -> String {
    let mut s = String::from(
        "id,claim,comparison,metric,claimed,test,n,unit,estimate,ci_low,ci_high,statistic,p,min_detectable,verdict\n",
    );
    let f = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
    for c in claims {
        let (n, unit) = c.n();
        let (est, lo, hi, stat, mde) = match &c.evidence {
            Evidence::T { test, mde, .. } => {
                let t = test.as_ref();
                (
                    f(t.map(|t| t.mean)),
                    f(t.and_then(|t| t.ci).map(|x| x.0)),
                    f(t.and_then(|t| t.ci).map(|x| x.1)),
                    f(t.and_then(|t| t.t)),
                    f(*mde),
                )
            }
            Evidence::Sign { test, min_positive, .. } => (
                f(test.map(|t| t.positive as f64 / t.n as f64)),
                String::new(),
                String::new(),
                test.map_or(String::new(), |t| t.positive.to_string()),
                min_positive.map_or(String::new(), |k| k.to_string()),
            ),
        };
        s.push_str(&format!(
            "{},{},{},{},{},{},{n},{unit},{est},{lo},{hi},{stat},{},{mde},{}\n",
            c.id,
            crate::csv::field(&c.claim),
            crate::csv::field(&c.comparison),
            c.metric.id(),
            c.claimed.symbol(),
            c.test_name(),
            f(c.p()),
            c.verdict.as_str()
        ));
    }
    s
}

/// The power and level the smallest detectable effects are given at, for the report's text.
pub fn design_text() -> String {
    format!("{:.0} % power, {:.0} % two-sided", POWER * 100.0, ALPHA * 100.0)
}
