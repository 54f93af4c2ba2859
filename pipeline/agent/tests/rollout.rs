//! The rollout as the pipeline runs it: every message matches its schema, the log is
//! byte-identical for the same run, and the RLIHF reward is what the formula says.

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::Path;
use std::time::Duration;

use agent::SacConfig;
use agent::feedback::FeedbackBank;
use agent::log::{EPISODE_TOPIC, EVAL_TOPIC, RUN_TOPIC, SCHEMAS, STEP_TOPIC, TRAIN_TOPIC};
use agent::rollout::{Condition, Controller, Resume, RolloutConfig, RunEvent, RunIdentity, run};

fn tiny() -> RolloutConfig {
    RolloutConfig {
        env: robot::EnvConfig { horizon: 25, ..robot::EnvConfig::for_task(robot::Task::Reach) },
        controller: Controller::OscPosition,
        total_steps: 120,
        eval_every: 50,
        eval_episodes: 1,
        final_episodes: 2,
        render_stride: 5,
        sac: SacConfig { hidden: vec![16, 16], batch_size: 8, warmup_steps: 40, ..SacConfig::default() },
        ..RolloutConfig::default()
    }
}

fn go(_: RunEvent) -> ControlFlow<()> {
    ControlFlow::Continue(())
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
    let summary = run(&tiny(), &rlihf(0.3), Some(&bank()), &path, None, &mut go).unwrap();
    let m = messages(&path);
    assert_eq!(m[RUN_TOPIC].len(), 1);
    assert_eq!(m[STEP_TOPIC].len(), 120);
    // Evaluations at 0, 50, 100 and the final one at 120.
    let evals: Vec<(u64, bool, usize)> = m[EVAL_TOPIC]
        .iter()
        .map(|e| {
            (e["timestep"].as_u64().unwrap(), e["final"].as_bool().unwrap(), e["episodes"].as_array().unwrap().len())
        })
        .collect();
    assert_eq!(evals, vec![(0, false, 1), (50, false, 1), (100, false, 1), (120, true, 2)]);
    assert!(!m["/eval/tf"].is_empty() && !m["/eval/scene"].is_empty());
    assert_eq!(summary.steps, 120);
    assert_eq!(summary.updates, 120 - 40);
}

#[test]
fn every_training_episode_has_its_training_scalars() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let summary = run(&tiny(), &rlihf(0.3), Some(&bank()), &path, None, &mut go).unwrap();
    let m = messages(&path);
    let (episodes, train) = (&m[EPISODE_TOPIC], &m[TRAIN_TOPIC]);
    assert_eq!(train.len(), episodes.len());
    let mut updates = 0;
    for (e, t) in episodes.iter().zip(train) {
        assert_eq!((&t["episode"], &t["timestep"]), (&e["episode"], &e["timestep"]), "{t}");
        let feedback = e["total_return"].as_f64().unwrap() - e["env_return"].as_f64().unwrap();
        assert!((t["feedback_return"].as_f64().unwrap() - feedback).abs() < 1e-9, "{t} vs {e}");
        assert_eq!(t["env_return"], e["env_return"]);
        updates += t["updates"].as_u64().unwrap();
        assert_eq!(t["total_updates"].as_u64().unwrap(), updates, "{t}");
        let scalars = ["actor_loss", "critic_loss", "entropy_coef", "entropy", "mean_q"];
        if t["updates"] == 0 {
            assert!(scalars.iter().all(|k| t[k].is_null()), "a warm-up episode has no losses: {t}");
        } else {
            assert!(scalars.iter().all(|k| t[k].as_f64().is_some_and(f64::is_finite)), "{t}");
            assert!(t["entropy_coef"].as_f64().unwrap() > 0.0 && t["critic_loss"].as_f64().unwrap() >= 0.0, "{t}");
        }
    }
    // The first episode (25 steps) ends inside the 40-step warm-up; the last ones train.
    assert!(train[0]["actor_loss"].is_null() && !train[train.len() - 1]["actor_loss"].is_null());
    // Updates run in the final, unfinished episode too, so at most all of them are counted.
    assert!(updates > 0 && updates <= summary.updates, "{updates} of {}", summary.updates);
}

/// Replays each training episode's logged actions from its reset seed: the stage counts of
/// its `/rl/episode` message are those of the environment's own episode metrics.
#[test]
fn training_episodes_carry_the_stage_counts_of_their_steps() {
    let layout = robot::Layout::built_in("lift-short").unwrap();
    let env = robot::EnvConfig { horizon: 25, layout, ..robot::EnvConfig::for_task(robot::Task::LiftPlace) };
    let cfg = RolloutConfig { env: env.clone(), total_steps: 100, ..tiny() };
    let id = RunIdentity { condition: Condition::Sparse, subject: None, seed: 7 };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    run(&cfg, &id, None, &path, None, &mut go).unwrap();
    let m = messages(&path);
    let steps: Vec<agent::log::StepMessage> =
        m[STEP_TOPIC].iter().map(|v| serde_json::from_value(v.clone()).unwrap()).collect();
    let episodes: Vec<agent::log::EpisodeMessage> =
        m[EPISODE_TOPIC].iter().map(|v| serde_json::from_value(v.clone()).unwrap()).collect();
    assert_eq!(episodes.len(), 4);
    let mut replay = robot::Env::new(env).unwrap();
    for e in &episodes {
        replay.reset(robot::episode_seed(id.seed, e.episode as usize));
        for s in steps.iter().filter(|s| s.episode == u64::from(e.episode)) {
            replay.step(&s.action);
        }
        let want = replay.episode_metrics();
        let got = (e.held_steps as usize, e.lifted_steps as usize, e.success_steps as usize);
        assert_eq!(got, (want.held_steps, want.lifted_steps, want.success_steps), "episode {}", e.episode);
        assert!(e.held_steps >= e.lifted_steps && e.lifted_steps >= e.success_steps, "{e:?}");
    }
}

