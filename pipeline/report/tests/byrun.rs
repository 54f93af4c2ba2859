//! Statistics by run and the claims' verdicts, on runs built by hand (values checked with
//! scipy 1.17.1: ttest_1samp, t.interval, t.ppf, linregress, binomtest).

mod common;

use report::RunInfo;
use report::byrun::{ByRun, RunMetric};
use report::claims::{Evidence, Verdict, claims};
use report::data::{CondKey, FinalEpisode, RunView};
use report::fixture::run_message;
use report::log::{Condition, StepSummary};

fn close(a: f64, b: f64, tol: f64) {
    assert!((a - b).abs() <= tol * b.abs().max(1e-12), "{a} vs {b} (rel tol {tol})");
}

/// A run of `total` steps evaluated at 0 (return 0) and at `total` (return 2 · auc), so its
/// normalised AUC is `auc`; `successes` of 10 final episodes succeed, each with `collisions`.
#[allow(clippy::too_many_arguments)]
fn run_with(
    alpha: Option<f64>,
    subject: Option<&str>,
    seed: u64,
    total: u64,
    last_t: f64,
    auc: f64,
    successes: usize,
    collisions: f64,
) -> RunView {
    let (condition, a) = alpha.map_or((Condition::Sparse, 0.0), |a| (Condition::Rlihf, a));
    let info = RunInfo { run: run_message(condition, a, subject, seed, total, total), steps: StepSummary::default() };
    let final_episodes =
        (0..10).map(|i| FinalEpisode { success: i < successes, path_efficiency: 0.5, collisions }).collect();
    let curve = vec![(0.0, 0.0), (last_t, 2.0 * auc * total as f64 / last_t)];
    RunView {
        key: CondKey::of(&info),
        info,
        curve,
        final_episodes,
        critic: Default::default(),
        progress: Default::default(),
    }
}

fn run(alpha: Option<f64>, subject: Option<&str>, seed: u64, auc: f64) -> RunView {
    run_with(alpha, subject, seed, 100, 100.0, auc, 0, 0.0)
}

const SPARSE: [f64; 4] = [0.10, 0.30, 0.20, 0.40];
const S02: [f64; 4] = [0.25, 0.40, 0.35, 0.60];
const S03: [f64; 4] = [0.15, 0.38, 0.29, 0.44];

fn four_seeds() -> Vec<RunView> {
    let mut v = Vec::new();
    for k in 0..4 {
        let seed = k as u64 + 1;
        v.push(run(None, None, seed, SPARSE[k]));
        v.push(run(Some(0.3), Some("s02"), seed, S02[k]));
        v.push(run(Some(0.3), Some("s03"), seed, S03[k]));
    }
    v
}

#[test]
fn seed_k_of_sparse_pairs_with_seed_k_of_rlihf() {
    let b = ByRun::new(&four_seeds(), 0.5);
    let c = b.compare(CondKey::alpha(0.3), CondKey::Sparse, RunMetric::Auc);
    // d_k = mean(s02, s03) − sparse at seed k: 0.10, 0.09, 0.12, 0.12 (n = 4 seeds, not 2 subjects).
    let d: Vec<f64> = c.diffs.iter().map(|x| x.d).collect();
    for (got, want) in d.iter().zip([0.10, 0.09, 0.12, 0.12]) {
        close(*got, want, 1e-9);
    }
    assert!(c.diffs.iter().all(|x| x.subjects == 2));
    let t = c.test.unwrap();
    assert_eq!(t.n, 4);
    close(t.t.unwrap(), 14.33333333333336, 1e-7);
    close(t.p.unwrap(), 0.0007359882919216718, 1e-6);
    let (lo, hi) = t.ci.unwrap();
    close(lo, 0.08363165271037222, 1e-7);
    close(hi, 0.13136834728962773, 1e-7);
    close(c.mde.unwrap(), 0.03120688963235253, 1e-7);
}

#[test]
fn two_alphas_compare_on_the_subjects_both_have() {
    let mut runs = four_seeds();
    // alpha 0.1 has only s02, at seeds 1 and 2.
    runs.push(run(Some(0.1), Some("s02"), 1, 0.05));
    runs.push(run(Some(0.1), Some("s02"), 2, 0.20));
    let c = ByRun::new(&runs, 0.5).compare(CondKey::alpha(0.3), CondKey::alpha(0.1), RunMetric::Auc);
    assert_eq!(c.diffs.iter().map(|x| (x.seed, x.subjects)).collect::<Vec<_>>(), vec![(1, 1), (2, 1)]);
    close(c.diffs[0].d, S02[0] - 0.05, 1e-9);
    close(c.diffs[1].d, S02[1] - 0.20, 1e-9);
}

