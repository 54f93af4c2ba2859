//! Derives each stage family's code version from its own sources, so that editing the `eeg`
//! crate reruns the EEG stages (and what depends on them) and nothing else.
//!
//! For every family below, `MP_SRC_<FAMILY>` is set to a blake3 over the family's source files
//! (sorted relative paths and contents). Tests, benches and documentation are not hashed: editing
//! them cannot change an artifact.

use std::fs;
use std::path::{Path, PathBuf};

/// (family, paths relative to this crate): the library crate a stage family calls, and the
/// adapter in `src/stages/` that turns it into a stage.
const FAMILIES: &[(&str, &[&str])] = &[
    ("DATASET", &["../eeg/src", "../eeg/Cargo.toml", "../../datasets/synthetic", "src/stages/dataset.rs"]),
    ("PREPROCESS", &["../eeg/src", "../eeg/Cargo.toml", "src/stages/preprocess.rs"]),
    ("DECODER", &["../decoder/src", "../decoder/Cargo.toml", "src/stages/decoder.rs"]),
    ("ROLLOUT", &["../agent/src", "../agent/Cargo.toml", "../robot/src", "../robot/Cargo.toml", ROLLOUT_LOG, SCHEMAS_MCAP, "../../datasets/robot", "src/stages/rollout.rs"]),
    ("METRICS", &["../report/src", "../report/Cargo.toml", ROLLOUT_LOG, "src/stages/metrics.rs"]),
    ("REPORT", &["../report/src", "../report/assets", "../report/Cargo.toml", ROLLOUT_LOG, "src/stages/report.rs"]),
];

/// The log's message types (the rollout writes them, metrics and report read them) and the
/// JSON Schemas embedded in every rollout's MCAP file.
const ROLLOUT_LOG: &str = "../rollout-log/src";
const SCHEMAS_MCAP: &str = "../../schemas/mcap";

/// Dependencies whose versions can change results: recorded in every manifest.
const RECORDED_DEPENDENCIES: &[&str] =
    &["arrow", "blake3", "candle-core", "mcap", "parquet", "polars", "rapier3d", "rand_chacha", "realfft", "rustfft"];

fn main() {
    let here = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));
    emit_dependency_versions(&here.join("../../Cargo.lock"));
    for (family, paths) in FAMILIES {
        let mut files = Vec::new();
        for rel in *paths {
            let path = here.join(rel);
            println!("cargo:rerun-if-changed={}", path.display());
            collect(&path, &mut files);
        }
        files.sort();
        let mut hasher = blake3::Hasher::new();
        for file in &files {
            let rel = file.strip_prefix(&here).unwrap_or(file);
            let bytes = fs::read(file).unwrap_or_default();
            hasher.update(rel.to_string_lossy().as_bytes());
            hasher.update(&(bytes.len() as u64).to_le_bytes());
            hasher.update(&bytes);
        }
        println!("cargo:rustc-env=MP_SRC_{family}={}", hasher.finalize().to_hex());
    }
}

fn collect(path: &Path, out: &mut Vec<PathBuf>) {
    if path.is_dir() {
        let Ok(entries) = fs::read_dir(path) else { return };
        for entry in entries.flatten() {
            collect(&entry.path(), out);
        }
    } else if path.is_file() {
        out.push(path.to_path_buf());
    }
}

/// Reads `name = "..."` / `version = "..."` pairs of the lock file for the recorded crates.
fn emit_dependency_versions(lock: &Path) {
    println!("cargo:rerun-if-changed={}", lock.display());
    let text = fs::read_to_string(lock).unwrap_or_default();
    let mut found = Vec::new();
    let mut name: Option<&str> = None;
    for line in text.lines() {
        if let Some(n) = line.strip_prefix("name = ") {
            name = Some(n.trim_matches('"'));
        } else if let (Some(v), Some(n)) = (line.strip_prefix("version = "), name.take()) {
            if RECORDED_DEPENDENCIES.contains(&n) {
                found.push(format!("{n}={}", v.trim_matches('"')));
            }
        }
    }
    found.sort();
    found.dedup();
    println!("cargo:rustc-env=MP_DEP_VERSIONS={}", found.join(","));
}