#[test]
fn the_reward_is_env_plus_alpha_times_half_minus_p() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    run(&tiny(), &rlihf(0.4), Some(&bank()), &path, None, &mut go).unwrap();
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
    run(&tiny(), &id, None, &sparse, None, &mut go).unwrap();
    assert!(messages(&sparse)[STEP_TOPIC].iter().all(|s| s["p_t"].is_null() && s["r_hf"] == 0.0));

    let thinned = dir.path().join("thinned.mcap");
    let cfg = RolloutConfig { feedback_interval: 5, ..tiny() };
    run(&cfg, &rlihf(0.3), Some(&bank()), &thinned, None, &mut go).unwrap();
    let with_feedback = messages(&thinned)[STEP_TOPIC].iter().filter(|s| !s["p_t"].is_null()).count();
    assert_eq!(with_feedback, 120 / 5);
}

#[test]
fn the_same_run_writes_the_same_bytes_and_another_seed_does_not() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, id: &RunIdentity| {
        let path = dir.path().join(name);
        run(&tiny(), id, Some(&bank()), &path, None, &mut go).unwrap();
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
    let err = run(&tiny(), &rlihf(0.3), None, &path, None, &mut go).unwrap_err().to_string();
    assert!(err.contains("needs a feedback bank"), "{err}");
    let one_class = FeedbackBank { label: vec![0; 6], ..bank() };
    let err = run(&tiny(), &rlihf(0.3), Some(&one_class), &path, None, &mut go).unwrap_err().to_string();
    assert!(err.contains("no epoch of class 1"), "{err}");
    let bad = RolloutConfig { eval_every: 0, ..tiny() };
    assert!(run(&bad, &rlihf(0.3), Some(&bank()), &path, None, &mut go).is_err());
}

