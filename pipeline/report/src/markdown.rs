//! REPORT.md and the decoder table: the text a reader of the reproduction opens first.

use std::collections::BTreeSet;

use crate::byrun::{ByRun, Comparison, RunMetric};
use crate::claims::{ClaimResult, Evidence};
use crate::data::{CondKey, RunView, by_condition, fmt_alpha, parse_label};
use crate::speed::LearningSpeed;
use crate::stages::{LAST_WINDOW_SHARE, StageTally, TaskProgress, TaskStage};
use crate::stats::{MeanTest, mean, median};
use crate::table1::{PAPER_TABLE1, Stat, Table1, cell, size};
use crate::{DecoderSummary, Deviation, ReportInputs};

/// Decoders sorted by subject (the order of every decoder table and figure).
pub fn sorted_decoders(d: &[DecoderSummary]) -> Vec<DecoderSummary> {
    let mut v = d.to_vec();
    v.sort_by(|a, b| a.subject.cmp(&b.subject));
    v
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("—".into(), |v| format!("{v:.digits$}"))
}

fn mean_of(d: &[DecoderSummary], get: fn(&DecoderSummary) -> Option<f64>) -> Option<f64> {
    mean(&d.iter().filter_map(get).collect::<Vec<_>>())
}

/// `decoders.md`: held-out scores per subject and their mean.
pub fn decoders_markdown(d: &[DecoderSummary]) -> String {
    let mut s = String::from(
        "**Held-out ErrP decoders.** One EEGNet per subject, trained leave-one-subject-out on the other \
         subjects and scored on the held-out subject's epochs (threshold p_error ≥ 0.5 for balanced accuracy, TPR, TNR).\n\n",
    );
    if d.is_empty() {
        s.push_str("No decoder metrics were given.\n");
        return s;
    }
    s.push_str(
        "| Subject | Balanced accuracy | AUC | TPR | TNR | Epochs | Error epochs |\n|---|---|---|---|---|---|---|\n",
    );
    for x in d {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} |\n",
            x.subject,
            opt(x.balanced_accuracy, 3),
            opt(x.auc, 3),
            opt(x.tpr, 3),
            opt(x.tnr, 3),
            x.n_epochs,
            x.n_error
        ));
    }
    s.push_str(&format!(
        "| mean | {} | {} | {} | {} | {} | {} |\n",
        opt(mean_of(d, |x| x.balanced_accuracy), 3),
        opt(mean_of(d, |x| x.auc), 3),
        opt(mean_of(d, |x| x.tpr), 3),
        opt(mean_of(d, |x| x.tnr), 3),
        d.iter().map(|x| x.n_epochs).sum::<usize>(),
        d.iter().map(|x| x.n_error).sum::<usize>()
    ));
    s
}

/// `decoders.csv`.
pub fn decoders_csv(d: &[DecoderSummary]) -> String {
    let f = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
    let mut s = String::from("subject,balanced_accuracy,auc,tpr,tnr,n_epochs,n_error\n");
    for x in d {
        s.push_str(&format!(
            "{},{},{},{},{},{},{}\n",
            x.subject,
            f(x.balanced_accuracy),
            f(x.auc),
            f(x.tpr),
            f(x.tnr),
            x.n_epochs,
            x.n_error
        ));
    }
    s
}

fn paper_cell(v: (f64, f64)) -> String {
    cell(Some(Stat { mean: v.0, std: v.1 }), "—")
}

