//! The one writer of rollout logs: an MCAP file with zstd chunks and JSON-schema channels,
//! each message numbered in sequence and stamped with one time for log and publish. The
//! agent writes its runs with it and the report's fixtures their test logs, so both make the
//! same file.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::RL_CHANNELS;

/// Why a log could not be written, with its path.
#[derive(Debug, thiserror::Error)]
#[error("{}: {reason}", path.display())]
pub struct WriteError {
    pub path: PathBuf,
    pub reason: String,
}

/// An open rollout log. [`LogWriter::finish`] writes the summary and index; a file that was
/// not finished is a truncated MCAP, which readers refuse.
pub struct LogWriter {
    path: PathBuf,
    w: mcap::Writer<BufWriter<File>>,
    /// Topic -> channel id, in registration order.
    channels: Vec<(String, u16)>,
    sequence: u32,
}

impl LogWriter {
    /// Creates `path` with no channel yet; the first message gets sequence number
    /// `sequence + 1` (a later segment of a checkpointed run continues the numbering).
    pub fn create(path: &Path, sequence: u32) -> Result<LogWriter, WriteError> {
        let err = |e: &dyn std::fmt::Display| WriteError { path: path.into(), reason: e.to_string() };
        let file = File::create(path).map_err(|e| err(&e))?;
        let w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("")
            .create(BufWriter::new(file))
            .map_err(|e| err(&e))?;
        Ok(LogWriter { path: path.into(), w, channels: Vec::new(), sequence })
    }

    /// Registers the `/rl/*` channels, in [`RL_CHANNELS`] order.
    pub fn add_rl_channels(&mut self) -> Result<(), WriteError> {
        for (name, topic, schema) in RL_CHANNELS {
            self.add_channel(name, schema, topic, "json")?;
        }
        Ok(())
    }

    /// Registers a channel on `topic` whose messages follow the JSON Schema `schema`
    /// (named `schema_name`) and are encoded as `encoding`.
    pub fn add_channel(
        &mut self,
        schema_name: &str,
        schema: &str,
        topic: &str,
        encoding: &str,
    ) -> Result<(), WriteError> {
        let schema_id = self.w.add_schema(schema_name, "jsonschema", schema.as_bytes()).map_err(|e| self.err(e))?;
        let id = self.w.add_channel(schema_id, topic, encoding, &BTreeMap::new()).map_err(|e| self.err(e))?;
        self.channels.push((topic.to_string(), id));
        Ok(())
    }

    /// Whether a channel is registered on `topic`.
    pub fn has_channel(&self, topic: &str) -> bool {
        self.channel(topic).is_some()
    }

    fn channel(&self, topic: &str) -> Option<u16> {
        self.channels.iter().find(|(t, _)| t == topic).map(|(_, id)| *id)
    }

    /// Writes `data` on `topic` at `t_ns`, as the next message in sequence.
    pub fn write(&mut self, topic: &str, t_ns: u64, data: &[u8]) -> Result<(), WriteError> {
        let sequence = self.sequence.wrapping_add(1);
        self.write_numbered(topic, sequence, t_ns, t_ns, data)?;
        self.sequence = sequence;
        Ok(())
    }

    /// Writes `value` as JSON on `topic` at `t_ns`. The value goes through `serde_json::Value`,
    /// so object keys are written in sorted order whatever the type's field order.
    pub fn write_json(&mut self, topic: &str, t_ns: u64, value: &impl Serialize) -> Result<(), WriteError> {
        let value = serde_json::to_value(value).map_err(|e| self.err(e))?;
        let data = serde_json::to_vec(&value).map_err(|e| self.err(e))?;
        self.write(topic, t_ns, &data)
    }

    /// Copies every message of a finished log (an earlier segment of the same run) to the end
    /// of this one, unchanged: same topic, sequence number, times and bytes.
    pub fn append(&mut self, segment: &Path) -> Result<(), WriteError> {
        let seg_err = |e: &dyn std::fmt::Display| WriteError { path: segment.into(), reason: e.to_string() };
        let bytes = std::fs::read(segment).map_err(|e| seg_err(&e))?;
        for message in mcap::MessageStream::new(&bytes).map_err(|e| seg_err(&e))? {
            let m = message.map_err(|e| seg_err(&e))?;
            self.write_numbered(&m.channel.topic, m.sequence, m.log_time, m.publish_time, &m.data)?;
            self.sequence = m.sequence;
        }
        Ok(())
    }

    fn write_numbered(
        &mut self,
        topic: &str,
        sequence: u32,
        log_time: u64,
        publish_time: u64,
        data: &[u8],
    ) -> Result<(), WriteError> {
        let channel_id = self.channel(topic).ok_or_else(|| self.err(format!("no channel registered on {topic}")))?;
        let header = mcap::records::MessageHeader { channel_id, sequence, log_time, publish_time };
        self.w.write_to_known_channel(&header, data).map_err(|e| self.err(e))
    }

    /// Sequence number of the last message written (messages are numbered from 1).
    pub fn sequence(&self) -> u32 {
        self.sequence
    }

    /// Writes the summary and index and flushes the file to disk.
    pub fn finish(mut self) -> Result<(), WriteError> {
        self.w.finish().map_err(|e| self.err(e))?;
        let path = self.path.clone();
        let file = self
            .w
            .into_inner()
            .into_inner()
            .map_err(|e| WriteError { path: path.clone(), reason: e.error().to_string() })?;
        file.sync_all().map_err(|e| WriteError { path, reason: e.to_string() })
    }

    fn err(&self, e: impl std::fmt::Display) -> WriteError {
        WriteError { path: self.path.clone(), reason: e.to_string() }
    }
}