/// Runs with checkpoints at every episode's end, stopping right after the first checkpoint
/// of each attempt (as a kill would), until an attempt finishes. Returns the events of every
/// attempt.
fn run_with_stops(cfg: &RolloutConfig, id: &RunIdentity, out: &Path, dir: &Path) -> Vec<Vec<RunEvent>> {
    let resume = Resume { dir: dir.to_path_buf(), every: Duration::ZERO };
    let mut attempts = Vec::new();
    loop {
        let mut events = Vec::new();
        let result = run(cfg, id, Some(&bank()), out, Some(&resume), &mut |e| {
            let stop = matches!(e, RunEvent::Checkpointed { .. });
            events.push(e);
            if stop { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
        });
        attempts.push(events);
        match result {
            Ok(_) => return attempts,
            Err(agent::AgentError::Interrupted { .. }) => {
                // What a kill leaves behind: a segment that was being written.
                std::fs::write(dir.join("log-99.mcap"), b"\x89MCAP0\r\n truncated").unwrap();
            }
            Err(e) => panic!("{e}"),
        }
        assert!(attempts.len() < 50, "the run never finished");
    }
}

#[test]
fn a_run_stopped_at_every_checkpoint_and_resumed_writes_the_same_log() {
    for arm in [robot::ArmKind::Kinematic, robot::ArmKind::Dynamic] {
        stopped_and_resumed(RolloutConfig { feedback_delay: 3, env: robot::EnvConfig { arm, ..tiny().env }, ..tiny() });
    }
}

fn stopped_and_resumed(cfg: RolloutConfig) {
    let dir = tempfile::tempdir().unwrap();
    let whole = dir.path().join("whole.mcap");
    let expected = run(&cfg, &rlihf(0.3), Some(&bank()), &whole, None, &mut go).unwrap();
    let resumed = dir.path().join("resumed.mcap");
    let attempts = run_with_stops(&cfg, &rlihf(0.3), &resumed, &dir.path().join("ckpt"));
    // 120 steps in episodes of 25: checkpoints after steps 25, 50, 75 and 100.
    assert_eq!(attempts.len(), 5);
    let resumed_at: Vec<_> = attempts
        .iter()
        .filter_map(|a| {
            a.iter().find_map(|e| match e {
                RunEvent::Resumed { timestep } => Some(*timestep),
                _ => None,
            })
        })
        .collect();
    assert_eq!(resumed_at, vec![25, 50, 75, 100]);
    assert_eq!(std::fs::read(&whole).unwrap(), std::fs::read(&resumed).unwrap(), "the resumed run's log differs");
    assert!(!dir.path().join("ckpt/log-99.mcap").exists(), "the dead attempt's segment was not removed");
    let again = run(
        &cfg,
        &rlihf(0.3),
        Some(&bank()),
        &dir.path().join("again.mcap"),
        Some(&Resume { dir: dir.path().join("fresh"), every: Duration::from_secs(3600) }),
        &mut go,
    )
    .unwrap();
    assert_eq!(again, expected, "checkpointing changed the summary");
    // No checkpoint was due: the one segment became the log.
    assert_eq!(std::fs::read(&whole).unwrap(), std::fs::read(dir.path().join("again.mcap")).unwrap());
    assert!(!dir.path().join("fresh/log-0.mcap").exists());
}

#[test]
fn a_checkpoint_of_another_run_or_a_damaged_one_is_not_used() {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("ckpt");
    let resume = Resume { dir: ckpt.clone(), every: Duration::ZERO };
    let stop_at_first = |e: RunEvent| {
        if matches!(e, RunEvent::Checkpointed { .. }) { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
    };
    let err =
        run(&tiny(), &rlihf(0.1), Some(&bank()), &dir.path().join("a.mcap"), Some(&resume), &mut { stop_at_first })
            .unwrap_err();
    assert!(matches!(err, agent::AgentError::Interrupted { timestep: 25 }), "{err}");

    let expected = dir.path().join("expected.mcap");
    run(&tiny(), &rlihf(0.4), Some(&bank()), &expected, None, &mut go).unwrap();
    let mut events = Vec::new();
    let out = dir.path().join("b.mcap");
    run(&tiny(), &rlihf(0.4), Some(&bank()), &out, Some(&resume), &mut |e| {
        events.push(e);
        ControlFlow::Continue(())
    })
    .unwrap();
    let reason = events
        .iter()
        .find_map(|e| match e {
            RunEvent::Discarded { reason } => Some(reason.clone()),
            _ => None,
        })
        .expect("the other run's checkpoint was used");
    assert!(reason.contains("another run"), "{reason}");
    assert_eq!(std::fs::read(&expected).unwrap(), std::fs::read(&out).unwrap());

    let _ = std::fs::remove_dir_all(&ckpt);
    run(&tiny(), &rlihf(0.4), Some(&bank()), &dir.path().join("c.mcap"), Some(&resume), &mut { stop_at_first })
        .unwrap_err();
    std::fs::write(ckpt.join("agent-0.safetensors"), b"not safetensors").unwrap();
    let mut events = Vec::new();
    let out = dir.path().join("d.mcap");
    run(&tiny(), &rlihf(0.4), Some(&bank()), &out, Some(&resume), &mut |e| {
        events.push(e);
        ControlFlow::Continue(())
    })
    .unwrap();
    assert!(
        events.iter().any(|e| matches!(e, RunEvent::Discarded { reason } if reason.contains("agent-0.safetensors"))),
        "{events:?}"
    );
    assert_eq!(std::fs::read(&expected).unwrap(), std::fs::read(&out).unwrap());
}

#[test]
fn a_stop_asked_for_during_an_episode_checkpoints_at_its_end_and_the_rerun_ends_with_the_same_log() {
    let cfg = RolloutConfig { total_steps: 400, eval_every: 100, ..tiny() };
    let dir = tempfile::tempdir().unwrap();
    let whole = dir.path().join("whole.mcap");
    run(&cfg, &rlihf(0.3), Some(&bank()), &whole, None, &mut go).unwrap();

    // Checkpoints are not due (an hour apart): only the stop makes one.
    let resume = Resume { dir: dir.path().join("ckpt"), every: Duration::from_secs(3600) };
    let out = dir.path().join("stopped.mcap");
    let stop_at_first_progress = |e: RunEvent| {
        if matches!(e, RunEvent::Progress { .. }) { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
    };
    let err = run(&cfg, &rlihf(0.3), Some(&bank()), &out, Some(&resume), &mut { stop_at_first_progress }).unwrap_err();
    // Progress at step 256, in the episode that ends at step 275.
    assert!(matches!(err, agent::AgentError::Interrupted { timestep: 275 }), "{err}");
    let mut resumed_at = None;
    run(&cfg, &rlihf(0.3), Some(&bank()), &out, Some(&resume), &mut |e| {
        if let RunEvent::Resumed { timestep } = e {
            resumed_at = Some(timestep);
        }
        ControlFlow::Continue(())
    })
    .unwrap();
    assert_eq!(resumed_at, Some(275));
    assert_eq!(std::fs::read(&whole).unwrap(), std::fs::read(&out).unwrap(), "the stopped and resumed log differs");

    // Without checkpoints, a stop ends the run at once.
    let err = run(&cfg, &rlihf(0.3), Some(&bank()), &dir.path().join("x.mcap"), None, &mut { stop_at_first_progress })
        .unwrap_err();
    assert!(matches!(err, agent::AgentError::Interrupted { timestep: 256 }), "{err}");
}