fn side_by_side(table: &Table1) -> String {
    let mut keys: BTreeSet<CondKey> = table.rows.iter().map(|r| r.key).collect();
    keys.extend(PAPER_TABLE1.iter().map(|p| p.key()));
    let mut s = String::from(
        "| Method | Success rate (ours) | (paper) | Path efficiency (ours) | (paper) | Mean collision (ours) | (paper) | Ours: N runs × K episodes |\n\
         |---|---|---|---|---|---|---|---|\n",
    );
    for k in keys {
        let ours = table.rows.iter().find(|r| r.key == k);
        let paper = PAPER_TABLE1.iter().find(|p| p.key() == k);
        let o = |f: fn(&crate::table1::Table1Row) -> Option<Stat>| cell(ours.and_then(f), "—");
        let p = |f: fn(&crate::table1::PaperRow) -> (f64, f64)| paper.map_or("—".into(), |p| paper_cell(f(p)));
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} |\n",
            k.method(),
            o(|r| r.success),
            p(|r| r.success),
            o(|r| r.path_efficiency),
            p(|r| r.path_efficiency),
            o(|r| r.collisions),
            p(|r| r.collisions),
            ours.map_or("not in this grid".into(), size)
        ));
    }
    s
}

fn header(inputs: &ReportInputs, runs: &[RunView]) -> String {
    let p = &inputs.provenance;
    let sparse = runs.iter().filter(|r| r.key == CondKey::Sparse).count();
    let mut s = format!("# make-paper report: profile `{}`\n\n", p.profile);
    if !p.profile_description.is_empty() {
        s.push_str(&format!("{}\n\n", p.profile_description));
    }
    s.push_str(&format!(
        "Reproduction of \"Accelerating Reinforcement Learning via Error-Related Human Brain Signals\" \
         (Kim, Shin, Jang).\n\n- Dataset: {}\n- Task: {}\n- Runs with metrics: {} ({} sparse, {} RLIHF)\n- Missing runs: {}{}\n\n",
        p.dataset,
        p.task,
        runs.len(),
        sparse,
        runs.len() - sparse,
        inputs.missing_runs.len(),
        if inputs.missing_runs.is_empty() { "" } else { " (see Missing below: the numbers here are without them)" }
    ));
    s
}

fn table_section(inputs: &ReportInputs, runs: &[RunView], table: &Table1) -> String {
    let mut s = String::from("## Table I: ours beside the paper's\n\n");
    s.push_str(&setting_sentence(inputs, runs));
    s.push_str("\n\n");
    s.push_str(
        "Ours: mean ± SD (population SD, ddof = 0) over **all final-evaluation episodes of all runs** of each \
         condition (N runs × K episodes, last column). Paper: its published Table I (mean ± std; the paper does not \
         say over what, most likely subjects × seeds, 12 × 5 runs of 250,000 steps). These SDs describe episodes, not how much a \
         result moves between runs: for that, and for the tests, see Statistics by run. Also in `table1.md`, `table1.tex`, `table1.csv`.\n\n",
    );
    s.push_str(&side_by_side(table));
    s.push('\n');
    s
}

/// `RL sparse 2, RLIHF alpha = 0.1 24, ...`: the n of each Fig. 2 curve.
fn runs_per_condition(runs: &[RunView]) -> String {
    let groups = by_condition(runs);
    if groups.is_empty() {
        return "no runs".into();
    }
    groups.iter().map(|(k, rs)| format!("{} {}", k.method(), rs.len())).collect::<Vec<_>>().join(", ")
}

fn figures_section(o: &crate::ReportOptions, runs: &[RunView]) -> String {
    format!(
        "## Learning curves\n\n\
         ![Fig. 2](fig2_learning_curves.svg)\n\n\
         Fig. 2: mean evaluation env return (deterministic policy) against training timesteps, per condition, over n runs per condition \
         ({}). Band: the 95 % t-interval across runs (mean ± t(0.975, n − 1) · SD / √n at each evaluation timestep) where n ≥ 3; \
         the **min–max** of the runs where n = 2 (a 95 % t-interval from two runs is ±12.7 SD / √2, far outside what was observed); \
         none for one run. The legend, below the plot, gives each curve's n and band.\n\n\
         ![Fig. 3](fig3_subjects.svg)\n\n\
         Fig. 3: one panel per subject, all on one y-axis: sparse RL (mean over all sparse seeds; sparse runs read no decoder, so the same \
         runs serve every subject) against RLIHF α = {} (that subject's seeds, n in the panel's title), bands as in Fig. 2.\n\n",
        runs_per_condition(runs),
        fmt_alpha(o.fig3_alpha)
    )
}

