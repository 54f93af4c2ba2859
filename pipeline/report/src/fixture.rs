//! Writing rollout logs for tests here and downstream, with the agent's writer
//! ([`rollout_log::LogWriter`]) and the JSON Schemas of `schemas/mcap/`. Not used by the
//! pipeline itself.

use std::path::Path;

use serde::Serialize;
use serde_json::json;

use crate::ReportError;
use crate::log::{
    Condition, EPISODE_TOPIC, EVAL_TOPIC, EpisodeMessage, EpisodeScore, EvalMessage, RUN_TOPIC, RunMessage, STEP_TOPIC,
    TRAIN_TOPIC, TrainMessage,
};

const TF_SCHEMA: &str = include_str!("../../../schemas/mcap/foxglove.FrameTransforms.json");

/// Control period of the environment (20 Hz), for log times.
pub const STEP_NS: u64 = 50_000_000;

/// `(schema name, schema)` of a topic: the `/rl/*` ones from `rollout_log`, any other a
/// Foxglove transform channel.
fn schema_of(topic: &str) -> (&'static str, &'static str) {
    rollout_log::RL_CHANNELS
        .iter()
        .find(|(_, t, _)| *t == topic)
        .map_or(("foxglove.FrameTransforms", TF_SCHEMA), |(name, _, schema)| (*name, *schema))
}

/// A rollout log being written for a test; a channel is registered the first time its
/// topic is written.
pub struct FixtureWriter {
    w: rollout_log::LogWriter,
}

impl FixtureWriter {
    /// Creates `path`.
    pub fn create(path: &Path) -> Result<Self, ReportError> {
        Ok(FixtureWriter { w: rollout_log::LogWriter::create(path, 0).map_err(invalid)? })
    }

    /// Writes raw bytes on `topic` (JSON-encoded channel) at `t_ns`.
    pub fn raw(&mut self, topic: &str, t_ns: u64, data: &[u8]) -> Result<(), ReportError> {
        self.raw_with_encoding(topic, "json", t_ns, data)
    }

    /// Writes raw bytes on `topic`, registering the channel with `encoding` if it is new.
    pub fn raw_with_encoding(
        &mut self,
        topic: &str,
        encoding: &str,
        t_ns: u64,
        data: &[u8],
    ) -> Result<(), ReportError> {
        if !self.w.has_channel(topic) {
            let (name, schema) = schema_of(topic);
            self.w.add_channel(name, schema, topic, encoding).map_err(invalid)?;
        }
        self.w.write(topic, t_ns, data).map_err(invalid)
    }

    /// Writes `value` as JSON on `topic` at `t_ns`.
    pub fn json(&mut self, topic: &str, t_ns: u64, value: &impl Serialize) -> Result<(), ReportError> {
        let data = serde_json::to_vec(value).map_err(|e| ReportError::invalid("fixture", e.to_string()))?;
        self.raw(topic, t_ns, &data)
    }

    /// Writes the summary and closes the file.
    pub fn finish(self) -> Result<(), ReportError> {
        self.w.finish().map_err(invalid)
    }
}

fn invalid(e: rollout_log::WriteError) -> ReportError {
    ReportError::invalid(e.path, e.reason)
}

/// The content of one rollout log.
#[derive(Debug, Clone)]
pub struct FixtureRun {
    pub run: RunMessage,
    pub episodes: Vec<EpisodeMessage>,
    pub evaluations: Vec<EvalMessage>,
    /// Number of `/rl/step` messages to write (synthetic, every 4th erroneous).
    pub steps: u64,
}

/// The synthetic `/rl/train` message [`write_run`] writes after training episode `e`: the
/// first episode is the warm-up (no gradient steps), each later one takes one per step, and
/// the losses fall with the episode number.
pub fn train_message(e: &EpisodeMessage) -> TrainMessage {
    let updates = if e.episode == 0 { 0 } else { u64::from(e.length) };
    let k = f64::from(e.episode);
    let trained = |v: f64| (updates > 0).then_some(v);
    TrainMessage {
        timestep: e.timestep,
        episode: e.episode,
        updates,
        total_updates: u64::from(e.length) * u64::from(e.episode),
        actor_loss: trained(-k),
        critic_loss: trained(1.0 / (1.0 + k)),
        entropy_coef: trained(0.5f64.powf(k)),
        entropy: trained(1.0 - 0.1 * k),
        mean_q: trained(k),
        env_return: e.env_return,
        feedback_return: e.total_return - e.env_return,
    }
}

/// A `/rl/run` message with small settings.
pub fn run_message(
    condition: Condition,
    alpha: f64,
    subject: Option<&str>,
    seed: u64,
    total_steps: u64,
    eval_every: u64,
) -> RunMessage {
    RunMessage {
        condition,
        alpha,
        subject: subject.map(str::to_string),
        seed,
        task: "lift-place".into(),
        total_steps,
        eval_every,
        eval_episodes: 2,
        horizon: 100,
        feedback_interval: 1,
        feedback_delay: 0,
    }
}