#[test]
fn a_run_that_never_reaches_the_threshold_counts_at_its_total_steps() {
    // Evaluated at 0 and 100 of 200 steps: return 0.6 at t = 100 reaches 0.5, 0.4 never does.
    let reached = run_with(None, None, 1, 200, 100.0, 0.6 * 100.0 / 400.0, 0, 0.0);
    let never = run_with(None, None, 2, 200, 100.0, 0.4 * 100.0 / 400.0, 0, 0.0);
    let b = ByRun::new(&[reached, never], 0.5);
    let t: Vec<(f64, bool)> = b.runs.iter().map(|r| (r.timesteps_to_threshold, r.reached)).collect();
    assert_eq!(t, vec![(100.0, true), (200.0, false)]);
    assert_eq!(b.conditions()[0].censored, 1);
}

fn collision_runs() -> Vec<RunView> {
    // Seed k: sparse collisions, and (s02, s03) per alpha; the fit uses sparse at alpha 0.
    let sparse = [3.0, 2.5, 3.5];
    let by_alpha = [
        (0.1, [[2.8, 3.0], [2.6, 2.2], [3.1, 3.3]]),
        (0.3, [[2.0, 2.4], [2.1, 1.9], [2.9, 2.5]]),
        (0.5, [[1.5, 1.1], [1.2, 1.6], [2.0, 2.2]]),
    ];
    let mut v = Vec::new();
    for k in 0..3 {
        let seed = k as u64 + 1;
        v.push(run_with(None, None, seed, 100, 100.0, 0.1, 0, sparse[k]));
        for (a, c) in by_alpha {
            v.push(run_with(Some(a), Some("s02"), seed, 100, 100.0, 0.1, 0, c[k][0]));
            v.push(run_with(Some(a), Some("s03"), seed, 100, 100.0, 0.1, 0, c[k][1]));
        }
    }
    v
}

#[test]
fn collisions_slope_on_alpha_is_fitted_per_seed_and_tested_over_seeds() {
    let s = ByRun::new(&collision_runs(), 0.5).slope_on_alpha(RunMetric::Collisions);
    let want = [-3.491525423728813, -2.2203389830508478, -2.762711864406779];
    assert_eq!(s.slopes.len(), 3);
    for ((seed, b, points, subjects), w) in s.slopes.iter().zip(want) {
        close(*b, w, 1e-9);
        assert_eq!((*points, *subjects), (4, 2), "seed {seed}");
    }
    let t = s.test.unwrap();
    close(t.t.unwrap(), -7.670552359488006, 1e-7);
    close(t.p.unwrap(), 0.016574623578329457, 1e-6);
    // Claim (c), fewest collisions at the highest alpha: a significant negative slope.
    let cs = claims(&ByRun::new(&collision_runs(), 0.5), 0.3);
    let c = cs.iter().find(|c| c.id == "c" && c.metric == RunMetric::Collisions).unwrap();
    assert_eq!((c.verdict, c.test_name()), (Verdict::Reproduced, "t over per-seed slopes"));
}

/// Three seeds. alpha 0.3 (subjects s02..s0{n+1}) learns sooner by 0.05 + 0.01 j + 0.01 k;
/// alpha 0.5 succeeds far more often than sparse; alpha 0.1's AUC differences are noise.
fn claim_runs(subjects: usize) -> Vec<RunView> {
    let sparse_auc = [0.1, 0.2, 0.15];
    let sparse_success = [0, 1, 2];
    let noise = [0.05, -0.03, 0.01];
    let mut v = Vec::new();
    for k in 0..3 {
        let seed = k as u64 + 1;
        v.push(run_with(None, None, seed, 100, 100.0, sparse_auc[k], sparse_success[k], 1.0));
        for j in 0..subjects {
            let s = format!("s{:02}", j + 2);
            v.push(run_with(
                Some(0.3),
                Some(&s),
                seed,
                100,
                100.0,
                sparse_auc[k] + 0.05 + 0.01 * (j + k) as f64,
                3,
                1.0,
            ));
        }
        v.push(run_with(Some(0.5), Some("s02"), seed, 100, 100.0, sparse_auc[k], [6, 8, 9][k], 1.0));
        v.push(run_with(Some(0.1), Some("s02"), seed, 100, 100.0, sparse_auc[k] + noise[k], 1, 1.0));
    }
    v
}