fn speed_section(speed: &LearningSpeed) -> String {
    let mut s = format!(
        "## Learning speed\n\n\
         Per run: the first evaluation timestep whose mean evaluation env return reaches **{}**, and the area under \
         the evaluation-return curve (trapezoids over the evaluation grid) divided by the run's total steps, i.e. the \
         time-averaged evaluation return (higher: learns sooner). Per run in `learning_speed.csv`.\n\n\
         | Method | Runs | Reached threshold | Median timesteps to threshold (runs that reached it) | Normalised AUC (mean ± SD over runs) |\n\
         |---|---|---|---|---|\n",
        speed.threshold
    );
    let summary = speed.summary();
    for c in &summary {
        let auc = match (c.auc_mean, c.auc_std) {
            (Some(m), Some(sd)) => format!("{m:.3} ± {sd:.3}"),
            (Some(m), None) => format!("{m:.3}"),
            _ => "—".into(),
        };
        s.push_str(&format!(
            "| {} | {} | {} of {} | {} | {} |\n",
            c.key.method(),
            c.runs,
            c.reached,
            c.runs,
            c.median_steps.map_or("never reached".into(), |m| format!("{m:.0}")),
            auc
        ));
    }
    let never: Vec<String> = summary.iter().flat_map(|c| c.never.iter().cloned()).collect();
    if never.is_empty() {
        s.push_str("\nEvery run reached the threshold.\n\n");
    } else {
        s.push_str(&format!("\nRuns that never reached the threshold ({}): {}.\n\n", never.len(), never.join(", ")));
    }
    s
}

fn p_fmt(p: f64) -> String {
    if p < 1e-4 { format!("{p:.2e}") } else { format!("{p:.4}") }
}

/// What the paper's columns come from (its methods section), for the sentence above Table I.
pub const PAPER_SETTING: &str = "a modified robosuite Lift with obstacles and a goal region (MuJoCo), 250,000 timesteps per run, \
12 subjects × 5 seeds";

fn list_or(v: &[String], empty: &str) -> String {
    if v.is_empty() { empty.to_string() } else { v.join(", ") }
}

/// Our setting in a few words, from the runs themselves: task, steps per run, seeds, subjects.
fn our_setting(task: &str, runs: &[RunView]) -> String {
    let steps: BTreeSet<u64> = runs.iter().map(|r| r.info.run.total_steps).collect();
    let seeds: BTreeSet<u64> = runs.iter().map(|r| r.info.run.seed).collect();
    let subjects: BTreeSet<&str> = runs.iter().filter_map(|r| r.info.run.subject.as_deref()).collect();
    let steps: Vec<String> = steps.iter().map(|s| thousands(*s)).collect();
    format!(
        "task `{task}`, {} timesteps per run, {} seed(s), {} subject(s)",
        list_or(&steps, "no"),
        seeds.len(),
        subjects.len()
    )
}

