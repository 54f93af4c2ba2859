//! Reading a rollout's MCAP log (`schemas/mcap/rl.*.json`, the `rollout-log` crate's types)
//! into typed records. Only the
//! `/rl/*` channels are decoded; the Foxglove channels (`/tf`, `/scene`) are skipped. `/rl/step`
//! is not kept step by step, only summarised ([`StepSummary`]), because it is by far the
//! largest channel and the tables need only episodes and evaluations.

use std::path::Path;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::ReportError;

use rollout_log::StepMessage;
pub use rollout_log::{
    Condition, EPISODE_TOPIC, EVAL_TOPIC, EpisodeMessage, EpisodeScore, EvalMessage, RUN_TOPIC, RunMessage, STEP_TOPIC,
    TRAIN_TOPIC, TrainMessage,
};

/// What the `/rl/step` channel says about the feedback a run got: how often the decoder was
/// consulted, and whether its `p_t` separated erroneous from correct actions.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StepSummary {
    pub steps: u64,
    /// Steps with a decoder probability (`p_t` not null).
    pub feedback_steps: u64,
    /// Steps the oracle called erroneous.
    pub erroneous_steps: u64,
    pub collision_steps: u64,
    /// Mean `p_t` over erroneous steps with feedback (null without any).
    pub mean_p_t_erroneous: Option<f64>,
    /// Mean `p_t` over correct steps with feedback (null without any).
    pub mean_p_t_correct: Option<f64>,
    /// Mean `r_hf` over all steps (null without steps).
    pub mean_r_hf: Option<f64>,
    /// The largest reward SAC learned from on any step (null without steps; absent from
    /// metrics written before it was recorded): what bounds an honest critic
    /// ([`crate::health`]).
    #[serde(default)]
    pub max_reward: Option<f64>,
}

#[derive(Default)]
struct StepAccumulator {
    summary: StepSummary,
    sum_p_err: f64,
    n_p_err: u64,
    sum_p_ok: f64,
    n_p_ok: u64,
    sum_r_hf: f64,
}

impl StepAccumulator {
    fn add(&mut self, s: &StepMessage) {
        let m = &mut self.summary;
        m.steps += 1;
        m.erroneous_steps += u64::from(s.erroneous);
        m.collision_steps += u64::from(s.collision);
        self.sum_r_hf += f64::from(s.r_hf);
        let reward = f64::from(s.reward);
        m.max_reward = Some(m.max_reward.map_or(reward, |r| r.max(reward)));
        if let Some(p) = s.p_t.map(f64::from) {
            m.feedback_steps += 1;
            if s.erroneous {
                self.sum_p_err += p;
                self.n_p_err += 1;
            } else {
                self.sum_p_ok += p;
                self.n_p_ok += 1;
            }
        }
    }

    fn finish(mut self) -> StepSummary {
        let mean = |s: f64, n: u64| (n > 0).then(|| s / n as f64);
        self.summary.mean_p_t_erroneous = mean(self.sum_p_err, self.n_p_err);
        self.summary.mean_p_t_correct = mean(self.sum_p_ok, self.n_p_ok);
        self.summary.mean_r_hf = mean(self.sum_r_hf, self.summary.steps);
        self.summary
    }
}

/// Everything the metrics tables are built from, in log order.
#[derive(Debug, Clone)]
pub struct RunLog {
    pub run: RunMessage,
    pub episodes: Vec<EpisodeMessage>,
    pub evaluations: Vec<EvalMessage>,
    /// `/rl/train`, one per training episode (empty in a log written before the channel).
    pub train: Vec<TrainMessage>,
    pub steps: StepSummary,
}

#[derive(Default)]
struct Collected {
    runs: Vec<RunMessage>,
    episodes: Vec<EpisodeMessage>,
    evaluations: Vec<EvalMessage>,
    train: Vec<TrainMessage>,
    steps: StepAccumulator,
}

/// Reads the `/rl/*` channels of one rollout log.
pub fn read_log(path: &Path) -> Result<RunLog, ReportError> {
    let bytes = std::fs::read(path).map_err(|e| ReportError::io(path, e))?;
    let stream = mcap::MessageStream::new(&bytes).map_err(|source| ReportError::Mcap { path: path.into(), source })?;
    let mut c = Collected::default();
    let mut counts = [0usize; TOPICS.len()];
    for message in stream {
        let message = message.map_err(|source| ReportError::Mcap { path: path.into(), source })?;
        let Some(slot) = topic_slot(&message.channel.topic) else { continue };
        if message.channel.message_encoding != "json" {
            return Err(ReportError::Encoding {
                path: path.into(),
                topic: message.channel.topic.clone(),
                found: message.channel.message_encoding.clone(),
            });
        }
        let index = counts[slot];
        counts[slot] += 1;
        collect(&mut c, slot, index, &message.data, path)?;
    }
    finish(c, path)
}

const TOPICS: [&str; 5] = [RUN_TOPIC, STEP_TOPIC, EPISODE_TOPIC, EVAL_TOPIC, TRAIN_TOPIC];

fn topic_slot(topic: &str) -> Option<usize> {
    TOPICS.iter().position(|t| *t == topic)
}

fn decode<T: DeserializeOwned>(data: &[u8], slot: usize, index: usize, path: &Path) -> Result<T, ReportError> {
    serde_json::from_slice(data).map_err(|source| ReportError::BadJson {
        path: path.into(),
        topic: TOPICS[slot],
        index,
        source,
    })
}

fn collect(c: &mut Collected, slot: usize, index: usize, data: &[u8], path: &Path) -> Result<(), ReportError> {
    match slot {
        0 => c.runs.push(decode(data, slot, index, path)?),
        1 => c.steps.add(&decode::<StepMessage>(data, slot, index, path)?),
        2 => c.episodes.push(decode(data, slot, index, path)?),
        3 => c.evaluations.push(decode(data, slot, index, path)?),
        _ => c.train.push(decode(data, slot, index, path)?),
    }
    Ok(())
}

fn finish(mut c: Collected, path: &Path) -> Result<RunLog, ReportError> {
    let run = match c.runs.len() {
        0 => return Err(ReportError::MissingTopic { path: path.into(), topic: RUN_TOPIC }),
        1 => c.runs.remove(0),
        count => return Err(ReportError::RunCount { path: path.into(), count }),
    };
    if c.evaluations.is_empty() {
        return Err(ReportError::MissingTopic { path: path.into(), topic: EVAL_TOPIC });
    }
    match c.evaluations.iter().filter(|e| e.is_final).count() {
        0 => return Err(ReportError::NoFinalEvaluation { path: path.into() }),
        1 => {}
        count => return Err(ReportError::ManyFinalEvaluations { path: path.into(), count }),
    }
    if let Some(i) = c.evaluations.iter().position(|e| e.episodes.is_empty()) {
        let t = c.evaluations[i].timestep;
        return Err(ReportError::invalid(
            path,
            format!("evaluation at timestep {t} (message {i} of {EVAL_TOPIC}) has no episodes"),
        ));
    }
    // Log order is time order for a sequential writer; sorting makes the tables independent of
    // how chunks were laid out.
    c.episodes.sort_by_key(|e| (e.timestep, e.episode));
    c.evaluations.sort_by_key(|e| (e.timestep, e.is_final));
    c.train.sort_by_key(|t| (t.timestep, t.episode));
    Ok(RunLog { run, episodes: c.episodes, evaluations: c.evaluations, train: c.train, steps: c.steps.finish() })
}
