//! The smoke profile through a real Slurm (a one-node cluster on localhost, started by
//! `.ci/slurm-up.sh`): the orchestrator is killed midway and restarted, and the store must end
//! with the same keys and bytes as a local run, with no instance submitted twice.
//!
//! Without Slurm this test skips, saying how to run it; in CI (`CI` set) it fails instead.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_make-paper");

fn slurm_available() -> bool {
    Command::new("sinfo").arg("-h").output().map(|o| o.status.success() && !o.stdout.is_empty()).unwrap_or(false)
}

/// True when a cluster answers. Without one, fails in CI and otherwise says how to get one.
fn have_slurm() -> bool {
    if slurm_available() {
        return true;
    }
    assert!(std::env::var_os("CI").is_none(), "Slurm is absent in CI: .ci/run must install and start it (.ci/slurm-up.sh)");
    eprintln!("skipped: no Slurm cluster. Start one with `sudo .ci/slurm-up.sh` (Debian: apt-get install slurmctld slurmd slurm-client munge), then rerun this test.");
    false
}

/// key -> outputs (path, blake3) of every committed instance.
fn contents(store: &Path) -> BTreeMap<String, Vec<(String, String)>> {
    let mut out = BTreeMap::new();
    for entry in std::fs::read_dir(store.join("objects")).unwrap().flatten() {
        let manifest: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(entry.path().join("manifest.json")).unwrap()).unwrap();
        let outputs = manifest["outputs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|o| (o["path"].as_str().unwrap().to_string(), o["blake3"].as_str().unwrap().to_string()))
            .collect();
        out.insert(entry.file_name().to_string_lossy().to_string(), outputs);
    }
    out
}

fn reproduce(store: &Path, extra: &[&str]) -> Command {
    let mut cmd = Command::new(BIN);
    cmd.args(["reproduce", "--profile", "smoke", "--quiet", "--store"]).arg(store).args(extra);
    // The report goes beside the store, not into the source tree.
    cmd.arg("--reports").arg(store.with_extension("reports"));
    cmd
}

#[test]
fn smoke_through_slurm_survives_a_killed_orchestrator() {
    if !have_slurm() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let local = dir.path().join("local");
    let cluster = dir.path().join("cluster");
    assert!(reproduce(&local, &[]).status().unwrap().success());

    let slurm_args = ["--executor", "slurm", "--poll-interval", "1"];
    let mut first = reproduce(&cluster, &slurm_args).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    let state = cluster.join("slurm/state.json");
    let deadline = Instant::now() + Duration::from_secs(60);
    while !state.exists() {
        assert!(Instant::now() < deadline, "the orchestrator submitted nothing within 60 s");
        std::thread::sleep(Duration::from_millis(50));
    }
    first.kill().unwrap();
    first.wait().unwrap();

    let resumed = reproduce(&cluster, &slurm_args).output().unwrap();
    assert!(resumed.status.success(), "{}", String::from_utf8_lossy(&resumed.stderr));

    assert_eq!(contents(&cluster), contents(&local), "Slurm and local runs must produce the same keys and bytes");
    let state: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&state).unwrap()).unwrap();
    let mut submitted = Vec::new();
    for job in state["jobs"].as_array().unwrap() {
        submitted.extend(job["keys"].as_array().unwrap().iter().map(|k| k.as_str().unwrap().to_string()));
    }
    let unique: BTreeSet<&String> = submitted.iter().collect();
    assert_eq!(unique.len(), submitted.len(), "an instance was submitted twice: {submitted:?}");
    assert_eq!(unique.len(), 24);
}

#[test]
fn dry_run_prints_arrays_with_afterok_dependencies() {
    let dir = tempfile::tempdir().unwrap();
    let out = reproduce(&dir.path().join("store"), &["--executor", "slurm", "--dry-run", "--partition", "gpu", "--time", "1:00:00", "--max-parallel", "4"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text.matches("#!/bin/bash").count(), 6, "{text}");
    assert!(text.contains("#SBATCH --dependency=afterok:<rollout>"), "{text}");
    assert!(text.contains("#SBATCH --array=0-2%4"), "{text}");
    assert!(text.contains("#SBATCH --partition=gpu") && text.contains("#SBATCH --time=1:00:00"), "{text}");
    assert!(text.contains("#SBATCH --dependency=afterok:<dataset>"), "{text}");
    assert!(text.contains("#SBATCH --dependency=afterok:<preprocess>"), "{text}");
    assert!(text.contains("run-instance --profile smoke \"$KEY\""), "{text}");
    assert!(!dir.path().join("store/slurm/state.json").exists(), "a dry run submits nothing");
}

#[test]
fn a_failing_instance_is_retried_then_reported_with_its_job_and_log() {
    if !have_slurm() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    // A "real" dataset directory: one good recording (from the synthetic generator) and one
    // cut short after its MAT header, so the plan accepts it and its preprocessing fails.
    let synthetic = dir.path().join("synthetic");
    assert!(reproduce(&synthetic, &[]).status().unwrap().success());
    let data = dir.path().join("data");
    std::fs::create_dir_all(&data).unwrap();
    for entry in std::fs::read_dir(synthetic.join("objects")).unwrap().flatten() {
        for name in ["s02_robot.set", "s02_robot.fdt"] {
            let file = entry.path().join("out").join(name);
            if file.exists() {
                std::fs::copy(&file, data.join(name)).unwrap();
            }
        }
    }
    let good = std::fs::read(data.join("s02_robot.set")).unwrap();
    std::fs::write(data.join("s03_robot.set"), &good[..300]).unwrap();
    let store = dir.path().join("cluster");
    let out = reproduce(&store, &["--executor", "slurm", "--poll-interval", "1", "--retries", "1", "--dataset", data.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", String::from_utf8_lossy(&out.stderr));
    let stderr = String::from_utf8_lossy(&out.stderr);
    let failed_line = stderr.lines().find(|l| l.contains("FAILED  preprocess[s03]")).unwrap_or_else(|| panic!("{stderr}"));
    assert!(failed_line.contains("Slurm job "), "{failed_line}");
    let log_line = stderr.lines().skip_while(|l| !l.contains("FAILED  preprocess[s03]")).nth(1).unwrap();
    let log = log_line.trim().trim_start_matches("log: ");
    assert!(Path::new(log).exists(), "the reported log {log} exists");
    assert!(stderr.contains("skipped decoder[s02]: its input preprocess[s03] failed"), "{stderr}");
    // Submitted twice (one retry), and the good subject's instances are committed.
    let state: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(store.join("slurm/state.json")).unwrap()).unwrap();
    let preprocess_jobs = state["jobs"].as_array().unwrap().iter().filter(|j| j["stage"] == "preprocess").count();
    assert_eq!(preprocess_jobs, 2, "{state}");
    let status = Command::new(BIN).args(["status", "--profile", "smoke", "--dataset", data.to_str().unwrap(), "--store"]).arg(&store).output().unwrap();
    let status = String::from_utf8_lossy(&status.stdout);
    assert!(status.contains("dataset     2/2") && status.contains("preprocess  1/2"), "{status}");
}