/// 250000 -> `250,000`.
fn thousands(v: u64) -> String {
    let s = v.to_string();
    let mut out = String::new();
    for (i, c) in s.chars().enumerate() {
        if i > 0 && (s.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

/// The one sentence above Table I that says how our columns' setting differs from the paper's.
fn setting_sentence(inputs: &ReportInputs, runs: &[RunView]) -> String {
    let mut s = format!(
        "**Not the paper's setting:** our columns come from {}; the paper's from {}.",
        our_setting(&inputs.provenance.task, runs),
        PAPER_SETTING
    );
    if !inputs.deviations.is_empty() {
        let aspects: Vec<&str> = inputs.deviations.iter().map(|d| d.aspect.as_str()).collect();
        s.push_str(&format!(
            " Declared deviations ({}): {}; see Deviations from the paper.",
            aspects.len(),
            aspects.join(", ")
        ));
    }
    s
}

fn cell_text(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

fn deviations_section(d: &[Deviation]) -> String {
    let mut s = String::from("## Deviations from the paper\n\n");
    if d.is_empty() {
        s.push_str("No deviations were declared by the profile (the setting line above Table I still says how the runs differ).\n\n");
        return s;
    }
    s.push_str("| Aspect | Paper | Ours |\n|---|---|---|\n");
    for x in d {
        s.push_str(&format!("| {} | {} | {} |\n", cell_text(&x.aspect), cell_text(&x.paper), cell_text(&x.ours)));
    }
    s.push('\n');
    s
}

fn num(v: f64, digits: usize) -> String {
    format!("{v:.digits$}")
}

/// `0.412 [0.301, 0.523]`, `0.5 (n = 1)`, `—`.
fn mean_interval(t: Option<&MeanTest>, digits: usize, signed: bool) -> String {
    let f = |v: f64| if signed { format!("{v:+.digits$}") } else { num(v, digits) };
    match t {
        None => "—".into(),
        Some(t) => match t.ci {
            Some((lo, hi)) => format!("{} [{}, {}]", f(t.mean), f(lo), f(hi)),
            None => format!("{} (n = 1)", f(t.mean)),
        },
    }
}

fn grid_section(by_run: &ByRun) -> String {
    let mut s = String::from(
        "### The cells that exist\n\nWhat the statistics below are computed from: the runs with metrics, by condition. A partial grid \
         shrinks the comparisons; it does not stop them.\n\n| Method | Runs | Subjects | Seeds | Never reached the threshold |\n|---|---|---|---|---|\n",
    );
    let conds = by_run.conditions();
    for c in &conds {
        let subjects = if c.subjects.is_empty() {
            "—".to_string()
        } else {
            format!("{}: {}", c.subjects.len(), c.subjects.join(", "))
        };
        let seeds: Vec<String> = c.seeds.iter().map(u64::to_string).collect();
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} |\n",
            c.key.method(),
            c.runs,
            subjects,
            seeds.join(", "),
            c.censored
        ));
    }
    if conds.is_empty() {
        s.push_str("| (no runs) | 0 | — | — | — |\n");
    }
    let sets: BTreeSet<&Vec<String>> = conds.iter().filter(|c| c.key != CondKey::Sparse).map(|c| &c.subjects).collect();
    if sets.len() > 1 {
        s.push_str("\nThe alphas do not all have the same subjects: a comparison of two alphas uses, per seed, the subjects both have; the collision slope uses the subjects every alpha has at that seed.\n");
    }
    s.push('\n');
    s
}

fn conditions_section(by_run: &ByRun) -> String {
    let mut s = format!(
        "### Per condition: mean over runs, 95 % t-interval across runs\n\nEach run is one number per metric (final-evaluation means; AUC: area under \
         the evaluation-return curve / total steps; timesteps to a return of **{}**, a run that never gets there counting at its total steps). The \
         interval is mean ± t(0.975, n − 1) · SD / √n over the condition's n runs; it treats them as independent, while runs of different subjects \
         at one seed share that seed's initial weights, so the seed-paired comparisons below are the tests. With 2 runs t(0.975, 1) = 12.7 \
         makes the interval wide: that is what two runs can say. Per run in `run_stats.csv`.\n\n| Method | Runs |",
        by_run.threshold
    );
    for m in RunMetric::ALL {
        s.push_str(&format!(" {} |", m.name()));
    }
    s.push_str(&format!("\n|---|---|{}\n", "---|".repeat(RunMetric::ALL.len())));
    for c in by_run.conditions() {
        s.push_str(&format!("| {} | {} |", c.key.method(), c.runs));
        for (m, t) in &c.metrics {
            s.push_str(&format!(" {} |", mean_interval(t.as_ref(), m.digits(), false)));
        }
        s.push('\n');
    }
    s.push('\n');
    s
}

fn t_df(t: Option<&MeanTest>) -> String {
    match t.and_then(|t| t.t.map(|x| (x, t.n))) {
        Some((x, n)) => format!("{x:.3} ({})", n - 1),
        None => "—".into(),
    }
}

fn comparisons_section(cs: &[Comparison]) -> String {
    let mut s = String::from(
        "### RLIHF against sparse RL, paired by seed\n\nFor alpha a and seed k (same seed: same initial weights and episode starts), \
         d_k = mean over subjects s of metric(a, s, k) − metric(sparse, k). Over the n seeds that have both: the mean difference, its 95 % \
         t-interval, the paired two-sided t-test (df = n − 1), and the smallest mean difference this design detects at 80 % power, \
         (t(0.975, n − 1) + t(0.80, n − 1)) · SD_d / √n (a size, either sign; \
         the usual approximation, the exact power there is a little under 80 %). Sparse RL's run-to-run variance is in every d_k. \
         All in `comparisons.csv`.\n\n",
    );
    if cs.is_empty() {
        s.push_str("No RLIHF runs: nothing to compare.\n\n");
        return s;
    }
    s.push_str("| Method | Metric | Seeds | Mean difference [95 % t-interval] | t (df) | p | Detectable difference |\n|---|---|---|---|---|---|---|\n");
    for c in cs {
        let t = c.test.as_ref();
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} |\n",
            c.a.method(),
            c.metric.name(),
            c.diffs.len(),
            mean_interval(t, c.metric.digits(), true),
            t_df(t),
            t.and_then(|t| t.p).map_or("—".into(), p_fmt),
            c.mde.map_or("—".into(), |m| num(m, c.metric.digits()))
        ));
    }
    s.push('\n');
    s
}

