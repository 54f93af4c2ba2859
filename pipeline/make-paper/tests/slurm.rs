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

/// One job array per declared stage.
fn declared_stages() -> usize {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    code_version::declaration::Declaration::read(&root).unwrap().stages.len()
}

fn slurm_available() -> bool {
    Command::new("sinfo").arg("-h").output().map(|o| o.status.success() && !o.stdout.is_empty()).unwrap_or(false)
}

/// True when a cluster answers. Without one, fails in CI and otherwise says how to get one.
fn have_slurm() -> bool {
    if slurm_available() {
        return true;
    }
    assert!(
        std::env::var_os("CI").is_none(),
        "Slurm is absent in CI: .ci/run must install and start it (.ci/slurm-up.sh)"
    );
    eprintln!(
        "skipped: no Slurm cluster. Start one with `sudo .ci/slurm-up.sh` (Debian: apt-get install slurmctld slurmd slurm-client munge), then rerun this test."
    );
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
    assert_eq!(unique.len(), contents(&local).len(), "every instance of the local run was submitted once");
}

#[test]
fn dry_run_prints_arrays_with_afterok_dependencies() {
    let dir = tempfile::tempdir().unwrap();
    let out = reproduce(
        &dir.path().join("store"),
        &["--executor", "slurm", "--dry-run", "--partition", "gpu", "--time", "1:00:00", "--max-parallel", "4"],
    )
    .output()
    .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text.matches("#!/bin/bash").count(), declared_stages(), "{text}");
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
    let out = reproduce(
        &store,
        &["--executor", "slurm", "--poll-interval", "1", "--retries", "1", "--dataset", data.to_str().unwrap()],
    )
    .output()
    .unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", String::from_utf8_lossy(&out.stderr));
    let stderr = String::from_utf8_lossy(&out.stderr);
    let failed_line =
        stderr.lines().find(|l| l.contains("FAILED  preprocess[s03]")).unwrap_or_else(|| panic!("{stderr}"));
    assert!(failed_line.contains("Slurm job "), "{failed_line}");
    let log_line = stderr.lines().skip_while(|l| !l.contains("FAILED  preprocess[s03]")).nth(1).unwrap();
    let log = log_line.trim().trim_start_matches("log: ");
    assert!(Path::new(log).exists(), "the reported log {log} exists");
    assert!(stderr.contains("skipped decoder[s02]: its input preprocess[s03] failed"), "{stderr}");
    // Submitted twice (one retry), and the good subject's instances are committed.
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(store.join("slurm/state.json")).unwrap()).unwrap();
    let preprocess_jobs = state["jobs"].as_array().unwrap().iter().filter(|j| j["stage"] == "preprocess").count();
    assert_eq!(preprocess_jobs, 2, "{state}");
    let status = Command::new(BIN)
        .args(["status", "--profile", "smoke", "--dataset", data.to_str().unwrap(), "--store"])
        .arg(&store)
        .output()
        .unwrap();
    let status = String::from_utf8_lossy(&status.stdout);
    assert!(status.contains("dataset     2/2") && status.contains("preprocess  1/2"), "{status}");
}

/// The arguments sbatch reads from one `#SBATCH` line, as its `_get_argument` splits them:
/// whitespace separates, single or double quotes group, a backslash escapes the next
/// character, an unquoted `#` ends the line.
fn sbatch_arguments(line: &str) -> Vec<String> {
    let mut args = Vec::new();
    let mut chars = line.trim_start_matches("#SBATCH").chars().peekable();
    loop {
        while chars.peek().is_some_and(|c| c.is_whitespace()) {
            chars.next();
        }
        if chars.peek().is_none() {
            return args;
        }
        let (mut arg, mut quote, mut escaped) = (String::new(), None, false);
        while let Some(&c) = chars.peek() {
            if quote.is_none() && c.is_whitespace() {
                break;
            }
            chars.next();
            match (escaped, c, quote) {
                (true, _, _) => {
                    escaped = false;
                    arg.push(c);
                }
                (false, '\\', _) => escaped = true,
                (false, _, Some(q)) if c == q => quote = None,
                (false, _, Some(_)) => arg.push(c),
                (false, '"' | '\'', None) => quote = Some(c),
                (false, '#', None) => {
                    args.push(arg);
                    return args;
                }
                _ => arg.push(c),
            }
        }
        args.push(arg);
    }
}

/// `reproduce --executor slurm --dry-run` of the smoke profile on a fresh store at `store`.
fn dry_run(cwd: &Path, store: &Path, extra: &[&str]) -> std::process::Output {
    Command::new(BIN)
        .args(["reproduce", "--profile", "smoke", "--quiet", "--executor", "slurm", "--dry-run", "--store"])
        .arg(store)
        .args(extra)
        .current_dir(cwd)
        .output()
        .unwrap()
}

