//! A run's training scalars as a TensorBoard event file, so `tensorboard --logdir` shows what
//! SB3's logger would: `train/actor_loss`, `train/critic_loss`, `train/ent_coef`,
//! `train/entropy`, `train/mean_q` and `rollout/ep_env_return`, `rollout/ep_feedback_return` at
//! each training episode's last timestep (`/rl/train`), and `eval/mean_env_return`,
//! `eval/success_rate` at each evaluation (`/rl/eval`).
//!
//! The format is TensorFlow's: a TFRecord file (each record: its length as a little-endian
//! u64, the masked CRC-32C of those 8 bytes, the data, the masked CRC-32C of the data) of
//! `tensorflow.Event` protocol buffers. The first event holds only `file_version`; each other
//! holds one `Summary` of `simple_value`s at one step. The few fields written are encoded here
//! by hand (wire format: tag = field number << 3 | wire type).
//!
//! Every event's `wall_time` is 0: a clock would make the file differ on every rebuild, and
//! the runs are meant to be compared by step.

use crate::log::{EvalMessage, RunLog};

/// The event file's name inside a metrics directory. TensorBoard reads any file whose name
/// contains `tfevents`; the usual timestamp and host name are left out to stay deterministic.
pub const EVENTS_FILE: &str = "events.out.tfevents.0.make-paper";

/// The value `tensorflow.Event.file_version` of a current event file.
const FILE_VERSION: &str = "brain.Event:2";

/// The event file of a run: its bytes.
pub fn events(log: &RunLog) -> Vec<u8> {
    let mut summaries: Vec<(u64, Vec<(&str, f64)>)> = log.train.iter().map(|t| (t.timestep, t.scalars())).collect();
    summaries.extend(log.evaluations.iter().map(|e| (e.timestep, eval_scalars(e))));
    // Steps in order (stable: training before evaluation at one step), as a training process
    // writes them; TensorBoard treats a step that goes back as a restart and drops data.
    summaries.sort_by_key(|(step, _)| *step);
    let mut out = Vec::new();
    record(&mut out, &event(None, Some(FILE_VERSION), &[]));
    for (step, values) in summaries {
        record(&mut out, &event(Some(step), None, &values));
    }
    out
}

fn eval_scalars(e: &EvalMessage) -> Vec<(&'static str, f64)> {
    let tag = |name: &'static str, final_name: &'static str| if e.is_final { final_name } else { name };
    vec![
        (tag("eval/mean_env_return", "eval/final_mean_env_return"), e.mean_env_return),
        (tag("eval/success_rate", "eval/final_success_rate"), e.success_rate),
    ]
}

/// One TFRecord: length, masked CRC of the length, data, masked CRC of the data.
fn record(out: &mut Vec<u8>, data: &[u8]) {
    let len = (data.len() as u64).to_le_bytes();
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc(data).to_le_bytes());
}

/// TFRecord's CRC: CRC-32C, rotated right by 15 bits, plus a constant.
pub fn masked_crc(data: &[u8]) -> u32 {
    let crc = crc32c::crc32c(data);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// A `tensorflow.Event`: `wall_time` (1, double), `step` (2, int64), `file_version` (3,
/// string), `summary` (5, `Summary`: repeated `value` (1) of `Summary.Value`: `tag` (1,
/// string), `simple_value` (2, float)).
fn event(step: Option<u64>, file_version: Option<&str>, values: &[(&str, f64)]) -> Vec<u8> {
    let mut e = Vec::new();
    key(&mut e, 1, 1);
    e.extend_from_slice(&0f64.to_le_bytes());
    if let Some(step) = step {
        key(&mut e, 2, 0);
        varint(&mut e, step);
    }
    if let Some(v) = file_version {
        bytes_field(&mut e, 3, v.as_bytes());
    }
    if !values.is_empty() {
        let mut summary = Vec::new();
        for (tag, value) in values {
            let mut v = Vec::new();
            bytes_field(&mut v, 1, tag.as_bytes());
            key(&mut v, 2, 5);
            v.extend_from_slice(&(*value as f32).to_le_bytes());
            bytes_field(&mut summary, 1, &v);
        }
        bytes_field(&mut e, 5, &summary);
    }
    e
}

fn key(out: &mut Vec<u8>, field: u32, wire_type: u32) {
    varint(out, u64::from(field << 3 | wire_type));
}

fn bytes_field(out: &mut Vec<u8>, field: u32, bytes: &[u8]) {
    key(out, field, 2);
    varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

fn varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8 & 0x7f) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_masked_crc_is_tensorflows() {
        // CRC-32C of "123456789" is 0xe3069283 (the standard check value).
        assert_eq!(crc32c::crc32c(b"123456789"), 0xe306_9283);
        assert_eq!(masked_crc(b"123456789"), 0xe306_9283u32.rotate_right(15).wrapping_add(0xa282_ead8));
    }

    #[test]
    fn varints_are_little_endian_base_128() {
        let enc = |v| {
            let mut out = Vec::new();
            varint(&mut out, v);
            out
        };
        assert_eq!(enc(1), [1]);
        assert_eq!(enc(300), [0xac, 0x02]);
        assert_eq!(enc(250_000), [0x90, 0xa1, 0x0f]);
    }
}