fn why_no_t(n: usize, unit: &str) -> String {
    match n {
        0 => format!("no {} has both cells", unit.trim_end_matches('s')),
        1 => format!("needs ≥ 2 {unit}"),
        _ => "all differences equal: t undefined".into(),
    }
}

/// (estimate, p, smallest detectable effect) of a claim, as the claims table prints them.
fn claim_cells(c: &ClaimResult) -> (String, String, String) {
    let (n, unit) = c.n();
    let p = c.p().map_or("—".into(), p_fmt);
    match &c.evidence {
        Evidence::T { test, mde, .. } => {
            let digits = c.metric.digits().max(if c.comparison.starts_with("slope") { 2 } else { 0 });
            let est = mean_interval(test.as_ref(), digits, true);
            let det = match mde {
                Some(m) if test.is_some_and(|t| t.t.is_some()) => num(*m, digits),
                _ => why_no_t(n, unit),
            };
            (est, p, det)
        }
        Evidence::Sign { test, min_positive, subjects } => {
            let est = test.map_or(format!("{subjects} subjects, no non-zero difference"), |t| {
                format!("{} of {} positive ({} negative)", t.positive, t.n, t.negative)
            });
            let det = match (test, min_positive) {
                (Some(t), Some(k)) => format!("≥ {k} of {} subjects positive", t.n),
                (Some(t), None) => format!("none: no count of {} subjects reaches p < 0.05 (needs ≥ 6)", t.n),
                (None, _) if *subjects == 0 => why_no_t(0, "subjects"),
                (None, _) => "every difference is 0: no sign to test".into(),
            };
            (est, p, det)
        }
    }
}

fn claims_section(claims: &[ClaimResult]) -> String {
    let mut s = format!(
        "## The paper's claims, tested\n\nEach claim is one test with the run as the unit (paired by seed, see Statistics by run). \
         **Reproduced**: significant (two-sided p < 0.05) in the claimed direction; **not reproduced**: significant in the opposite \
         direction; otherwise **inconclusive at this n**, and the last column but one gives the smallest effect this design detects \
         ({}; a smaller true effect would likely be missed). A non-significant estimate on the wrong side stays inconclusive. \
         Also in `claims.csv`.\n\n\
         | Claim | Compared | Metric | Claimed | Test | n | Estimate [95 % t-interval] | p | Smallest detectable effect | Verdict |\n\
         |---|---|---|---|---|---|---|---|---|---|\n",
        crate::claims::design_text()
    );
    for c in claims {
        let (n, unit) = c.n();
        let (est, p, det) = claim_cells(c);
        s.push_str(&format!(
            "| ({}) {} | {} | {} | {} | {} | {n} {unit} | {est} | {p} | {det} | **{}** |\n",
            c.id,
            c.claim,
            c.comparison,
            c.metric.name(),
            c.claimed.symbol(),
            c.test_name(),
            c.verdict.as_str()
        ));
    }
    s.push('\n');
    s
}

