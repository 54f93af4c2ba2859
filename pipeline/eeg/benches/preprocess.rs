//! Preprocessing at the dataset's scale: 12 subjects x 25 min x 30 channels at 256 Hz, 500
//! epochs each (MNE-Python 1.13 takes 8.3 s for this on the reference machine, 0.69 s per
//! subject). Recordings are generated once, outside the timed loop.
//!
//! cargo bench -p eeg --bench preprocess            (release profile)
//! cargo bench -p eeg --bench preprocess --profile dev   (reuses the test build)

use criterion::{Criterion, criterion_group, criterion_main};
use eeg::preprocess::{PreprocessParams, epochs_from_recording};
use eeg::synthetic::{SyntheticParams, generate_subject, subject_ids};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let params = SyntheticParams::default();
    let recordings: Vec<(String, eeg::Recording)> = subject_ids(&params)
        .into_iter()
        .map(|s| {
            let r = generate_subject(&params, &s).expect("generate");
            (s, r)
        })
        .collect();
    let pp = PreprocessParams::default();
    let mut g = c.benchmark_group("preprocess");
    g.sample_size(10);
    g.bench_function("one_subject_25min_30ch", |b| {
        b.iter(|| epochs_from_recording(black_box(&recordings[0].1), "s02", &pp).expect("epochs"))
    });
    g.bench_function("12_subjects_25min_30ch", |b| {
        b.iter(|| {
            for (s, r) in &recordings {
                black_box(epochs_from_recording(r, s, &pp).expect("epochs"));
            }
        })
    });
    g.finish();
    let mut g = c.benchmark_group("synthetic");
    g.sample_size(10);
    g.bench_function("generate_one_subject", |b| b.iter(|| generate_subject(&params, "s02").expect("generate")));
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
