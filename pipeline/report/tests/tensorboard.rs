//! The TensorBoard event file of a run, read back with an independent decoder of TFRecord
//! framing and the `tensorflow.Event` fields: every checksum holds, the first event is the
//! file version, and the scalars are the run's `/rl/train` and `/rl/eval` values at their steps.
//! (A peer script, `pipeline/report/benches/peers/tensorboard_events.py`, reads the same files
//! with the `tensorboard` package itself.)

mod common;

use report::log::read_log;
use report::tensorboard::{events, masked_crc};

/// The records of a TFRecord file; panics on a bad length or checksum.
fn records(mut bytes: &[u8]) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    while !bytes.is_empty() {
        let len_bytes = &bytes[..8];
        let len = u64::from_le_bytes(len_bytes.try_into().unwrap()) as usize;
        assert_eq!(u32::from_le_bytes(bytes[8..12].try_into().unwrap()), masked_crc(len_bytes), "length checksum");
        let data = &bytes[12..12 + len];
        let crc = u32::from_le_bytes(bytes[12 + len..16 + len].try_into().unwrap());
        assert_eq!(crc, masked_crc(data), "data checksum of record {}", out.len());
        out.push(data.to_vec());
        bytes = &bytes[16 + len..];
    }
    out
}

fn varint(b: &[u8], at: &mut usize) -> u64 {
    let (mut v, mut shift) = (0u64, 0);
    loop {
        let byte = b[*at];
        *at += 1;
        v |= u64::from(byte & 0x7f) << shift;
        if byte < 0x80 {
            return v;
        }
        shift += 7;
    }
}

/// `(field number, value)` of a message: varints as `Varint`, fixed widths as bytes,
/// length-delimited fields as their bytes.
#[derive(Debug)]
enum Field {
    Varint(u64),
    Fixed(Vec<u8>),
    Bytes(Vec<u8>),
}

fn fields(b: &[u8]) -> Vec<(u64, Field)> {
    let mut at = 0;
    let mut out = Vec::new();
    while at < b.len() {
        let key = varint(b, &mut at);
        let value = match key & 7 {
            0 => Field::Varint(varint(b, &mut at)),
            1 => {
                at += 8;
                Field::Fixed(b[at - 8..at].to_vec())
            }
            5 => {
                at += 4;
                Field::Fixed(b[at - 4..at].to_vec())
            }
            2 => {
                let len = varint(b, &mut at) as usize;
                at += len;
                Field::Bytes(b[at - len..at].to_vec())
            }
            w => panic!("unexpected wire type {w}"),
        };
        out.push((key >> 3, value));
    }
    out
}

/// `(step, tag, value)` of every scalar, and the file version.
fn scalars(file: &[u8]) -> (String, Vec<(u64, String, f32)>) {
    let recs = records(file);
    let mut version = String::new();
    let mut out = Vec::new();
    for r in &recs {
        let mut step = 0;
        for (field, value) in fields(r) {
            match (field, value) {
                (1, Field::Fixed(w)) => assert_eq!(f64::from_le_bytes(w.try_into().unwrap()), 0.0, "wall_time"),
                (2, Field::Varint(s)) => step = s,
                (3, Field::Bytes(v)) => version = String::from_utf8(v).unwrap(),
                (5, Field::Bytes(summary)) => {
                    for (f, value) in fields(&summary) {
                        let (1, Field::Bytes(value)) = (f, value) else { panic!("Summary field {f}") };
                        let (mut tag, mut x) = (String::new(), f32::NAN);
                        for (g, v) in fields(&value) {
                            match (g, v) {
                                (1, Field::Bytes(t)) => tag = String::from_utf8(t).unwrap(),
                                (2, Field::Fixed(w)) => x = f32::from_le_bytes(w.try_into().unwrap()),
                                other => panic!("Summary.Value field {other:?}"),
                            }
                        }
                        out.push((step, tag, x));
                    }
                }
                other => panic!("Event field {other:?}"),
            }
        }
    }
    (version, out)
}

#[test]
fn the_event_file_holds_every_training_and_evaluation_scalar_at_its_step() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    report::fixture::write_run(&path, &common::hand_runs()[2]).unwrap();
    let log = read_log(&path).unwrap();
    let file = events(&log);
    let (version, got) = scalars(&file);
    assert_eq!(version, "brain.Event:2");
    let mut want: Vec<(u64, String, f32)> = Vec::new();
    for t in &log.train {
        want.extend(t.scalars().into_iter().map(|(tag, v)| (t.timestep, tag.to_string(), v as f32)));
    }
    for e in &log.evaluations {
        let prefix = if e.is_final { "eval/final_" } else { "eval/" };
        want.push((e.timestep, format!("{prefix}mean_env_return"), e.mean_env_return as f32));
        want.push((e.timestep, format!("{prefix}success_rate"), e.success_rate as f32));
    }
    want.sort_by_key(|(step, _, _)| *step);
    assert_eq!(got, want);
    assert!(got.windows(2).all(|w| w[0].0 <= w[1].0), "steps never go back");
    // The warm-up episode has no losses; the trained ones have all five.
    let at = |step: u64| got.iter().filter(|(s, t, _)| *s == step && t.starts_with("train/")).count();
    assert_eq!((at(log.train[0].timestep), at(log.train[1].timestep)), (0, 5));
    assert_eq!(events(&log), file, "the same log gives the same bytes");
}