fn by_run_section(by_run: &ByRun, comparisons: &[Comparison]) -> String {
    let mut s = String::from("## Statistics by run\n\n");
    s.push_str(&grid_section(by_run));
    s.push_str(&conditions_section(by_run));
    s.push_str(&comparisons_section(comparisons));
    s
}

fn feedback_section(runs: &[RunView]) -> String {
    let mut s = String::from(
        "## Feedback the agents received\n\n\
         From the `/rl/step` channel: share of steps with a decoder probability p_t, and the mean p_t on steps the \
         oracle called erroneous vs correct (a useful decoder gives erroneous steps the higher p_t). Means over runs.\n\n\
         | Method | Runs | Steps with feedback | Erroneous steps | Mean p_t (erroneous) | Mean p_t (correct) |\n\
         |---|---|---|---|---|---|\n",
    );
    for (k, rs) in by_condition(runs) {
        let frac = |f: fn(&crate::log::StepSummary) -> u64| {
            let v: Vec<f64> = rs
                .iter()
                .filter(|r| r.info.steps.steps > 0)
                .map(|r| f(&r.info.steps) as f64 / r.info.steps.steps as f64)
                .collect();
            mean(&v).map_or("—".into(), |m| format!("{:.1} %", 100.0 * m))
        };
        let pm = |f: fn(&crate::log::StepSummary) -> Option<f64>| {
            opt(mean(&rs.iter().filter_map(|r| f(&r.info.steps)).collect::<Vec<_>>()), 3)
        };
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} |\n",
            k.method(),
            rs.len(),
            frac(|x| x.feedback_steps),
            frac(|x| x.erroneous_steps),
            pm(|x| x.mean_p_t_erroneous),
            pm(|x| x.mean_p_t_correct)
        ));
    }
    s.push('\n');
    s
}

fn critic_section(runs: &[RunView], gamma: f64) -> String {
    let mut s = format!(
        "## Critic health\n\n\
         From the training scalars (`train.parquet`). A critic has **diverged** when its batch-mean Q exceeds what the \
         run's rewards can pay: (largest step reward + largest entropy bonus α·H so far) / (1 − γ), γ = {gamma}. The check \
         is conservative (the early bonus at α near 1 is large), so the peak mean Q is given too. A diverged run's curve \
         shows the divergence rather than what its reward taught, and it counts in every table and test above.\n\n\
         | Method | Runs | With training scalars | Diverged | Median peak mean Q | Largest peak mean Q | Largest entropy coefficient |\n\
         |---|---|---|---|---|---|---|\n"
    );
    let mut diverged = Vec::new();
    for (k, rs) in by_condition(runs) {
        let peaks: Vec<f64> = rs.iter().filter_map(|r| r.critic.peak_mean_q).collect();
        let coefs: Vec<f64> = rs.iter().filter_map(|r| r.critic.peak_entropy_coef).collect();
        let largest = |v: &[f64]| v.iter().copied().reduce(f64::max);
        let n_div = rs.iter().filter(|r| r.critic.diverged.is_some()).count();
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} |\n",
            k.method(),
            rs.len(),
            peaks.len(),
            if peaks.is_empty() { "—".to_string() } else { n_div.to_string() },
            opt(median(&peaks), 1),
            opt(largest(&peaks), 1),
            opt(largest(&coefs), 3)
        ));
        diverged.extend(rs.iter().filter_map(|r| r.critic.diverged.map(|d| (r.label(), d))));
    }
    s.push('\n');
    if !diverged.is_empty() {
        s.push_str("Diverged runs (first training row above the bound):\n\n");
        for (label, d) in diverged {
            s.push_str(&format!(
                "- `{label}`: mean Q {:.1} at step {} (bound {:.1})\n",
                d.mean_q,
                thousands(d.timestep),
                d.bound
            ));
        }
        s.push('\n');
    }
    s
}