fn find<'a>(
    cs: &'a [report::claims::ClaimResult],
    id: &str,
    needle: &str,
    metric: RunMetric,
) -> &'a report::claims::ClaimResult {
    cs.iter()
        .find(|c| c.id == id && c.metric == metric && (c.claim.contains(needle) || c.comparison.contains(needle)))
        .unwrap()
}

#[test]
fn verdicts_follow_significance_and_direction() {
    let cs = claims(&ByRun::new(&claim_runs(6), 1e9), 0.3);
    assert_eq!(find(&cs, "a", "alpha = 0.3", RunMetric::Auc).verdict, Verdict::Reproduced);
    // alpha 0.5 succeeds more than sparse, significantly: the claim "below sparse" fails.
    let c = find(&cs, "c", "below sparse", RunMetric::Success);
    assert_eq!(c.verdict, Verdict::NotReproduced);
    // alpha 0.1: d = 0.05, −0.03, 0.01 (p = 0.707); the smallest detectable difference is
    // (t(0.975, 2) + t(0.80, 2)) · SD / √3.
    let c = find(&cs, "a", "alpha = 0.1", RunMetric::Auc);
    assert_eq!(c.verdict, Verdict::Inconclusive);
    close(c.p().unwrap(), 0.70722997811544, 1e-6);
    let Evidence::T { n, mde, .. } = &c.evidence else { panic!("t evidence") };
    assert_eq!(*n, 3);
    close(mde.unwrap(), 0.123860405897845, 1e-7);
    // Every time-to-threshold difference is 0 (the threshold is never reached): no t.
    assert_eq!(find(&cs, "a", "alpha = 0.3", RunMetric::TimeToThreshold).verdict, Verdict::Inconclusive);
}

#[test]
fn most_subjects_is_an_exact_sign_test() {
    let cs = claims(&ByRun::new(&claim_runs(6), 1e9), 0.3);
    let d = cs.iter().find(|c| c.id == "d").unwrap();
    let Evidence::Sign { subjects, test, min_positive } = &d.evidence else { panic!("sign evidence") };
    assert_eq!((*subjects, test.unwrap().positive, *min_positive), (6, 6, Some(6)));
    close(test.unwrap().p, 0.03125, 1e-12);
    assert_eq!(d.verdict, Verdict::Reproduced);
    // Five subjects, all positive: p = 0.0625, and no count of 5 could be significant.
    let cs = claims(&ByRun::new(&claim_runs(5), 1e9), 0.3);
    let d = cs.iter().find(|c| c.id == "d").unwrap();
    let Evidence::Sign { test, min_positive, .. } = &d.evidence else { panic!("sign evidence") };
    close(test.unwrap().p, 0.0625, 1e-12);
    assert_eq!((*min_positive, d.verdict), (None, Verdict::Inconclusive));
}

#[test]
fn a_partial_grid_gives_every_claim_a_row() {
    // No sparse run, no alpha 0.1 or 0.5: nothing can be paired.
    let runs: Vec<RunView> = four_seeds().into_iter().filter(|r| r.key != CondKey::Sparse).collect();
    let cs = claims(&ByRun::new(&runs, 0.5), 0.3);
    assert_eq!(cs.len(), 5 * 2 + 2 + 2 + 1);
    assert!(cs.iter().all(|c| c.verdict == Verdict::Inconclusive && c.n().0 == 0), "{cs:#?}");
    let csv = report::claims::csv(&cs);
    let width = csv.lines().next().unwrap().split(',').count();
    assert!(csv.lines().all(|l| l.split(',').count() == width), "{csv}");
}

#[test]
fn report_on_a_partial_grid_says_what_exists() {
    let dir = tempfile::tempdir().unwrap();
    let metrics = common::hand_metrics(dir.path());
    // Only the RLIHF run: no sparse baseline at all.
    let inputs = common::inputs(metrics[2..].to_vec(), vec!["sparse/seed1".into(), "sparse/seed2".into()]);
    let out = dir.path().join("r");
    let outputs = report::build(&inputs, &out).unwrap();
    assert!(outputs.files.iter().any(|f| f == "claims.csv"));
    let md = std::fs::read_to_string(out.join("REPORT.md")).unwrap();
    assert!(md.contains("| RLIHF alpha = 0.3 | 1 | 1: s02 | 1 |"), "{md}");
    assert!(md.contains("no seed has both cells"), "{md}");
    let claims = std::fs::read_to_string(out.join("claims.csv")).unwrap();
    assert!(claims.lines().skip(1).all(|l| l.ends_with(",inconclusive at this n")), "{claims}");
}
