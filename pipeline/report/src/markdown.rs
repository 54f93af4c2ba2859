//! REPORT.md and the decoder table: the text a reader of the reproduction opens first.

use std::collections::BTreeSet;

use crate::data::{CondKey, RunView, by_condition, fmt_alpha, parse_label};
use crate::speed::{LearningSpeed, Metric, PairedTest};
use crate::stats::{WILCOXON_MAX_N, mean};
use crate::table1::{PAPER_TABLE1, Stat, Table1, cell, size};
use crate::{DecoderSummary, ReportInputs};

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
    s.push_str("| Subject | Balanced accuracy | AUC | TPR | TNR | Epochs | Error epochs |\n|---|---|---|---|---|---|---|\n");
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

fn table_section(table: &Table1) -> String {
    let mut s = String::from("## Table I: ours beside the paper's\n\n");
    s.push_str(
        "Ours: mean ± SD (population SD, ddof = 0) over **all final-evaluation episodes of all runs** of each \
         condition (N runs × K episodes, last column). Paper: its published Table I (mean ± std; the paper does not \
         say over what, most likely subjects × seeds, 12 × 5 runs of 250,000 steps). Also in `table1.md`, \
         `table1.tex`, `table1.csv`.\n\n",
    );
    s.push_str(&side_by_side(table));
    s.push('\n');
    s
}

fn figures_section(o: &crate::ReportOptions) -> String {
    format!(
        "## Learning curves\n\n\
         ![Fig. 2](fig2_learning_curves.svg)\n\n\
         Fig. 2: mean evaluation env return (deterministic policy) against training timesteps, per condition; \
         the band is a 95 % t-interval across runs (mean ± t(0.975, n − 1) · SD / √n at each evaluation timestep), clipped to the range the runs span (with 2 seeds the t-interval is ±12.7 SD / √2).\n\n\
         ![Fig. 3](fig3_subjects.svg)\n\n\
         Fig. 3: one panel per subject: sparse RL (mean over all sparse seeds; sparse runs read no decoder, so the same \
         runs serve every subject) against RLIHF α = {} (that subject's seeds), bands as in Fig. 2.\n\n",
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

fn test_row(t: &PairedTest) -> String {
    let diffs: Vec<f64> = t.pairs.iter().map(|p| p.alpha - p.sparse).collect();
    let better = diffs.iter().filter(|d| **d > 0.0).count();
    let (md, tt, pt) = match &t.t {
        Some(x) => (format!("{:+.4}", x.mean_diff), format!("{:.3} ({})", x.t, x.df), p_fmt(x.p)),
        None => (mean(&diffs).map_or("—".into(), |m| format!("{m:+.4}")), "—".into(), "—".into()),
    };
    let (w, pw) = match &t.wilcoxon {
        Some(x) => (format!("{}{}", x.statistic, if x.ties { " (ties)" } else { "" }), p_fmt(x.p)),
        None => ("—".into(), "—".into()),
    };
    format!("| {} | {} | {} | {} of {} | {} | {} | {} | {} | {} |\n", t.key.method(), t.metric.name(), t.pairs.len(), better, t.pairs.len(), md, tt, pt, w, pw)
}

fn tests_section(tests: &[PairedTest]) -> String {
    let mut s = format!(
        "## RLIHF vs sparse RL across subjects (paired tests)\n\n\
         Pairing: for subject s and a given α, the subject's RLIHF runs are averaged over its seeds; its partner is the \
         mean of the sparse runs **at the same seeds** (sparse runs have no subject, so each seed's sparse run is the \
         baseline of every subject; seeds without a sparse run are left out of both means). The unit of the test is the \
         subject, n = number of subjects. Two-sided paired t-test (p from Student's t CDF via the regularised \
         incomplete beta function) and exact Wilcoxon signed-rank test (zero differences dropped; exact for n ≤ {}; \
         with tied |differences| the exact distribution is conditional on the mid-ranks). Difference = α − sparse; \
         \"α better\" counts subjects with a positive difference. With n subjects the smallest possible exact \
         Wilcoxon p is 2 / 2^n (0.25 for 3 subjects, 0.00049 for 12).\n\n",
        WILCOXON_MAX_N
    );
    if tests.is_empty() {
        s.push_str("No RLIHF runs: nothing to test.\n\n");
        return s;
    }
    s.push_str(
        "| Method | Metric | Subjects | α better | Mean difference | t (df) | p (t-test) | W | p (Wilcoxon, exact) |\n\
         |---|---|---|---|---|---|---|---|---|\n",
    );
    let mut ordered: Vec<&PairedTest> = tests.iter().collect();
    ordered.sort_by_key(|t| (t.metric != Metric::AucNormalised, t.key));
    for t in ordered {
        s.push_str(&test_row(t));
    }
    let unpaired: BTreeSet<String> = tests.iter().flat_map(|t| t.unpaired.iter().cloned()).collect();
    if !unpaired.is_empty() {
        s.push_str(&format!(
            "\nSubjects without a sparse run at any of their seeds (left out): {}.\n",
            unpaired.into_iter().collect::<Vec<_>>().join(", ")
        ));
    }
    s.push('\n');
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
            let v: Vec<f64> = rs.iter().filter(|r| r.info.steps.steps > 0).map(|r| f(&r.info.steps) as f64 / r.info.steps.steps as f64).collect();
            mean(&v).map_or("—".into(), |m| format!("{:.1} %", 100.0 * m))
        };
        let pm = |f: fn(&crate::log::StepSummary) -> Option<f64>| opt(mean(&rs.iter().filter_map(|r| f(&r.info.steps)).collect::<Vec<_>>()), 3);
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
        extra.push_str("; the sparse curve of Fig. 2 and of every Fig. 3 panel, and the paired tests, lack this seed");
    } else if let (true, Some(s)) = (key == fig3, &parts.subject) {
        if runs.iter().any(|r| r.key == key && r.info.run.subject.as_ref() == Some(s)) {
            extra.push_str(&format!("; Fig. 3 panel {s} and the paired tests lack this seed"));
        } else {
            extra.push_str(&format!("; Fig. 3 has no panel for {s} and the paired tests leave {s} out"));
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

/// The whole REPORT.md.
pub fn report(
    inputs: &ReportInputs,
    runs: &[RunView],
    table: &Table1,
    speed: &LearningSpeed,
    tests: &[PairedTest],
    decoders: &[DecoderSummary],
) -> String {
    let mut s = header(inputs, runs);
    s.push_str(&table_section(table));
    s.push_str(&figures_section(&inputs.options));
    s.push_str(&speed_section(speed));
    s.push_str(&tests_section(tests));
    s.push_str("## Decoders\n\n");
    s.push_str(&decoders_markdown(decoders));
    s.push_str("\n![Decoders](fig_decoders.svg)\n\n");
    s.push_str(&feedback_section(runs));
    s.push_str(&provenance_section(inputs));
    s.push_str(&missing_section(inputs, table, runs));
    s
}