/// A share as a percentage with one decimal; a share too small for that but not zero reads
/// `< 0.1 %`, so a stage reached on a few steps is not shown as never reached.
fn percent(v: Option<f64>) -> String {
    match v {
        None => "—".into(),
        Some(v) if v > 0.0 && v < 0.0005 => "< 0.1 %".into(),
        Some(v) => format!("{:.1} %", 100.0 * v),
    }
}

/// One row of the stages table: the mean over `rs` of each run's shares in `window`.
fn stages_row(method: &str, window: &str, rs: &[&RunView], tally: fn(&TaskProgress) -> StageTally) -> String {
    let mean_share = |share: &dyn Fn(&StageTally) -> Option<f64>| {
        percent(mean(&rs.iter().filter_map(|r| share(&tally(&r.progress))).collect::<Vec<_>>()))
    };
    let episodes = TaskStage::ALL.map(|st| mean_share(&|t| t.episode_share(st)));
    let steps = TaskStage::ALL.map(|st| mean_share(&|t| t.step_share(st)));
    format!("| {method} | {} | {window} | {} | {} |\n", rs.len(), episodes.join(" | "), steps.join(" | "))
}

/// "How far training got through the task": only when some run's task has stages (a training
/// step held the cube), so a reach report has no such section.
fn stages_section(runs: &[RunView]) -> String {
    if !runs.iter().any(|r| r.progress.has_stages()) {
        return String::new();
    }
    let last = format!("last {:.0} %", 100.0 * LAST_WINDOW_SHARE);
    let mut s = format!(
        "## How far training got through the task\n\n\
         From the training episodes' stage counts (`episodes.parquet`). A step is **held** when it ends with the cube in \
         the gripper, **lifted** when it ends held with the cube's underside above the lift height (half the path \
         clearance above the obstacles), **in the goal** when it ends in the success state; a lifted step counts as held \
         and a step in the goal as both. *Episodes*: share of the window's training episodes with at least one such \
         step; *steps*: share of the window's steps. Means over runs; the window is all of a run's training episodes \
         or its {last} (the last tenth of its training episodes, rounded up).\n\n\
         | Method | Runs | Training episodes | Held (episodes) | Lifted (episodes) | In goal (episodes) | Held (steps) | Lifted (steps) | In goal (steps) |\n\
         |---|---|---|---|---|---|---|---|---|\n"
    );
    for (k, rs) in by_condition(runs) {
        s.push_str(&stages_row(&k.method(), "all", &rs, |p| p.whole));
        s.push_str(&stages_row(&k.method(), &last, &rs, |p| p.last));
    }
    s.push_str(
        "\nEach stage's count includes the later stages', so in every row a lifted share is at most its held share and \
         an in-goal share at most its lifted share; these are training episodes, with SAC's exploration noise, not the \
         deterministic evaluations of Table I.\n\n",
    );
    s
}

fn provenance_section(inputs: &ReportInputs) -> String {
    let p = &inputs.provenance;
    let mut s = format!(
        "## Provenance\n\n- Profile: `{}`{}\n- Dataset: {}\n- Task: {}\n- Learning-speed threshold: {}; Fig. 3 α: {}\n\n",
        p.profile,
        if p.profile_description.is_empty() { String::new() } else { format!(" ({})", p.profile_description) },
        p.dataset,
        p.task,
        inputs.options.return_threshold,
        fmt_alpha(inputs.options.fig3_alpha)
    );
    if p.keys.is_empty() {
        s.push_str("No store keys were given.\n\n");
        return s;
    }
    let mut keys = p.keys.clone();
    keys.sort();
    s.push_str("| Instance | Store key |\n|---|---|\n");
    for (label, key) in keys {
        s.push_str(&format!("| {label} | `{key}` |\n"));
    }
    s.push('\n');
    s
}