/// An evaluation whose episodes are given; the means are computed from them.
pub fn evaluation(timestep: u64, is_final: bool, episodes: Vec<EpisodeScore>) -> EvalMessage {
    let n = episodes.len().max(1) as f64;
    EvalMessage {
        timestep,
        is_final,
        mean_env_return: episodes.iter().map(|e| e.env_return).sum::<f64>() / n,
        success_rate: episodes.iter().filter(|e| e.success).count() as f64 / n,
        episodes,
    }
}

fn step_json(run: &RunMessage, t: u64) -> serde_json::Value {
    let erroneous = t.is_multiple_of(4);
    let p_t = (run.condition == Condition::Rlihf).then_some(if erroneous { 0.75 } else { 0.25 });
    let r_hf = p_t.map_or(0.0, |p| run.alpha * (0.5 - p));
    json!({
        "timestep": t, "episode": (t - 1) / run.horizon.max(1), "action": vec![0.0; 7],
        "r_env": 0.0, "r_hf": r_hf, "reward": r_hf, "p_t": p_t,
        "erroneous": erroneous, "collision": t.is_multiple_of(50),
    })
}

/// Writes `fixture` to `path` in log-time order, each episode followed by its
/// [`train_message`], with one `/tf` message the reader must skip.
pub fn write_run(path: &Path, fixture: &FixtureRun) -> Result<(), ReportError> {
    let mut w = FixtureWriter::create(path)?;
    w.json(RUN_TOPIC, 0, &fixture.run)?;
    w.json("/tf", 0, &json!({ "transforms": [] }))?;
    let mut events: Vec<(u64, u8, usize)> = Vec::new();
    events.extend((1..=fixture.steps).map(|t| (t, 0u8, 0usize)));
    events.extend(fixture.episodes.iter().enumerate().map(|(i, e)| (e.timestep, 1, i)));
    events.extend(fixture.evaluations.iter().enumerate().map(|(i, e)| (e.timestep, 2, i)));
    events.sort();
    for (t, kind, i) in events {
        match kind {
            0 => w.json(STEP_TOPIC, t * STEP_NS, &step_json(&fixture.run, t))?,
            1 => {
                w.json(EPISODE_TOPIC, t * STEP_NS, &fixture.episodes[i])?;
                w.json(TRAIN_TOPIC, t * STEP_NS, &train_message(&fixture.episodes[i]))?;
            }
            _ => w.json(EVAL_TOPIC, t * STEP_NS, &fixture.evaluations[i])?,
        }
    }
    w.finish()
}

/// A deterministic synthetic run: a saturating learning curve whose speed grows with `speed`,
/// episodes of `horizon` steps, `eval_episodes` evaluation episodes per grid point.
pub fn synthetic_run(mut run: RunMessage, speed: f64, with_steps: bool) -> FixtureRun {
    run.eval_episodes = run.eval_episodes.max(1);
    let total = run.total_steps;
    let progress = |t: u64| 1.0 - (-speed * t as f64 / total.max(1) as f64).exp();
    let episodes: Vec<EpisodeMessage> = (0..total / run.horizon)
        .map(|i| {
            let t = (i + 1) * run.horizon;
            let p = progress(t);
            EpisodeMessage {
                episode: i as u32,
                timestep: t,
                success: p > 0.6 && i % 2 == 0,
                path_efficiency: (0.3 + 0.6 * p).min(1.0),
                collisions: ((1.0 - p) * 4.0) as u32,
                length: run.horizon as u32,
                held_steps: 0,
                lifted_steps: 0,
                success_steps: 0,
                env_return: p,
                total_return: p + 0.05 * run.alpha,
            }
        })
        .collect();
    let mut evaluations = Vec::new();
    let mut t = 0;
    while t < total {
        evaluations.push(evaluation(t, false, eval_episodes(run.eval_episodes, progress(t), run.seed)));
        t += run.eval_every.max(1);
    }
    evaluations.push(evaluation(total, true, eval_episodes(run.eval_episodes, progress(total), run.seed)));
    let steps = if with_steps { total } else { 0 };
    FixtureRun { run, episodes, evaluations, steps }
}

fn eval_episodes(n: u64, p: f64, seed: u64) -> Vec<EpisodeScore> {
    (0..n)
        .map(|k| {
            let jitter = ((seed * 7 + k * 3) % 5) as f64 * 0.02;
            EpisodeScore {
                success: p + jitter > 0.7,
                path_efficiency: (0.3 + 0.6 * p + jitter).min(1.0),
                collisions: ((1.0 - p) * 3.0 + k as f64) as u32,
                length: 100,
                env_return: p + jitter,
            }
        })
        .collect()
}
