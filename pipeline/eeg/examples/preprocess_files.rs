//! Preprocesses recordings the way `make-paper eeg preprocess` does (read, the default MNE
//! chain, write the epochs table), one after another, and prints the time of every step: the
//! Rust side of `benches/peers/mne_preprocess.py`.
//!
//! cargo run --release -p eeg --example preprocess_files -- [--threads N] [--out DIR] [--repeat R] FILE.set...
//!
//! `--threads` runs everything in a rayon pool of that many threads (default 1); `--out` writes
//! `DIR/<subject>_epochs.parquet` (default: no writing, as the MNE script keeps its epochs in
//! memory). The read throughput counts the bytes of the .set and its .fdt.

use eeg::preprocess::{PreprocessParams, epochs_from_recording};
use std::path::PathBuf;
use std::time::Instant;

fn main() {
    let mut args = std::env::args().skip(1);
    let mut threads = 1usize;
    let mut out: Option<PathBuf> = None;
    let mut repeat = 1usize;
    let mut files = Vec::new();
    while let Some(a) = args.next() {
        match a.as_str() {
            "--threads" => threads = args.next().and_then(|v| v.parse().ok()).expect("--threads N"),
            "--out" => out = args.next().map(PathBuf::from),
            "--repeat" => repeat = args.next().and_then(|v| v.parse().ok()).expect("--repeat R"),
            _ => files.push(PathBuf::from(a)),
        }
    }
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("thread pool");
    pool.install(|| run(&files, threads, out.as_deref(), repeat));
}

fn run(files: &[PathBuf], threads: usize, out: Option<&std::path::Path>, repeat: usize) {
    let p = PreprocessParams::default();
    let (mut t_read, mut t_pre, mut t_write, mut bytes) = (0.0, 0.0, 0.0, 0u64);
    let mut n_epochs = 0usize;
    let start = Instant::now();
    for _ in 0..repeat {
        for f in files {
            let subject =
                f.file_stem().and_then(|s| s.to_str()).unwrap_or("x").split('_').next().unwrap_or("x").to_string();
            bytes += std::fs::metadata(f).map(|m| m.len()).unwrap_or(0);
            bytes += std::fs::metadata(f.with_extension("fdt")).map(|m| m.len()).unwrap_or(0);
            let t0 = Instant::now();
            let rec = eeg::read_recording(f).expect("read");
            let t1 = Instant::now();
            let e = epochs_from_recording(&rec, &subject, &p).expect("preprocess");
            let t2 = Instant::now();
            if let Some(dir) = out {
                eeg::preprocess::write_epochs_parquet(&e, &dir.join(format!("{subject}_epochs.parquet")))
                    .expect("write");
            }
            let t3 = Instant::now();
            n_epochs += e.n_epochs();
            t_read += (t1 - t0).as_secs_f64();
            t_pre += (t2 - t1).as_secs_f64();
            t_write += (t3 - t2).as_secs_f64();
        }
    }
    let total = start.elapsed().as_secs_f64();
    let n = (files.len() * repeat).max(1) as f64;
    println!(
        "{} recordings, {n_epochs} epochs, threads {threads}: total {total:.3} s ({:.3} s per recording); read {t_read:.3} s ({:.0} MB/s), preprocess {t_pre:.3} s, write {t_write:.3} s",
        files.len() * repeat,
        total / n,
        bytes as f64 / 1e6 / t_read.max(1e-9),
    );
}
