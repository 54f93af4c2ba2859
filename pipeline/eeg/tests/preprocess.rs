//! Preprocessing: sample arithmetic, reference, baseline, parameters, the Parquet table.

use arrow::datatypes::{DataType, Field, Schema};
use eeg::preprocess::{
    Baseline, Epochs, PreprocessParams, epochs_from_recording, read_epochs_parquet, write_epochs_parquet,
};
use eeg::schema::epochs_schema;
use eeg::{Channel, ChannelKind, Event, Recording};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use std::sync::Arc;

/// 3 EEG channels + 1 EOG at 100 Hz, 1000 samples; channel c at sample t holds 1000 c + t.
fn ramp_recording() -> Recording {
    let kinds = [ChannelKind::Eeg, ChannelKind::Eeg, ChannelKind::Eog, ChannelKind::Eeg];
    let channels = kinds
        .iter()
        .enumerate()
        .map(|(i, &kind)| Channel { name: format!("ch{i}"), kind, unit: "uV".into() })
        .collect();
    let data = (0..4).map(|c| (0..1000).map(|t| (1000 * c + t) as f32).collect()).collect();
    let events = vec![
        Event { sample: 5, label: "S  4".into() }, // too early for tmin = -0.1: dropped
        Event { sample: 100, label: "S  4".into() },
        Event { sample: 200, label: "S 6".into() },
        Event { sample: 300, label: "S  7".into() }, // not a feedback marker
        Event { sample: 995, label: "S6".into() },   // runs past the end: dropped
    ];
    Recording { channels, sfreq: 100.0, data, events }
}

fn raw_params() -> PreprocessParams {
    PreprocessParams {
        l_freq: None,
        h_freq: None,
        resample: None,
        reference: "none".into(),
        tmin: -0.1,
        tmax: 0.2,
        ..Default::default()
    }
}

#[test]
fn epochs_follow_mne_sample_arithmetic() {
    let e = epochs_from_recording(&ramp_recording(), "sX", &raw_params()).unwrap();
    // round(-0.1 * 100) .. round(0.2 * 100) inclusive = 31 samples.
    assert_eq!(e.n_times, 31);
    assert_eq!(e.tmin, -0.1);
    assert_eq!(e.channels, vec!["ch0", "ch1", "ch3"], "EOG is dropped");
    assert_eq!(e.labels, vec![0, 1]);
    // Trial numbers count every feedback marker, so the dropped first one leaves a gap.
    assert_eq!(e.trial, vec![1, 2]);
    assert_eq!(e.event_sample, vec![100, 200]);
    assert_eq!(e.trace(0, 0)[0], 90.0);
    assert_eq!(e.trace(0, 0)[30], 120.0);
    assert_eq!(e.trace(1, 2)[0], 3190.0);
}

#[test]
fn average_reference_uses_eeg_channels_only() {
    let p = PreprocessParams { reference: "average".into(), ..raw_params() };
    let e = epochs_from_recording(&ramp_recording(), "sX", &p).unwrap();
    // Mean of channels 0, 1, 3 at sample t is (0 + 1000 + 3000) / 3 + t.
    let mean = 4000.0 / 3.0;
    assert!((e.trace(0, 0)[0] as f64 - (0.0 - mean)).abs() < 1e-3);
    assert!((e.trace(0, 2)[0] as f64 - (3000.0 - mean)).abs() < 1e-3);
    for t in 0..e.n_times {
        let s: f64 = (0..3).map(|c| e.trace(1, c)[t] as f64).sum();
        assert!(s.abs() < 1e-3);
    }
    let bad = PreprocessParams { reference: "Cz".into(), ..raw_params() };
    assert!(epochs_from_recording(&ramp_recording(), "sX", &bad).is_err());
}

#[test]
fn baseline_none_to_zero_removes_the_prestimulus_mean() {
    let p = PreprocessParams { baseline: Some(Baseline { start: None, end: Some(0.0) }), ..raw_params() };
    let e = epochs_from_recording(&ramp_recording(), "sX", &p).unwrap();
    // Ramp 90..=100 before and at t = 0: mean 95, so the first sample becomes -5.
    assert_eq!(e.trace(0, 0)[0], -5.0);
    assert_eq!(e.trace(0, 0)[10], 5.0);
}

