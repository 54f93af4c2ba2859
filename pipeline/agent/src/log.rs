//! The rollout's MCAP log: one file per run, zstd chunks, JSON messages of the `rollout-log`
//! crate's types (schemas in `schemas/mcap/`: `rl.Run`, `rl.Step`, `rl.Episode`,
//! `rl.Evaluation`, `rl.Train`), plus Foxglove channels (`/eval/tf`, `/eval/scene`) for the evaluation
//! episodes that are rendered.
//!
//! Log time runs on the training clock: timestep `t` is at `t x control period`. A rendered
//! evaluation episode starts at the time of the timestep it evaluates, on its own topics, so
//! Foxglove can play it beside the training messages.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use robot::foxglove;
use serde::Serialize;

use crate::AgentError;

pub use rollout_log::{
    Condition, EPISODE_TOPIC, EVAL_SCENE_TOPIC, EVAL_TF_TOPIC, EVAL_TOPIC, EpisodeMessage, EpisodeScore, EvalMessage,
    RUN_TOPIC, RunMessage, STEP_TOPIC, StepMessage, TRAIN_TOPIC, TrainMessage,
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

struct Channels {
    run: u16,
    step: u16,
    episode: u16,
    eval: u16,
    train: u16,
    tf: u16,
    scene: u16,
}

/// An open rollout log. Call [`RolloutLog::finish`] to write the summary and index; a file
/// that was not finished is a truncated MCAP, which readers refuse.
pub struct RolloutLog {
    path: PathBuf,
    w: mcap::Writer<BufWriter<File>>,
    ch: Channels,
    seq: u32,
    dt_ns: u64,
}

impl RolloutLog {
    pub fn create(path: &Path, control_dt: f64) -> Result<RolloutLog, AgentError> {
        Self::continuing(path, control_dt, 0)
    }

    /// A log whose first message gets sequence number `sequence + 1`: the next segment of a
    /// run that is checkpointed (see [`crate::rollout`]).
    pub fn continuing(path: &Path, control_dt: f64, sequence: u32) -> Result<RolloutLog, AgentError> {
        let file = File::create(path).map_err(|source| AgentError::Io { path: path.to_path_buf(), source })?;
        let mut w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("")
            .create(BufWriter::new(file))
            .map_err(|e| log_err(path, e))?;
        let mut add = |name: &str, schema: &str, topic: &str| {
            foxglove::add_json_channel(&mut w, name, schema, topic).map_err(|e| log_err(path, e))
        };
        let [run, step, episode, eval, train] =
            rollout_log::RL_CHANNELS.map(|(name, topic, schema)| add(name, schema, topic));
        let ch = Channels {
            run: run?,
            step: step?,
            episode: episode?,
            eval: eval?,
            train: train?,
            tf: add("foxglove.FrameTransforms", foxglove::FRAME_TRANSFORMS_SCHEMA, EVAL_TF_TOPIC)?,
            scene: add("foxglove.SceneUpdate", foxglove::SCENE_UPDATE_SCHEMA, EVAL_SCENE_TOPIC)?,
        };
        let dt_ns = (control_dt * 1e9).round() as u64;
        Ok(RolloutLog { path: path.to_path_buf(), w, ch, seq: sequence, dt_ns })
    }

    /// Log time of a training timestep.
    pub fn time_of(&self, timestep: u64) -> u64 {
        timestep * self.dt_ns
    }

    fn write(&mut self, channel: u16, t_ns: u64, msg: &serde_json::Value) -> Result<(), AgentError> {
        self.seq = self.seq.wrapping_add(1);
        foxglove::write_json(&mut self.w, channel, self.seq, t_ns, msg).map_err(|e| log_err(&self.path, e))
    }

    fn write_msg<T: Serialize>(&mut self, channel: u16, t_ns: u64, msg: &T) -> Result<(), AgentError> {
        let value = serde_json::to_value(msg).map_err(|e| log_err(&self.path, e))?;
        self.write(channel, t_ns, &value)
    }

    pub fn run(&mut self, msg: &RunMessage) -> Result<(), AgentError> {
        self.write_msg(self.ch.run, 0, msg)
    }

    pub fn step(&mut self, msg: &StepMessage) -> Result<(), AgentError> {
        self.write_msg(self.ch.step, self.time_of(msg.timestep), msg)
    }

    pub fn episode(&mut self, msg: &EpisodeMessage) -> Result<(), AgentError> {
        self.write_msg(self.ch.episode, self.time_of(msg.timestep), msg)
    }

    pub fn eval(&mut self, msg: &EvalMessage) -> Result<(), AgentError> {
        self.write_msg(self.ch.eval, self.time_of(msg.timestep), msg)
    }

    pub fn train(&mut self, msg: &TrainMessage) -> Result<(), AgentError> {
        self.write_msg(self.ch.train, self.time_of(msg.timestep), msg)
    }

    /// One Foxglove frame of a rendered evaluation episode, `t_ns` on the log clock.
    pub fn frame(&mut self, t_ns: u64, tf: &serde_json::Value) -> Result<(), AgentError> {
        self.write(self.ch.tf, t_ns, tf)
    }

    pub fn scene(&mut self, t_ns: u64, scene: &serde_json::Value) -> Result<(), AgentError> {
        self.write(self.ch.scene, t_ns, scene)
    }

    /// Copies every message of a finished log of this kind (a segment) to the end of this
    /// one, unchanged: same channel, sequence number, times and bytes.
    pub fn append(&mut self, segment: &Path) -> Result<(), AgentError> {
        let bytes = std::fs::read(segment).map_err(|source| AgentError::Io { path: segment.to_path_buf(), source })?;
        let stream = mcap::MessageStream::new(&bytes).map_err(|e| log_err(segment, e))?;
        for message in stream {
            let message = message.map_err(|e| log_err(segment, e))?;
            let channel_id = self
                .channel_of(&message.channel.topic)
                .ok_or_else(|| log_err(segment, format!("unknown topic {}", message.channel.topic)))?;
            let header = mcap::records::MessageHeader {
                channel_id,
                sequence: message.sequence,
                log_time: message.log_time,
                publish_time: message.publish_time,
            };
            self.w.write_to_known_channel(&header, &message.data).map_err(|e| log_err(&self.path, e))?;
            self.seq = message.sequence;
        }
        Ok(())
    }

    fn channel_of(&self, topic: &str) -> Option<u16> {
        let ch = &self.ch;
        [
            (RUN_TOPIC, ch.run),
            (STEP_TOPIC, ch.step),
            (EPISODE_TOPIC, ch.episode),
            (EVAL_TOPIC, ch.eval),
            (TRAIN_TOPIC, ch.train),
            (EVAL_TF_TOPIC, ch.tf),
            (EVAL_SCENE_TOPIC, ch.scene),
        ]
        .into_iter()
        .find(|(t, _)| *t == topic)
        .map(|(_, id)| id)
    }

    /// Sequence number of the last message written (messages are numbered from 1).
    pub fn sequence(&self) -> u32 {
        self.seq
    }

    pub fn messages(&self) -> u64 {
        self.seq as u64
    }

    /// Writes the summary and index and flushes the file to disk.
    pub fn finish(mut self) -> Result<(), AgentError> {
        self.w.finish().map_err(|e| log_err(&self.path, e))?;
        let file = self.w.into_inner().into_inner().map_err(|e| log_err(&self.path, e.error()))?;
        file.sync_all().map_err(|source| AgentError::Io { path: self.path.clone(), source })
    }
}

fn log_err(path: &Path, e: impl std::fmt::Display) -> AgentError {
    AgentError::Log { path: path.to_path_buf(), reason: e.to_string() }
}
