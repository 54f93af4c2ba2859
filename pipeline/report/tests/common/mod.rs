//! Hand-built rollout logs shared by the tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use report::fixture::{FixtureRun, evaluation, run_message, write_run};
use report::log::{Condition, EpisodeMessage, EpisodeScore};
use report::{DecoderSummary, Provenance, ReportInputs, ReportOptions, RunMetrics};

/// An evaluation episode.
pub fn ep(success: bool, path_efficiency: f64, collisions: u32, env_return: f64) -> EpisodeScore {
    EpisodeScore { success, path_efficiency, collisions, length: 100, env_return }
}

/// A training episode ending at `timestep`.
pub fn train(episode: u32, timestep: u64, env_return: f64, total_return: f64) -> EpisodeMessage {
    EpisodeMessage {
        episode,
        timestep,
        success: env_return > 0.5,
        path_efficiency: 0.5,
        collisions: 1,
        length: 50,
        held_steps: 0,
        lifted_steps: 0,
        success_steps: 0,
        env_return,
        total_return,
    }
}

/// One run of 300 steps, evaluated at 0, 100, 200 (periodic, returns `curve`) and 300 (final,
/// episodes `finals`), with training episodes ending at 100, 150 and 300.
pub fn hand_run(
    condition: Condition,
    alpha: f64,
    subject: Option<&str>,
    seed: u64,
    curve: [f64; 3],
    finals: Vec<EpisodeScore>,
) -> FixtureRun {
    let run = run_message(condition, alpha, subject, seed, 300, 100);
    let periodic = |t: u64, r: f64| evaluation(t, false, vec![ep(false, 0.5, 1, r), ep(false, 0.5, 1, r)]);
    let evaluations =
        vec![periodic(0, curve[0]), periodic(100, curve[1]), periodic(200, curve[2]), evaluation(300, true, finals)];
    let s = seed as f64 / 10.0;
    let episodes =
        vec![train(0, 100, 0.1 + s, 0.15 + s), train(1, 150, 0.2 + s, 0.3 + s), train(2, 300, 0.4 + s, 0.6 + s)];
    FixtureRun { run, episodes, evaluations, steps: 300 }
}

/// The Table I fixture: two sparse seeds and one RLIHF alpha = 0.3 run of subject s02.
pub fn hand_runs() -> Vec<FixtureRun> {
    vec![
        hand_run(Condition::Sparse, 0.0, None, 1, [0.0, 0.2, 0.4], vec![ep(true, 0.8, 0, 1.0), ep(false, 0.5, 2, 0.0)]),
        hand_run(Condition::Sparse, 0.0, None, 2, [0.0, 0.1, 0.5], vec![ep(false, 0.4, 5, 0.0), ep(true, 0.9, 1, 1.0)]),
        hand_run(
            Condition::Rlihf,
            0.3,
            Some("s02"),
            1,
            [0.0, 0.5, 0.7],
            vec![ep(true, 1.0, 0, 1.0), ep(true, 0.7, 3, 1.0)],
        ),
    ]
}

/// Writes `runs` as `run{i}.mcap` under `dir`.
pub fn write_all(dir: &Path, runs: &[FixtureRun]) -> Vec<PathBuf> {
    runs.iter()
        .enumerate()
        .map(|(i, r)| {
            let p = dir.join(format!("run{i}.mcap"));
            write_run(&p, r).unwrap();
            p
        })
        .collect()
}

/// The metrics of the hand-built runs.
pub fn hand_metrics(dir: &Path) -> Vec<RunMetrics> {
    write_all(dir, &hand_runs()).iter().map(|p| report::metrics::from_mcap(p).unwrap()).collect()
}

pub fn decoders() -> Vec<DecoderSummary> {
    vec![
        DecoderSummary {
            subject: "s03".into(),
            balanced_accuracy: Some(0.61),
            auc: Some(0.66),
            tpr: Some(0.58),
            tnr: Some(0.64),
            n_epochs: 480,
            n_error: 168,
        },
        DecoderSummary {
            subject: "s02".into(),
            balanced_accuracy: Some(0.7),
            auc: Some(0.77),
            tpr: Some(0.65),
            tnr: Some(0.75),
            n_epochs: 500,
            n_error: 175,
        },
    ]
}

pub fn inputs(runs: Vec<RunMetrics>, missing: Vec<String>) -> ReportInputs {
    ReportInputs {
        runs,
        missing_runs: missing,
        decoders: decoders(),
        provenance: Provenance {
            profile: "fixture".into(),
            profile_description: "three hand-built runs".into(),
            dataset: "synthetic HRI-ErrP (fixture)".into(),
            task: "lift-place".into(),
            keys: vec![
                ("sparse/seed1".into(), "ab12".into()),
                ("a0.3/s02/seed1".into(), "cd34".into()),
                ("sparse/seed2".into(), "ef56".into()),
            ],
        },
        options: ReportOptions { return_threshold: 0.45, fig3_alpha: 0.3, gamma: 0.99 },
        deviations: Vec::new(),
    }
}

/// A larger synthetic grid: sparse and alpha 0.1 / 0.3 / 0.5, subjects s02-s04, seeds 1-3,
/// 2,000 steps evaluated every 200 (no step messages).
pub fn synthetic_metrics(dir: &Path) -> Vec<RunMetrics> {
    use report::fixture::synthetic_run;
    let mut runs = Vec::new();
    for seed in 1..=3u64 {
        runs.push(synthetic_run(
            run_message(Condition::Sparse, 0.0, None, seed, 2000, 200),
            1.5 + 0.1 * seed as f64,
            false,
        ));
        for (k, alpha) in [0.1, 0.3, 0.5].into_iter().enumerate() {
            for (j, s) in ["s02", "s03", "s04"].into_iter().enumerate() {
                let speed = 1.8 + 0.6 * k as f64 - 0.2 * j as f64 + 0.15 * seed as f64;
                runs.push(synthetic_run(run_message(Condition::Rlihf, alpha, Some(s), seed, 2000, 200), speed, false));
            }
        }
    }
    write_all(dir, &runs).iter().map(|p| report::metrics::from_mcap(p).unwrap()).collect()
}

/// The hand-built runs with known stage counts per training episode (held, lifted, in goal;
/// each episode 50 steps): sparse seed 1 holds in its second episode, sparse seed 2 in its
/// last, the RLIHF run lifts in every episode and reaches the goal in the last two.
pub fn staged_runs() -> Vec<FixtureRun> {
    let counts: [[(u32, u32, u32); 3]; 3] = [
        [(0, 0, 0), (45, 0, 0), (0, 0, 0)],
        [(0, 0, 0), (0, 0, 0), (50, 0, 0)],
        [(10, 5, 0), (30, 20, 2), (50, 40, 10)],
    ];
    let mut runs = hand_runs();
    for (run, counts) in runs.iter_mut().zip(counts) {
        for (e, (held, lifted, success)) in run.episodes.iter_mut().zip(counts) {
            (e.held_steps, e.lifted_steps, e.success_steps) = (held, lifted, success);
        }
    }
    runs
}