#[test]
fn defaults_give_27_by_128_epochs_at_128_hz() {
    let p = PreprocessParams::default();
    assert_eq!((p.l_freq, p.h_freq, p.resample), (Some(1.0), Some(20.0), Some(128.0)));
    assert_eq!(((p.tmax - p.tmin) * 128.0).round() as usize + 1, 128);
    let js: PreprocessParams = serde_json::from_str("{}").unwrap();
    assert_eq!(js, p);
    assert!(serde_json::from_str::<PreprocessParams>(r#"{"lfreq": 1}"#).is_err());
    let params = eeg::synthetic::SyntheticParams { trials_per_subject: 50, ..Default::default() };
    let rec = eeg::synthetic::generate_subject(&params, "s04").unwrap();
    let e = epochs_from_recording(&rec, "s04", &p).unwrap();
    assert_eq!((e.n_epochs(), e.channels.len(), e.n_times, e.sfreq), (50, 27, 128, 128.0));
    // One block of 50 trials at error probability 0.2 (10 errors) or 0.5 (25 errors).
    let errors = e.labels.iter().filter(|&&l| l == 1).count();
    assert!(errors == 10 || errors == 25, "{errors} errors");
}

fn sample_epochs() -> Epochs {
    let params = eeg::synthetic::SyntheticParams { trials_per_subject: 20, block_size: 10, ..Default::default() };
    let rec = eeg::synthetic::generate_subject(&params, "s02").unwrap();
    epochs_from_recording(&rec, "s02", &PreprocessParams::default()).unwrap()
}

#[test]
fn parquet_round_trips_with_the_schema_of_the_json_file() {
    let e = sample_epochs();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("epochs.parquet");
    write_epochs_parquet(&e, &path).unwrap();
    assert_eq!(read_epochs_parquet(&path).unwrap(), e);
    let file = std::fs::File::open(&path).unwrap();
    let written = ParquetRecordBatchReaderBuilder::try_new(file).unwrap().schema().clone();
    let spec = epochs_schema().unwrap();
    let want: Schema = spec.to_arrow_with(|k| written.metadata().get(k).cloned()).unwrap();
    assert_eq!(written.fields(), want.fields(), "fields differ from schemas/epochs.arrow.json");
    // The issue's layout: the marker column is event_sample, data one fixed-size list of
    // n_channels * n_times = 27 * 128 Float32 per row, channel-major.
    let item = Arc::new(Field::new("item", DataType::Float32, false));
    assert_eq!(written.field_with_name("data").unwrap().data_type(), &DataType::FixedSizeList(item, 27 * 128));
    assert_eq!(written.field_with_name("event_sample").unwrap().data_type(), &DataType::Int64);
    let mut keys: Vec<&String> = written.metadata().keys().collect();
    keys.sort();
    let want_keys: Vec<&String> = spec.metadata.keys().collect();
    assert_eq!(keys, want_keys);
    assert_eq!(written.metadata()["eeg.n_times"], "128");
    assert_eq!(spec.table, "epochs");
}

#[test]
fn writing_is_deterministic() {
    let e = sample_epochs();
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a.parquet"), dir.path().join("b.parquet"));
    write_epochs_parquet(&e, &a).unwrap();
    write_epochs_parquet(&e, &b).unwrap();
    assert_eq!(std::fs::read(a).unwrap(), std::fs::read(b).unwrap());
}

#[test]
fn results_are_bit_identical_for_any_thread_count() {
    let params = eeg::synthetic::SyntheticParams { trials_per_subject: 20, block_size: 10, ..Default::default() };
    let rec = eeg::synthetic::generate_subject(&params, "s05").unwrap();
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| epochs_from_recording(&rec, "s05", &PreprocessParams::default()).unwrap())
    };
    let one = run(1);
    let bits = |e: &Epochs| e.data.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
    for threads in [2, 3, 8] {
        let e = run(threads);
        assert_eq!(bits(&e), bits(&one), "{threads} threads");
        assert_eq!(e, one);
    }
}
