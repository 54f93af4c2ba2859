//! The rollout's MCAP log: one file per run, zstd chunks, JSON messages of the `rollout-log`
//! crate's types (schemas in `schemas/mcap/`: `rl.Run`, `rl.Step`, `rl.Episode`,
//! `rl.Evaluation`, `rl.Train`), plus Foxglove channels (`/eval/tf`, `/eval/scene`) for the evaluation
//! episodes that are rendered.
//!
//! Log time runs on the training clock: timestep `t` is at `t x control period`. A rendered
//! evaluation episode starts at the time of the timestep it evaluates, on its own topics, so
//! Foxglove can play it beside the training messages.

use std::path::Path;

use robot::foxglove;
use serde::Serialize;

use crate::AgentError;

pub use rollout_log::{
    Condition, EPISODE_TOPIC, EVAL_SCENE_TOPIC, EVAL_TF_TOPIC, EVAL_TOPIC, EpisodeMessage, EpisodeScore, EvalMessage,
    RUN_TOPIC, RunMessage, STEP_TOPIC, StageCounts, StepMessage, TRAIN_TOPIC, TrainMessage,
};

/// Every schema this log writes, by schema name (for tests that validate messages).
pub const SCHEMAS: &[(&str, &str)] = &[
    ("rl.Run", rollout_log::RUN_SCHEMA),
    ("rl.Step", rollout_log::STEP_SCHEMA),
    ("rl.Episode", rollout_log::EPISODE_SCHEMA),
    ("rl.Evaluation", rollout_log::EVAL_SCHEMA),
    ("rl.Train", rollout_log::TRAIN_SCHEMA),
    ("foxglove.FrameTransforms", foxglove::FRAME_TRANSFORMS_SCHEMA),
    ("foxglove.SceneUpdate", foxglove::SCENE_UPDATE_SCHEMA),
];

/// An open rollout log: the `/rl/*` channels, then the two Foxglove channels. Call
/// [`RolloutLog::finish`] to write the summary and index.
pub struct RolloutLog {
    w: rollout_log::LogWriter,
    dt_ns: u64,
}

impl RolloutLog {
    pub fn create(path: &Path, control_dt: f64) -> Result<RolloutLog, AgentError> {
        Self::continuing(path, control_dt, 0)
    }

    /// A log whose first message gets sequence number `sequence + 1`: the next segment of a
    /// run that is checkpointed (see [`crate::rollout`]).
    pub fn continuing(path: &Path, control_dt: f64, sequence: u32) -> Result<RolloutLog, AgentError> {
        let mut w = rollout_log::LogWriter::create(path, sequence)?;
        w.add_rl_channels()?;
        w.add_channel("foxglove.FrameTransforms", foxglove::FRAME_TRANSFORMS_SCHEMA, EVAL_TF_TOPIC, "json")?;
        w.add_channel("foxglove.SceneUpdate", foxglove::SCENE_UPDATE_SCHEMA, EVAL_SCENE_TOPIC, "json")?;
        let dt_ns = (control_dt * 1e9).round() as u64;
        Ok(RolloutLog { w, dt_ns })
    }

    /// Log time of a training timestep.
    pub fn time_of(&self, timestep: u64) -> u64 {
        timestep * self.dt_ns
    }

    fn write_at_step<T: Serialize>(&mut self, topic: &str, timestep: u64, msg: &T) -> Result<(), AgentError> {
        let t_ns = self.time_of(timestep);
        Ok(self.w.write_json(topic, t_ns, msg)?)
    }

    pub fn run(&mut self, msg: &RunMessage) -> Result<(), AgentError> {
        self.write_at_step(RUN_TOPIC, 0, msg)
    }

    pub fn step(&mut self, msg: &StepMessage) -> Result<(), AgentError> {
        self.write_at_step(STEP_TOPIC, msg.timestep, msg)
    }

    pub fn episode(&mut self, msg: &EpisodeMessage) -> Result<(), AgentError> {
        self.write_at_step(EPISODE_TOPIC, msg.timestep, msg)
    }

    pub fn eval(&mut self, msg: &EvalMessage) -> Result<(), AgentError> {
        self.write_at_step(EVAL_TOPIC, msg.timestep, msg)
    }

    pub fn train(&mut self, msg: &TrainMessage) -> Result<(), AgentError> {
        self.write_at_step(TRAIN_TOPIC, msg.timestep, msg)
    }

    /// One Foxglove frame of a rendered evaluation episode, `t_ns` on the log clock.
    pub fn frame(&mut self, t_ns: u64, tf: &serde_json::Value) -> Result<(), AgentError> {
        Ok(self.w.write_json(EVAL_TF_TOPIC, t_ns, tf)?)
    }

    pub fn scene(&mut self, t_ns: u64, scene: &serde_json::Value) -> Result<(), AgentError> {
        Ok(self.w.write_json(EVAL_SCENE_TOPIC, t_ns, scene)?)
    }

    /// Copies every message of a finished log of this kind (a segment) to the end of this
    /// one, unchanged: same channel, sequence number, times and bytes.
    pub fn append(&mut self, segment: &Path) -> Result<(), AgentError> {
        Ok(self.w.append(segment)?)
    }

    /// Sequence number of the last message written (messages are numbered from 1).
    pub fn sequence(&self) -> u32 {
        self.w.sequence()
    }

    pub fn messages(&self) -> u64 {
        self.w.sequence() as u64
    }

    /// Writes the summary and index and flushes the file to disk.
    pub fn finish(self) -> Result<(), AgentError> {
        Ok(self.w.finish()?)
    }
}

impl From<rollout_log::WriteError> for AgentError {
    fn from(e: rollout_log::WriteError) -> AgentError {
        AgentError::Log { path: e.path, reason: e.reason }
    }
}
