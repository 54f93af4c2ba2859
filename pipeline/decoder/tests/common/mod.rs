//! Small synthetic epochs: noise plus, on error epochs, an ErrP-like bump over central rows.
#![allow(dead_code)]

use eeg::preprocess::Epochs;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub fn fixture(subject: &str, n: usize, seed: u64, amplitude: f32) -> Epochs {
    fixture_shape(subject, n, seed, amplitude, 27, 128)
}

pub fn fixture_shape(subject: &str, n: usize, seed: u64, amplitude: f32, c: usize, t: usize) -> Epochs {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let labels: Vec<u8> = (0..n).map(|i| (i % 3 == 0) as u8).collect();
    let mut data = Vec::with_capacity(n * c * t);
    for &l in &labels {
        let lat = 40.0 + rng.random_range(-4.0f32..4.0);
        for ch in 0..c {
            let w = if (c / 3..2 * c / 3).contains(&ch) { 1.0 } else { 0.3 };
            for s in 0..t {
                let noise = rng.random_range(-6.0f32..6.0);
                let bump = if l == 1 { amplitude * w * (-((s as f32 - lat) / 6.0).powi(2)).exp() } else { 0.0 };
                data.push(noise + bump);
            }
        }
    }
    Epochs {
        subject: subject.to_string(),
        channels: (0..c).map(|i| format!("E{i}")).collect(),
        sfreq: 128.0,
        tmin: -0.2,
        n_times: t,
        data,
        labels,
        trial: (0..n as u32).map(|i| 2 * i).collect(),
        event_sample: (0..n as i64).map(|i| 100 * i).collect(),
    }
}
