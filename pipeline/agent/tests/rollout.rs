//! The rollout as the pipeline runs it: every message matches its schema, the log is
//! byte-identical for the same run, and the RLIHF reward is what the formula says.

use std::collections::BTreeMap;
use std::path::Path;

use agent::feedback::FeedbackBank;
use agent::log::{EVAL_TOPIC, RUN_TOPIC, SCHEMAS, STEP_TOPIC};
use agent::rollout::{Condition, Controller, RolloutConfig, RunIdentity, run};
use agent::SacConfig;

fn tiny() -> RolloutConfig {
    RolloutConfig {
        task: robot::Task::Reach,
        controller: Controller::OscPosition,
        total_steps: 120,
        horizon: 25,
        eval_every: 50,
        eval_episodes: 1,
        final_episodes: 2,
        render_stride: 5,
        sac: SacConfig { hidden: vec![16, 16], batch_size: 8, warmup_steps: 40, ..SacConfig::default() },
        ..RolloutConfig::default()
    }
}

fn bank() -> FeedbackBank {
    FeedbackBank { subject: "s99".into(), label: vec![0, 1, 0, 1, 0, 0], p_error: vec![0.1, 0.9, 0.2, 0.7, 0.3, 0.25] }
}

fn rlihf(alpha: f64) -> RunIdentity {
    RunIdentity { condition: Condition::Rlihf { alpha }, subject: Some("s99".into()), seed: 3 }
}

/// Every message of the file, by topic, as JSON, after checking it against its schema.
fn messages(path: &Path) -> BTreeMap<String, Vec<serde_json::Value>> {
    let bytes = std::fs::read(path).unwrap();
    let mut schemas = boon::Schemas::new();
    let mut compiler = boon::Compiler::new();
    let mut ids = BTreeMap::new();
    for (name, text) in SCHEMAS {
        let url = format!("urn:{name}");
        compiler.add_resource(&url, serde_json::from_str::<serde_json::Value>(text).unwrap()).unwrap();
        ids.insert(name.to_string(), compiler.compile(&url, &mut schemas).unwrap());
    }
    let mut out: BTreeMap<String, Vec<serde_json::Value>> = BTreeMap::new();
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        let schema = message.channel.schema.as_ref().unwrap();
        let value: serde_json::Value = serde_json::from_slice(&message.data).unwrap();
        let id = ids[&schema.name];
        if let Err(e) = schemas.validate(&value, id) {
            panic!("{} message does not match {}: {e}", message.channel.topic, schema.name);
        }
        out.entry(message.channel.topic.clone()).or_default().push(value);
    }
    out
}

#[test]
fn every_message_matches_its_schema_and_the_run_is_complete() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let summary = run(&tiny(), &rlihf(0.3), Some(&bank()), &path, &mut |_, _| {}).unwrap();
    let m = messages(&path);
    assert_eq!(m[RUN_TOPIC].len(), 1);
    assert_eq!(m[STEP_TOPIC].len(), 120);
    // Evaluations at 0, 50, 100 and the final one at 120.
    let evals: Vec<(u64, bool, usize)> = m[EVAL_TOPIC]
        .iter()
        .map(|e| (e["timestep"].as_u64().unwrap(), e["final"].as_bool().unwrap(), e["episodes"].as_array().unwrap().len()))
        .collect();
    assert_eq!(evals, vec![(0, false, 1), (50, false, 1), (100, false, 1), (120, true, 2)]);
    assert!(!m["/eval/tf"].is_empty() && !m["/eval/scene"].is_empty());
    assert_eq!(summary.steps, 120);
    assert_eq!(summary.updates, 120 - 40);
}

#[test]
fn the_reward_is_env_plus_alpha_times_half_minus_p() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    run(&tiny(), &rlihf(0.4), Some(&bank()), &path, &mut |_, _| {}).unwrap();
    let steps = &messages(&path)[STEP_TOPIC];
    let correct_p = [0.1f32, 0.2, 0.3, 0.25];
    for s in steps {
        let p = s["p_t"].as_f64().unwrap() as f32;
        let erroneous = s["erroneous"].as_bool().unwrap();
        // The oracle picks the class the epoch is drawn from.
        assert_eq!(!correct_p.contains(&p), erroneous, "{s}");
        let r_hf = s["r_hf"].as_f64().unwrap() as f32;
        assert!((r_hf - 0.4 * (0.5 - p)).abs() < 1e-6, "{s}");
        let total = s["r_env"].as_f64().unwrap() + s["r_hf"].as_f64().unwrap();
        assert!((s["reward"].as_f64().unwrap() - total).abs() < 1e-6);
    }
}

#[test]
fn sparse_runs_have_no_feedback_and_feedback_interval_thins_it() {
    let dir = tempfile::tempdir().unwrap();
    let sparse = dir.path().join("sparse.mcap");
    let id = RunIdentity { condition: Condition::Sparse, subject: None, seed: 3 };
    run(&tiny(), &id, None, &sparse, &mut |_, _| {}).unwrap();
    assert!(messages(&sparse)[STEP_TOPIC].iter().all(|s| s["p_t"].is_null() && s["r_hf"] == 0.0));

    let thinned = dir.path().join("thinned.mcap");
    let cfg = RolloutConfig { feedback_interval: 5, ..tiny() };
    run(&cfg, &rlihf(0.3), Some(&bank()), &thinned, &mut |_, _| {}).unwrap();
    let with_feedback = messages(&thinned)[STEP_TOPIC].iter().filter(|s| !s["p_t"].is_null()).count();
    assert_eq!(with_feedback, 120 / 5);
}

#[test]
fn the_same_run_writes_the_same_bytes_and_another_seed_does_not() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, id: &RunIdentity| {
        let path = dir.path().join(name);
        run(&tiny(), id, Some(&bank()), &path, &mut |_, _| {}).unwrap();
        std::fs::read(path).unwrap()
    };
    let a = write("a.mcap", &rlihf(0.3));
    assert_eq!(a, write("b.mcap", &rlihf(0.3)));
    assert_ne!(a, write("c.mcap", &RunIdentity { seed: 4, ..rlihf(0.3) }));
}

#[test]
fn an_rlihf_run_without_a_bank_or_with_a_one_class_bank_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let err = run(&tiny(), &rlihf(0.3), None, &path, &mut |_, _| {}).unwrap_err().to_string();
    assert!(err.contains("needs a feedback bank"), "{err}");
    let one_class = FeedbackBank { label: vec![0; 6], ..bank() };
    let err = run(&tiny(), &rlihf(0.3), Some(&one_class), &path, &mut |_, _| {}).unwrap_err().to_string();
    assert!(err.contains("no epoch of class 1"), "{err}");
    let bad = RolloutConfig { eval_every: 0, ..tiny() };
    assert!(run(&bad, &rlihf(0.3), Some(&bank()), &path, &mut |_, _| {}).is_err());
}