const HOSTILE: [&str; 5] =
    ["$(touch pwned)", "cpu' --wrap='touch pwned", "a \"b\" c", "with space", "x # --wrap=touch pwned"];

#[test]
fn a_control_character_in_any_slurm_option_or_the_store_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    for option in ["--partition", "--time", "--mem", "--account"] {
        for bad in ["cpu\n#SBATCH --wrap=touch pwned", "cpu\r", "a\tb"] {
            let out = dry_run(dir.path(), &dir.path().join("store"), &[option, bad]);
            assert_eq!(out.status.code(), Some(2), "{option} {bad:?}");
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(err.contains(option) && err.contains("control character"), "{option}: {err}");
            assert!(out.stdout.is_empty(), "a script was printed for {option} {bad:?}");
        }
    }
    let out = dry_run(dir.path(), &dir.path().join("new\nline"), &[]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--store") && err.contains("control character"), "{err}");
    assert!(!dir.path().join("pwned").exists());
}

#[test]
fn quotes_spaces_and_substitutions_stay_inside_their_one_sbatch_option() {
    let dir = tempfile::tempdir().unwrap();
    for hostile in HOSTILE {
        // The store path carries it too: it is in every --output line and in the command.
        let store = dir.path().join(format!("store {}", hostile.replace('/', "_")));
        let args: Vec<&str> =
            ["--partition", "--time", "--mem", "--account"].iter().flat_map(|o| [*o, hostile]).collect();
        let out = dry_run(dir.path(), &store, &args);
        assert!(out.status.success(), "{hostile}: {}", String::from_utf8_lossy(&out.stderr));
        let text = String::from_utf8(out.stdout).unwrap();
        let scripts: Vec<&str> = text.split("# ---- array for stage ").skip(1).collect();
        assert_eq!(scripts.len(), declared_stages(), "one array per stage of the smoke profile:\n{text}");
        let logs = store.join("slurm/logs");
        for script in scripts {
            let stage = script.split(':').next().unwrap();
            let directives: Vec<&str> = script.lines().filter(|l| l.starts_with("#SBATCH")).collect();
            // sbatch reads directives up to the first command; each carries exactly one argument.
            let header: Vec<&str> = script.lines().skip(1).take_while(|l| !l.starts_with("set -euo")).collect();
            assert!(header.iter().all(|l| l.starts_with("#!") || l.starts_with("#SBATCH")), "{header:?}");
            let arguments: Vec<Vec<String>> = directives.iter().map(|l| sbatch_arguments(l)).collect();
            assert!(arguments.iter().all(|a| a.len() == 1), "{hostile}: {arguments:?}");
            let flat: Vec<&str> = arguments.iter().map(|a| a[0].as_str()).collect();
            for option in ["partition", "time", "mem", "account"] {
                assert!(
                    flat.contains(&format!("--{option}={hostile}").as_str()),
                    "--{option} lost {hostile:?}: {flat:?}"
                );
            }
            let output = format!("--output={}/{stage}-%A_%a.out", logs.display());
            assert!(flat.contains(&output.as_str()), "{output} not in {flat:?}");
            assert_eq!(flat.iter().filter(|a| a.starts_with("--wrap")).count(), 0);
        }
        // Task 0 of the dataset array, run as a Slurm node would run it: the quoted paths reach
        // make-paper intact (it commits into this store) and nothing else is executed.
        let plan =
            Command::new(BIN).args(["plan", "--profile", "smoke", "--json", "--store"]).arg(&store).output().unwrap();
        let plan: serde_json::Value = serde_json::from_slice(&plan.stdout).unwrap();
        let key = plan[0]["key"].as_str().unwrap();
        std::fs::create_dir_all(store.join("slurm")).unwrap();
        std::fs::write(store.join("slurm/dataset.keys"), format!("{key}\n")).unwrap();
        let first = text.split("# ---- array for stage ").nth(1).unwrap();
        let script = dir.path().join("script.sh");
        std::fs::write(&script, first.split_once('\n').unwrap().1).unwrap();
        let ran =
            Command::new("bash").arg(&script).env("SLURM_ARRAY_TASK_ID", "0").current_dir(dir.path()).output().unwrap();
        assert!(ran.status.success(), "{hostile}: {}", String::from_utf8_lossy(&ran.stderr));
        assert!(
            store.join("objects").join(key).join("manifest.json").is_file(),
            "{hostile}: not committed into {}",
            store.display()
        );
        assert!(!dir.path().join("pwned").exists(), "{hostile}: the script ran a substitution");
    }
}
