//! The synthetic generator: naming, layout, marker structure, determinism, physiology.

use eeg::synthetic::{SyntheticParams, generate_subject, subject_ids, write_subject};
use eeg::{ChannelKind, normalize_label, read_recording};
use std::collections::BTreeMap;

fn small() -> SyntheticParams {
    SyntheticParams { trials_per_subject: 100, n_subjects: 3, ..SyntheticParams::default() }
}

fn counts(rec: &eeg::Recording) -> BTreeMap<String, usize> {
    let mut m = BTreeMap::new();
    for e in &rec.events {
        *m.entry(normalize_label(&e.label)).or_insert(0) += 1;
    }
    m
}

#[test]
fn subject_ids_follow_the_dataset_naming() {
    let all = subject_ids(&SyntheticParams::default());
    assert_eq!(all.len(), 12);
    assert_eq!(all.first().map(String::as_str), Some("s02"));
    assert_eq!(all.last().map(String::as_str), Some("s13"));
    assert_eq!(subject_ids(&small()), vec!["s02", "s03", "s04"]);
}

#[test]
fn params_have_serde_defaults_and_reject_unknown_fields() {
    let p: SyntheticParams = serde_json::from_str("{}").unwrap();
    assert_eq!(p, SyntheticParams::default());
    let p: SyntheticParams = serde_json::from_str(r#"{"seed": 7, "n_subjects": 2}"#).unwrap();
    assert_eq!((p.seed, p.n_subjects, p.trials_per_subject, p.sfreq), (7, 2, 500, 256.0));
    assert!(serde_json::from_str::<SyntheticParams>(r#"{"n_subject": 2}"#).is_err());
    let too_many = SyntheticParams { n_subjects: 13, ..SyntheticParams::default() };
    assert!(generate_subject(&too_many, "s02").is_err());
    assert!(generate_subject(&small(), "s99").is_err());
}

#[test]
fn layout_and_markers_match_the_real_dataset() {
    let rec = generate_subject(&SyntheticParams::default(), "s05").unwrap();
    assert_eq!(rec.sfreq, 256.0);
    assert_eq!(rec.channels.len(), 30);
    let eeg: Vec<&str> = rec.channels.iter().filter(|c| c.kind == ChannelKind::Eeg).map(|c| c.name.as_str()).collect();
    assert_eq!(eeg.len(), 27);
    assert_eq!((eeg[0], eeg[26]), ("Fp1", "Pz"));
    let eog: Vec<&str> = rec.channels.iter().filter(|c| c.kind == ChannelKind::Eog).map(|c| c.name.as_str()).collect();
    assert_eq!(eog, vec!["EOG1", "EOG2", "EOG3"]);
    let minutes = rec.n_samples() as f64 / rec.sfreq / 60.0;
    assert!((24.0..27.0).contains(&minutes), "{minutes} min");
    let c = counts(&rec);
    // 10 blocks, half at p = 0.2 (10 errors of 50), half at p = 0.5 (25 errors).
    assert_eq!(c.get("S6"), Some(&175));
    assert_eq!(c.get("S4"), Some(&325));
    for m in ["S7", "S8", "S9"] {
        assert_eq!(c.get(m), Some(&500), "{m}");
    }
    let stim: usize = ["S1", "S2", "S3"].iter().map(|m| c.get(*m).copied().unwrap_or(0)).sum();
    let press: usize = ["R1", "R2", "R3"].iter().map(|m| c.get(*m).copied().unwrap_or(0)).sum();
    let fb: usize = ["FB1", "FB2", "FB3"].iter().map(|m| c.get(*m).copied().unwrap_or(0)).sum();
    assert_eq!((stim, press, fb), (500, 500, 500));
    // Every feedback marker shares its sample with a feedback-direction marker.
    for e in rec.events.iter().filter(|e| matches!(normalize_label(&e.label).as_str(), "S4" | "S6")) {
        assert!(rec.events.iter().any(|f| f.sample == e.sample && normalize_label(&f.label).starts_with("FB")));
    }
    // Events are sorted.
    assert!(rec.events.windows(2).all(|w| w[0].sample <= w[1].sample));
}

#[test]
fn files_round_trip_and_are_byte_identical_for_the_same_seed() {
    let p = small();
    let dir = tempfile::tempdir().unwrap();
    let a = write_subject(&p.for_subject("s03").unwrap(), &dir.path().join("a")).unwrap();
    let b = write_subject(&p.for_subject("s03").unwrap(), &dir.path().join("b")).unwrap();
    assert_eq!(a[0].file_name().unwrap(), "s03_robot.set");
    assert_eq!(a[1].file_name().unwrap(), "s03_robot.fdt");
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(std::fs::read(x).unwrap(), std::fs::read(y).unwrap(), "{}", x.display());
    }
    let other = SyntheticParams { seed: 1, ..p.clone() };
    let c = write_subject(&other.for_subject("s03").unwrap(), &dir.path().join("c")).unwrap();
    assert_ne!(std::fs::read(&a[1]).unwrap(), std::fs::read(&c[1]).unwrap());
    let generated = generate_subject(&p, "s03").unwrap();
    let read = read_recording(&a[0]).unwrap();
    assert_eq!(read, generated);
    // The .fdt is float32 column-major: channel 1 of sample 0 is the second value.
    let fdt = std::fs::read(&a[1]).unwrap();
    let v = f32::from_le_bytes([fdt[4], fdt[5], fdt[6], fdt[7]]);
    assert_eq!(v, generated.data[1][0]);
}

/// Average error-minus-correct at `channel`, at `ms` after feedback, over all trials.
fn difference_at(rec: &eeg::Recording, channel: &str, ms: f64) -> f64 {
    let c = rec.channels.iter().position(|ch| ch.name == channel).unwrap();
    let off = (ms / 1000.0 * rec.sfreq).round() as usize;
    let (mut e, mut ne, mut k, mut nk) = (0.0, 0.0, 0.0, 0.0);
    for ev in &rec.events {
        // Mean over +-8 ms (averages out 50 Hz line noise) minus the mean of the 100 ms before
        // the marker (removes the slow background's offset).
        let x = &rec.data[c];
        let v: f64 = (0..5).map(|d| x[ev.sample + off + d - 2] as f64).sum::<f64>() / 5.0;
        let base: f64 = (1..=26).map(|d| x[ev.sample - d] as f64).sum::<f64>() / 26.0;
        let v = v - base;
        match normalize_label(&ev.label).as_str() {
            "S6" => {
                e += v;
                ne += 1.0
            }
            "S4" => {
                k += v;
                nk += 1.0
            }
            _ => {}
        }
    }
    e / ne - k / nk
}

#[test]
fn error_trials_carry_a_frontocentral_errp() {
    // s02 (no latency shift) at unit gain with the background, alpha and blinks switched off
    // and no latency jitter, so the class average shows the model's components: N250 about
    // -7 and P320 about +10 uV at Cz (amplitude jitter averages out).
    let mut p = SyntheticParams::default();
    let s = &mut p.subjects[0];
    (s.background_uv, s.alpha_uv, s.blink_uv) = (0.0, 0.0, 0.0);
    s.errp_gain = 1.0;
    s.latency_jitter = 0.0;
    let rec = generate_subject(&p, "s02").unwrap();
    let p320 = difference_at(&rec, "Cz", 320.0);
    let n250 = difference_at(&rec, "Cz", 250.0);
    assert!((8.0..14.0).contains(&p320), "P320 at Cz {p320}");
    assert!(n250 < -4.0, "N250 at Cz {n250}");
    // Spatial falloff from FCz: small at occipital sites.
    let o1 = difference_at(&rec, "O1", 320.0);
    assert!(o1.abs() < p320 / 5.0, "O1 {o1} vs Cz {p320}");
    // Latency jitter smears the average: the same subject with its jitter has a lower peak.
    p.subjects[0].latency_jitter = SyntheticParams::default().subjects[0].latency_jitter;
    let jittered = generate_subject(&p, "s02").unwrap();
    let p320_j = difference_at(&jittered, "Cz", 320.0);
    assert!(p320_j < p320, "jittered {p320_j} vs {p320}");
}

fn correlation(a: &[f32], b: &[f32]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().map(|&x| x as f64).sum::<f64>() / n, b.iter().map(|&x| x as f64).sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (&x, &y) in a.iter().zip(b) {
        let (dx, dy) = (x as f64 - ma, y as f64 - mb);
        sab += dx * dy;
        saa += dx * dx;
        sbb += dy * dy;
    }
    sab / (saa * sbb).sqrt()
}

#[test]
fn blinks_show_on_eog_and_frontal_channels_only() {
    let rec = generate_subject(&small(), "s02").unwrap();
    let ch = |name: &str| &rec.data[rec.channels.iter().position(|c| c.name == name).unwrap()];
    let fp1 = correlation(ch("EOG1"), ch("Fp1"));
    let o1 = correlation(ch("EOG1"), ch("O1"));
    assert!(fp1 > 0.5, "EOG1-Fp1 correlation {fp1}");
    assert!(o1.abs() < 0.3, "EOG1-O1 correlation {o1}");
}

#[test]
fn a_subject_depends_on_its_own_row_only() {
    let p = small();
    let mut other = p.clone();
    other.subjects[2].errp_gain *= 2.0; // s04's row
    assert_eq!(p.for_subject("s03").unwrap(), other.for_subject("s03").unwrap());
    assert_ne!(p.for_subject("s04").unwrap(), other.for_subject("s04").unwrap());
    let s03 = p.for_subject("s03").unwrap();
    assert_eq!((s03.index, s03.settings.subjects.len(), s03.id()), (1, 1, "s03"));
    assert!(p.for_subject("s99").is_err());
}
