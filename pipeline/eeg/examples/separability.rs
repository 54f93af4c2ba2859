//! Sanity check of the synthetic generator's decodability: generates subjects, writes and reads
//! them back as EEGLAB files, preprocesses them, and scores each epoch by correlating its
//! frontocentral trace (mean of Fz, FC1, FC2, Cz) with the error-minus-correct template of the
//! *other* subjects (leave-one-subject-out, like the decoder). Prints per-subject AUC and
//! balanced accuracy (threshold: the other subjects' median score), and timings.
//!
//! cargo run -p eeg --example separability [n_subjects]

use eeg::preprocess::{Epochs, PreprocessParams, epochs_from_recording};
use eeg::synthetic::{SyntheticParams, subject_ids, write_subject};
use std::time::Instant;

fn frontocentral(e: &Epochs, i: usize) -> Vec<f64> {
    let idx: Vec<usize> =
        ["Fz", "FC1", "FC2", "Cz"].iter().filter_map(|n| e.channels.iter().position(|c| c == n)).collect();
    (0..e.n_times).map(|t| idx.iter().map(|&c| e.trace(i, c)[t] as f64).sum::<f64>() / idx.len() as f64).collect()
}

fn auc(scores: &[f64], labels: &[u8]) -> f64 {
    let (mut pos, mut neg) = (vec![], vec![]);
    for (s, &l) in scores.iter().zip(labels) {
        if l == 1 { pos.push(*s) } else { neg.push(*s) }
    }
    let mut wins = 0.0;
    for p in &pos {
        for n in &neg {
            wins += if p > n {
                1.0
            } else if p == n {
                0.5
            } else {
                0.0
            };
        }
    }
    wins / (pos.len() * neg.len()) as f64
}

fn main() {
    let n: usize = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(12);
    let params = SyntheticParams { n_subjects: n, ..SyntheticParams::default() };
    let dir = tempfile::tempdir().expect("tempdir");
    let pp = PreprocessParams::default();
    let mut all = Vec::new();
    for s in subject_ids(&params) {
        let t0 = Instant::now();
        let files = write_subject(&params.for_subject(&s).expect("subject"), dir.path()).expect("generate");
        let t_gen = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let rec = eeg::read_recording(&files[0]).expect("read");
        let t_read = t1.elapsed().as_secs_f64();
        let t2 = Instant::now();
        let e = epochs_from_recording(&rec, &s, &pp).expect("preprocess");
        let t_pre = t2.elapsed().as_secs_f64();
        println!(
            "{s}: generate+write {t_gen:.2} s, read {t_read:.2} s, preprocess {t_pre:.2} s, {} epochs ({} errors)",
            e.n_epochs(),
            e.labels.iter().filter(|&&l| l == 1).count()
        );
        let traces: Vec<Vec<f64>> = (0..e.n_epochs()).map(|i| frontocentral(&e, i)).collect();
        all.push((s, traces, e.labels.clone()));
    }
    println!("subject  AUC(LOSO template)  balanced-acc");
    let mut bas = vec![];
    for (k, (s, traces, labels)) in all.iter().enumerate() {
        let nt = traces[0].len();
        let (mut err, mut cor, mut ne, mut nc) = (vec![0.0; nt], vec![0.0; nt], 0.0, 0.0);
        for (j, (_, tr, lab)) in all.iter().enumerate() {
            if j == k {
                continue;
            }
            for (x, &l) in tr.iter().zip(lab) {
                let acc = if l == 1 {
                    ne += 1.0;
                    &mut err
                } else {
                    nc += 1.0;
                    &mut cor
                };
                acc.iter_mut().zip(x).for_each(|(a, v)| *a += v);
            }
        }
        let tpl: Vec<f64> = err.iter().zip(&cor).map(|(e, c)| e / ne - c / nc).collect();
        let score = |x: &Vec<f64>| x.iter().zip(&tpl).map(|(a, b)| a * b).sum::<f64>();
        let mut train: Vec<f64> =
            all.iter().enumerate().filter(|(j, _)| *j != k).flat_map(|(_, (_, tr, _))| tr.iter().map(score)).collect();
        train.sort_by(|a, b| a.total_cmp(b));
        // Threshold at the training subjects' quantile matching their error rate.
        let thr = train[(train.len() as f64 * (1.0 - ne / (ne + nc))) as usize];
        let scores: Vec<f64> = traces.iter().map(score).collect();
        let (mut tp, mut tn, mut p, mut q) = (0.0, 0.0, 0.0, 0.0);
        for (s, &l) in scores.iter().zip(labels) {
            if l == 1 {
                p += 1.0;
                if *s > thr {
                    tp += 1.0
                }
            } else {
                q += 1.0;
                if *s <= thr {
                    tn += 1.0
                }
            }
        }
        let ba = 0.5 * (tp / p + tn / q);
        bas.push(ba);
        println!("{s}      {:.3}               {:.3}", auc(&scores, labels), ba);
    }
    println!("mean balanced accuracy {:.3}", bas.iter().sum::<f64>() / bas.len() as f64);
}