fn missing_line(label: &str, table: &Table1, fig3: CondKey, runs: &[RunView]) -> String {
    let parts = parse_label(label);
    let Some(key) = parts.key else {
        return format!("- `{label}`: not a run of Table I (nothing in Table I depends on it)\n");
    };
    let row = table.rows.iter().find(|r| r.key == key);
    let cells = match row {
        Some(r) if r.runs > 0 => format!(
            "Table I row \"{}\" (success rate, path efficiency, mean collision) pools {} of {} runs",
            key.method(),
            r.runs,
            r.runs + r.missing.len()
        ),
        _ => format!("Table I row \"{}\" has no run left: its three cells are empty", key.method()),
    };
    let mut extra = String::new();
    if key == CondKey::Sparse {
        extra.push_str(
            "; the sparse curve of Fig. 2 and of every Fig. 3 panel, and every seed-paired comparison, lack this seed",
        );
    } else if let (true, Some(s)) = (key == fig3, &parts.subject) {
        if runs.iter().any(|r| r.key == key && r.info.run.subject.as_ref() == Some(s)) {
            extra.push_str(&format!("; Fig. 3 panel {s} and the seed-paired comparisons lack this run"));
        } else {
            extra.push_str(&format!("; Fig. 3 has no panel for {s} and the per-subject claim (d) leaves {s} out"));
        }
    }
    format!("- `{label}`: {cells}{extra}\n")
}

fn missing_section(inputs: &ReportInputs, table: &Table1, runs: &[RunView]) -> String {
    let mut s = String::from("## Missing\n\n");
    if inputs.missing_runs.is_empty() {
        s.push_str("No runs are missing: every Table I cell pools all runs of its condition.\n");
        return s;
    }
    s.push_str(&format!(
        "**{} run(s) of the grid failed or have no metrics.** This report was built without them; the cells below are \
         computed from the runs that remain.\n\n",
        inputs.missing_runs.len()
    ));
    let fig3 = CondKey::alpha(inputs.options.fig3_alpha);
    let mut labels = inputs.missing_runs.clone();
    labels.sort();
    for label in &labels {
        s.push_str(&missing_line(label, table, fig3, runs));
    }
    s
}

/// What REPORT.md is built from, besides the inputs.
pub struct Parts<'a> {
    pub runs: &'a [RunView],
    pub table: &'a Table1,
    pub speed: &'a LearningSpeed,
    pub by_run: &'a ByRun,
    pub comparisons: &'a [Comparison],
    pub claims: &'a [ClaimResult],
    pub decoders: &'a [DecoderSummary],
}

/// The whole REPORT.md.
pub fn report(inputs: &ReportInputs, p: &Parts) -> String {
    let mut s = header(inputs, p.runs);
    s.push_str(&deviations_section(&inputs.deviations));
    s.push_str(&table_section(inputs, p.runs, p.table));
    s.push_str(&claims_section(p.claims));
    s.push_str(&by_run_section(p.by_run, p.comparisons));
    s.push_str(&figures_section(&inputs.options, p.runs));
    s.push_str(&speed_section(p.speed));
    s.push_str("## Decoders\n\n");
    s.push_str(&decoders_markdown(p.decoders));
    s.push_str("\n![Decoders](fig_decoders.svg)\n\n");
    s.push_str(&feedback_section(p.runs));
    s.push_str(&critic_section(p.runs, inputs.options.gamma));
    s.push_str(&stages_section(p.runs));
    s.push_str(&provenance_section(inputs));
    s.push_str(&missing_section(inputs, p.table, p.runs));
    s
}
