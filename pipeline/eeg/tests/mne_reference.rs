//! Our preprocessing against MNE-Python 1.13 on the same file (fixtures made by
//! `datasets/fixtures/eeg/make_mne_fixture.py`, which also proves MNE's `read_raw_eeglab`
//! opens the `.set`/`.fdt` our writer produces).

use eeg::preprocess::{PreprocessParams, eeg_continuous, epochs_from_recording};
use std::path::{Path, PathBuf};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../datasets/fixtures/eeg").join(name)
}

fn reference() -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(fixture("mne_reference.json")).unwrap()).unwrap()
}

fn f64s(name: &str) -> Vec<f64> {
    std::fs::read(fixture(name)).unwrap().chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect()
}

fn f32s(name: &str) -> Vec<f64> {
    std::fs::read(fixture(name))
        .unwrap()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()) as f64)
        .collect()
}

fn shape(v: &serde_json::Value, key: &str) -> Vec<usize> {
    v[key].as_array().unwrap().iter().map(|x| x.as_u64().unwrap() as usize).collect()
}

fn max_abs_diff(a: impl Iterator<Item = f64>, b: &[f64]) -> f64 {
    a.zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

fn recording() -> eeg::Recording {
    eeg::read_recording(&fixture("tiny_robot.set")).unwrap()
}

#[test]
fn fir_bandpass_matches_mne_filter() {
    let r = reference();
    let rec = recording();
    let p = PreprocessParams { resample: None, ..PreprocessParams::default() };
    let (names, sfreq, data) = eeg_continuous(&rec, &p).unwrap();
    assert_eq!(sfreq, 256.0);
    let want = f64s("mne_filtered.f64");
    let sh = shape(&r, "filtered_shape");
    assert_eq!(want.len(), sh[0] * sh[1]);
    let mut ours = Vec::new();
    for name in r["filtered_channels"].as_array().unwrap() {
        let c = names.iter().position(|n| n == name.as_str().unwrap()).unwrap();
        assert_eq!(data[c].len(), sh[1]);
        ours.extend_from_slice(&data[c]);
    }
    let d = max_abs_diff(ours.into_iter(), &want);
    eprintln!("filter: max |ours - MNE| = {d:.3e} uV over {} samples", want.len());
    assert!(d < 1e-6, "filter differs from MNE by {d} uV");
}

#[test]
fn fft_resampling_matches_mne_resample() {
    let r = reference();
    let rec = recording();
    let (names, sfreq, data) = eeg_continuous(&rec, &PreprocessParams::default()).unwrap();
    assert_eq!(sfreq, 128.0);
    let sh = shape(&r, "resampled_shape");
    assert_eq!((names.len(), data[0].len()), (sh[0], sh[1]));
    let want = f32s("mne_resampled.f32");
    let d = max_abs_diff(data.iter().flatten().copied(), &want);
    let num: f64 = data.iter().flatten().zip(&want).map(|(x, y)| (x - y).powi(2)).sum();
    let den: f64 = want.iter().map(|y| y * y).sum();
    eprintln!(
        "filter+resample: max |ours - MNE| = {d:.3e} uV, relative RMS {:.2e} (reference stored as float32)",
        (num / den).sqrt()
    );
    assert!(d < 1e-4, "resampled data differ from MNE by {d} uV");
}

#[test]
fn epochs_match_mne_epochs() {
    let r = reference();
    let rec = recording();
    let e = epochs_from_recording(&rec, "s02", &PreprocessParams::default()).unwrap();
    let sh = shape(&r, "epochs_shape");
    assert_eq!((e.n_epochs(), e.channels.len(), e.n_times), (sh[0], sh[1], sh[2]));
    let names: Vec<String> =
        r["channels"].as_array().unwrap().iter().map(|x| x.as_str().unwrap().to_string()).collect();
    assert_eq!(e.channels, names);
    let samples: Vec<i64> = r["epoch_samples"].as_array().unwrap().iter().map(|x| x.as_i64().unwrap()).collect();
    assert_eq!(e.event_sample, samples);
    let labels: Vec<u8> = r["epoch_labels"].as_array().unwrap().iter().map(|x| x.as_u64().unwrap() as u8).collect();
    assert_eq!(e.labels, labels);
    let want = f64s("mne_epochs.f64");
    let d = max_abs_diff(e.data.iter().map(|&x| x as f64), &want);
    let num: f64 = e.data.iter().zip(&want).map(|(&x, y)| (x as f64 - y).powi(2)).sum();
    let den: f64 = want.iter().map(|y| y * y).sum();
    let rel = (num / den).sqrt();
    eprintln!(
        "epochs (filter, resample, average reference, epoching): max |ours - MNE| = {d:.3e} uV, relative RMS {rel:.2e}"
    );
    assert!(rel < 1e-5, "epochs differ from MNE by relative RMS {rel}");
    assert!(d < 1e-4, "epochs differ from MNE by {d} uV");
}
