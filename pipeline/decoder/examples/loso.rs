//! Runs LOSO folds on a folder of epochs tables and prints per-fold metrics and timings.
//!
//! `cargo run --release -p decoder --example loso -- DIR [HELDOUT|all] [MAX_EPOCHS] [THREADS] [OUT]`

use decoder::{DecoderParams, train_fold};
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let dir = PathBuf::from(args.get(1).ok_or("usage: loso DIR [HELDOUT|all] [MAX_EPOCHS] [THREADS] [OUT]")?);
    let which = args.get(2).cloned().unwrap_or_else(|| "all".into());
    let mut p = DecoderParams::default();
    if let Some(m) = args.get(3) {
        p.max_epochs = m.parse()?;
    }
    if let Some(t) = args.get(4) {
        p.threads = t.parse()?;
    }
    let out = args.get(5).map(PathBuf::from);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)?.filter_map(|e| e.ok().map(|e| e.path())).collect();
    files.sort();
    let mut all: Vec<eeg::preprocess::Epochs> =
        files.iter().map(|f| eeg::preprocess::read_epochs_parquet(f)).collect::<Result<_, _>>()?;
    all.sort_by(|a, b| a.subject.cmp(&b.subject));
    println!(
        "subjects: {}",
        all.iter().map(|e| format!("{} ({})", e.subject, e.labels.len())).collect::<Vec<_>>().join(", ")
    );
    println!("| subject | balanced acc | AUC | TPR | TNR | best epoch | epochs | s/epoch |");
    println!("|---|---|---|---|---|---|---|---|");
    let mut baccs = Vec::new();
    for i in 0..all.len() {
        if which != "all" && all[i].subject != which {
            continue;
        }
        let train: Vec<_> = all.iter().enumerate().filter(|(j, _)| *j != i).map(|(_, e)| e.clone()).collect();
        let mut prog = |e: usize, m: usize| eprint!("\r{} epoch {e}/{m}   ", all[i].subject);
        let o = train_fold(&train, &all[i], &p, &mut prog)?;
        eprintln!();
        eprintln!("{} seconds per training epoch: {:.3?}", all[i].subject, o.epoch_seconds);
        let m = o.metrics();
        let spe = o.epoch_seconds.iter().sum::<f64>() / o.epoch_seconds.len() as f64;
        let f = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.3}"));
        println!(
            "| {} | {} | {} | {} | {} | {} | {} | {:.2} |",
            m.subject,
            f(m.balanced_accuracy),
            f(m.auc),
            f(m.tpr),
            f(m.tnr),
            m.best_epoch,
            m.epochs_trained,
            spe
        );
        baccs.push((m.balanced_accuracy.unwrap_or(f64::NAN), m.auc.unwrap_or(f64::NAN)));
        if let Some(out) = &out {
            o.write(&out.join(&m.subject))?;
        }
    }
    let n = baccs.len() as f64;
    println!(
        "mean balanced accuracy {:.3}, mean AUC {:.3} over {} folds",
        baccs.iter().map(|b| b.0).sum::<f64>() / n,
        baccs.iter().map(|b| b.1).sum::<f64>() / n,
        baccs.len()
    );
    Ok(())
}
