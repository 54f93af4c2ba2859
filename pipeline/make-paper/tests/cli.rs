//! The CLI as a user meets it: commands run against a fresh store, output snapshot-tested in
//! `snapshots/` (keys, times and paths redacted, since they change with every code edit).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use code_version::declaration::{Declaration, Expand};

const BIN: &str = env!("CARGO_BIN_EXE_make-paper");

/// The stage declaration the binary is built from.
fn declaration() -> Declaration {
    Declaration::read(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")).unwrap()
}

/// The smoke profile's instances per stage, in the declaration's order. Only the `profile`
/// stages' counts are the profile's (3 subjects; per seed 1 sparse run and 2 weights x 3
/// subjects); the others follow from the declaration: a map has as many as its input, a
/// gather one.
fn smoke_counts() -> Vec<(String, u64)> {
    let pinned = [("dataset", 3), ("decoder", 3), ("rollout", 7)];
    let mut counts: Vec<(String, u64)> = Vec::new();
    for stage in declaration().stages {
        let n = match stage.expand {
            Expand::Profile => pinned.iter().find(|(name, _)| *name == stage.name).map(|(_, n)| *n),
            Expand::Map => counts.iter().find(|(name, _)| *name == stage.inputs[0].from).map(|(_, n)| *n),
            Expand::Gather => Some(1),
        };
        counts
            .push((stage.name.clone(), n.unwrap_or_else(|| panic!("pin the smoke profile's count of {}", stage.name))));
    }
    counts
}

/// `stage` and every stage that reads from it, transitively, as the declaration says.
fn downstream_of(stage: &str) -> Vec<String> {
    let mut reached = vec![stage.to_string()];
    for s in declaration().stages {
        if s.inputs.iter().any(|i| reached.contains(&i.from)) {
            reached.push(s.name);
        }
    }
    reached
}

/// How many instances the smoke profile has, as `plan` counts them (the test that checks the
/// number against the declaration is `plan_json_lists_stage_key_status_and_reason`): every
/// other command must agree.
fn smoke_instances() -> usize {
    static COUNT: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    *COUNT.get_or_init(|| {
        let sb = Sandbox::new();
        let plan: serde_json::Value = serde_json::from_str(&sb.ok(&["plan", "--profile", "smoke", "--json"])).unwrap();
        plan.as_array().unwrap().len()
    })
}

struct Sandbox {
    dir: tempfile::TempDir,
}

impl Sandbox {
    fn new() -> Sandbox {
        Sandbox { dir: tempfile::tempdir().unwrap() }
    }

    fn store(&self) -> PathBuf {
        self.dir.path().join("store")
    }

    fn run(&self, args: &[&str]) -> Output {
        self.run_env(args, &[])
    }

    /// `run` with these environment variables set.
    fn run_env(&self, args: &[&str], env: &[(&str, &str)]) -> Output {
        self.command(args).envs(env.iter().copied()).output().unwrap()
    }

    /// The command `run` runs, to spawn it with other pipes: its store and its working
    /// directory (where reports go) are the sandbox's.
    fn command(&self, args: &[&str]) -> Command {
        let mut command = Command::new(BIN);
        command.args(args).arg("--store").arg(self.store()).current_dir(self.dir.path());
        command
    }

    fn ok(&self, args: &[&str]) -> String {
        let out = self.run(args);
        assert!(out.status.success(), "{args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8(out.stdout).unwrap()
    }

    /// The smoke profile with one preprocessing parameter changed, as a user's own file.
    fn edited_profile(&self) -> PathBuf {
        let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../profiles/smoke.toml")).unwrap();
        let edited = text.replace("l_freq = 1.0", "l_freq = 0.5");
        assert_ne!(text, edited);
        let path = self.dir.path().join("edited.toml");
        std::fs::write(&path, edited).unwrap();
        path
    }
}

fn redacted(text: &str, sandbox: &Sandbox) -> String {
    text.replace(&sandbox.dir.path().display().to_string(), "[sandbox]")
}

macro_rules! snapshot {
    ($name:expr, $value:expr) => {
        insta::with_settings!({
            snapshot_path => concat!(env!("CARGO_MANIFEST_DIR"), "/../../snapshots"),
            prepend_module_to_snapshot => false,
            filters => vec![
                (r"\b[0-9a-f]{64}\b", "[key]"),
                (r"\b[0-9a-f]{12}\b", "[key12.....]"),
                (r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d(\.\d+)?Z", "[time]"),
                (r"\(\d+\.\d s\)", "([secs])"),
            ],
        }, {
            insta::assert_snapshot!($name, $value);
        });
    };
}

#[test]
fn plan_status_and_why_tell_what_runs_and_why() {
    let sb = Sandbox::new();
    snapshot!("plan_smoke_fresh", sb.ok(&["plan", "--profile", "smoke"]));
    let first = sb.run(&["reproduce", "--profile", "smoke"]);
    assert!(first.status.success(), "{}", String::from_utf8_lossy(&first.stderr));
    assert!(
        String::from_utf8_lossy(&first.stderr).contains(&format!("done: {n} ran, 0 cached", n = smoke_instances()))
    );
    snapshot!("status_smoke_done", sb.ok(&["status", "--profile", "smoke"]));

    // A second reproduce of a finished profile executes nothing.
    let second = sb.run(&["reproduce", "--profile", "smoke"]);
    assert!(
        String::from_utf8_lossy(&second.stderr).contains(&format!("done: 0 ran, {n} cached", n = smoke_instances()))
    );

    // One parameter edited: the preprocessing reruns, the raw data does not, and plan says why.
    let edited = sb.edited_profile();
    let edited = edited.to_str().unwrap();
    snapshot!("plan_smoke_edited", redacted(&sb.ok(&["plan", "--profile", edited]), &sb));
    snapshot!("status_smoke_edited", redacted(&sb.ok(&["status", "--profile", edited]), &sb));
    snapshot!("why_preprocess_edited", sb.ok(&["why", "preprocess[s03]", "--profile", edited]));
}

fn planned_keys(sb: &Sandbox, args: &[&str]) -> Vec<String> {
    let json: serde_json::Value = serde_json::from_str(&sb.ok(args)).unwrap();
    json.as_array().unwrap().iter().map(|i| format!("{} {}", i["identity"], i["key"])).collect()
}

#[test]
fn set_overrides_a_field_like_the_file_and_profile_show_prints_what_the_pipeline_reads() {
    let sb = Sandbox::new();
    let base = planned_keys(&sb, &["plan", "--profile", "smoke", "--json"]);
    assert!(!sb.store().exists(), "plan created the store");

    // --set changes exactly what the edited field reaches, and plan says so
    let set = ["--profile", "smoke", "--set", "rollout.total_steps=500"];
    let changed = planned_keys(&sb, &[&["plan", "--json"][..], &set].concat());
    let moved: Vec<&String> = changed.iter().filter(|k| !base.contains(k)).collect();
    let reached = downstream_of("rollout");
    assert!(
        !moved.is_empty() && moved.iter().all(|k| reached.iter().any(|stage| k.contains(&format!("\"{stage}[")))),
        "{moved:?}"
    );
    assert!(sb.ok(&[&["plan"][..], &set].concat()).starts_with("profile smoke with --set rollout.total_steps=500:"));

    // a wrong field or value is refused like the file's, naming it, and a changed shipped
    // profile does not write over its reports
    for (assignment, named) in
        [("rollout.total_stepz=5", "total_stepz"), ("grid.seeds=[1, x", "grid.seeds"), ("rollout", "section.key=value")]
    {
        let out = sb.run(&["plan", "--profile", "smoke", "--set", assignment]);
        assert_eq!(out.status.code(), Some(2), "{assignment}");
        assert!(
            String::from_utf8_lossy(&out.stderr).contains(named),
            "{assignment}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let out = sb.run(&[&["reproduce"][..], &set].concat());
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("pass --reports DIR"));
    assert!(!sb.store().exists());

    // profile show, saved as a file, is the same profile: the same instances and keys
    let shown = sb.ok(&["profile", "show", "--profile", "smoke"]);
    let file = sb.dir.path().join("shown.toml");
    std::fs::write(&file, shown).unwrap();
    assert_eq!(planned_keys(&sb, &["plan", "--profile", file.to_str().unwrap(), "--json"]), base);
    let json: serde_json::Value =
        serde_json::from_str(&sb.ok(&["profile", "show", "--profile", "smoke", "--json"])).unwrap();
    assert_eq!(json["rollout"]["total_steps"], 400);
}

#[test]
fn completions_for_each_shell_offer_the_commands_and_their_options() {
    let sb = Sandbox::new();
    for shell in ["bash", "zsh", "fish"] {
        let script = sb.ok(&["completions", shell]);
        assert!(script.contains("reproduce") && script.contains("profile") && script.contains("verify"), "{shell}");
    }
    assert_eq!(sb.run(&["completions", "tcsh"]).status.code(), Some(2));
}

#[test]
fn dag_draws_the_stages_of_a_profile_with_their_counts() {
    let sb = Sandbox::new();
    let json: serde_json::Value =
        serde_json::from_str(&sb.ok(&["dag", "--profile", "smoke", "--format", "json"])).unwrap();
    let stages: Vec<(String, u64)> = json["stages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| (s["name"].as_str().unwrap().to_string(), s["instances"].as_u64().unwrap()))
        .collect();
    assert_eq!(stages, smoke_counts());
    let total: u64 = stages.iter().map(|s| s.1).sum();
    assert_eq!(total, smoke_instances() as u64, "every instance of `plan` is in one stage");
    // One edge per declared input, labelled with its role.
    let edges: Vec<(String, String, String)> = json["edges"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            (e["from"].as_str().unwrap().into(), e["to"].as_str().unwrap().into(), e["role"].as_str().unwrap().into())
        })
        .collect();
    let declared = declaration();
    let mut expected: Vec<(String, String, String)> = declared
        .stages
        .iter()
        .flat_map(|s| s.inputs.iter().map(|i| (i.from.clone(), s.name.clone(), i.label().to_string())))
        .collect();
    expected.sort_by_key(|(from, to, role)| {
        let at = |name: &str| declared.stages.iter().position(|s| s.name == name);
        (at(from), at(to), role.clone())
    });
    assert_eq!(edges, expected);
    assert!(sb.ok(&["dag", "--profile", "smoke"]).contains("rollout -->|\"rollout (7)\"| metrics"));
}

#[test]
fn a_reader_that_closes_the_pipe_early_is_not_an_error() {
    let sb = Sandbox::new();
    let commands = [
        &["plan", "--profile", "quick"][..],
        &["dag", "--format", "json"],
        &["status", "--profile", "smoke"],
        &["profile", "show", "--profile", "quick"],
    ];
    for args in commands {
        let mut child =
            sb.command(args).stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped()).spawn().unwrap();
        // Closed before the command has parsed its profile, so its first write finds no reader.
        drop(child.stdout.take());
        let out = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success() && !stderr.contains("panicked"), "{args:?}: {:?} {stderr}", out.status);
    }
}

#[test]
fn the_readme_draws_the_default_profile_s_graph() {
    let readme = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../README.md")).unwrap();
    let block = readme.split("```mermaid\n").nth(1).and_then(|rest| rest.split("```").next());
    assert_eq!(
        block,
        Some(Sandbox::new().ok(&["dag"]).as_str()),
        "README.md's ```mermaid block is not what `make-paper dag` draws: paste its output there"
    );
}

#[test]
fn every_instance_writes_the_files_its_stage_declares() {
    let sb = Sandbox::new();
    sb.ok(&["reproduce", "--profile", "smoke", "--quiet"]);
    let declared = declaration();
    let mut stages = std::collections::BTreeSet::new();
    for entry in std::fs::read_dir(sb.store().join("objects")).unwrap().flatten() {
        let manifest: serde_json::Value =
            serde_json::from_slice(&std::fs::read(entry.path().join("manifest.json")).unwrap()).unwrap();
        let (stage, identity) = (manifest["stage"].as_str().unwrap(), manifest["identity"].as_str().unwrap());
        let label = identity.strip_prefix(stage).and_then(|l| l.strip_prefix('[')?.strip_suffix(']')).unwrap();
        let mut written: Vec<&str> =
            manifest["outputs"].as_array().unwrap().iter().map(|o| o["path"].as_str().unwrap()).collect();
        written.sort();
        let mut outputs: Vec<String> =
            declared.stage(stage).unwrap().outputs.iter().map(|o| o.replace("{label}", label)).collect();
        outputs.sort();
        assert_eq!(written, outputs, "{identity}");
        stages.insert(stage.to_string());
    }
    assert_eq!(stages, declared.stages.iter().map(|s| s.name.clone()).collect());
}

/// `reproduce --remote` into an empty store pulls every smoke instance and computes none.
fn reproduce_pulls_every_instance(remote: &str, env: &[(&str, &str)]) {
    let sb = Sandbox::new();
    let out = sb.run_env(&["reproduce", "--profile", "smoke", "--remote", remote, "--reports", "r"], env);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success()
            && err.contains(&format!("pulled {n} of {n} instances to run", n = smoke_instances()))
            && err.contains(&format!("done: 0 ran, {n} cached", n = smoke_instances())),
        "{err}"
    );
}

#[test]
fn push_and_pull_through_a_directory_remote_move_each_instance_once_and_refuse_a_crafted_one() {
    let sb = Sandbox::new();
    sb.ok(&["reproduce", "--profile", "smoke", "--quiet"]);
    let remote = sb.dir.path().join("remote");
    let remote_arg = remote.to_str().unwrap();
    assert!(
        sb.ok(&["push", "--remote", remote_arg]).starts_with(&format!("pushed {n} instances", n = smoke_instances()))
    );
    // The same remote by the name the project's .make-paper.toml gives it: nothing new to send.
    std::fs::write(sb.dir.path().join(".make-paper.toml"), format!("[remotes]\nlab = {remote_arg:?}\n")).unwrap();
    assert!(
        sb.ok(&["push", "--remote", "lab"]).starts_with("pushed 0 instances (0 files, 0 B)"),
        "a second push sends nothing"
    );
    let out = sb.run(&["push", "--remote", "nope"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("it names lab"), "{}", String::from_utf8_lossy(&out.stderr));

    // pull into an empty store: the same instances, byte for byte; a stale staging
    // directory of a killed pull is no obstacle
    let other = Sandbox::new();
    std::fs::create_dir_all(other.store().join("staging").join("0".repeat(64) + ".1.0")).unwrap();
    let pulled: serde_json::Value =
        serde_json::from_str(&other.ok(&["pull", "--remote", remote_arg, "--profile", "smoke", "--json"])).unwrap();
    assert_eq!(pulled["instances"].as_u64(), Some(smoke_instances() as u64));
    assert_eq!(output_digests(&other.store()), output_digests(&sb.store()));
    assert!(other.ok(&["verify"]).contains(&format!("verified {n} instances", n = smoke_instances())));
    let out = other.run(&["reproduce", "--profile", "smoke", "--reports", "r"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains(&format!("done: 0 ran, {n} cached", n = smoke_instances())));

    // reproduce --remote pulls what it would compute
    reproduce_pulls_every_instance(remote_arg, &[]);

    // a corrupt object on the remote is refused by name, and nothing of it is committed
    let decoder = manifest_of(&sb, "decoder[s02]");
    let key = decoder["key"].as_str().unwrap();
    flip_one_byte(&remote.join("objects").join(key).join("out/weights.safetensors"));
    let fresh = Sandbox::new();
    let out = fresh.run(&["pull", "--remote", remote_arg]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("remote decoder[s02] weights.safetensors is corrupt"), "{err}");
    assert!(!fresh.store().join("objects").join(key).exists());

    // a crafted manifest (an output path leading out of the store) is refused before anything is written
    let crafted = Sandbox::new();
    let manifest_path = remote.join("objects").join(key).join("manifest.json");
    let text =
        std::fs::read_to_string(&manifest_path).unwrap().replace("\"weights.safetensors\"", "\"../../../escaped.txt\"");
    std::fs::write(&manifest_path, text).unwrap();
    let out = crafted.run(&["pull", "--remote", remote_arg]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("is not a plain relative path"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(!crafted.dir.path().join("escaped.txt").exists() && !crafted.store().join("escaped.txt").exists());
    // and one whose parameters were changed under the same key
    let text = std::fs::read_to_string(&manifest_path)
        .unwrap()
        .replace("../../../escaped.txt", "weights.safetensors")
        .replacen("\"max_epochs\": 2", "\"max_epochs\": 3", 1);
    std::fs::write(&manifest_path, text).unwrap();
    let out = crafted.run(&["pull", "--remote", remote_arg]);
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("do not hash to its key"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The web server `.ci/run` starts (nginx, `.ci/http-up.sh`): the directory it publishes and
/// its URL. Without one: a failure in CI, a note elsewhere.
fn http_server() -> Option<(PathBuf, String)> {
    match (std::env::var_os("MAKE_PAPER_TEST_HTTP_ROOT"), std::env::var("MAKE_PAPER_TEST_HTTP_URL")) {
        (Some(root), Ok(url)) => Some((root.into(), url)),
        _ => {
            assert!(std::env::var_os("CI").is_none(), "no web server in CI: .ci/run must start one (.ci/http-up.sh)");
            eprintln!(
                "skipped: no web server. Start one with `url=$(.ci/http-up.sh DIR)` and set MAKE_PAPER_TEST_HTTP_ROOT=DIR/www MAKE_PAPER_TEST_HTTP_URL=$url"
            );
            None
        }
    }
}

/// The same store over HTTPS (`.ci/http-up.sh` serves it there too, its certificate from a
/// throwaway authority): pulled when SSL_CERT_FILE names the authority, refused without it.
fn pulled_over_https(published: &Sandbox, name: &str) {
    let (Ok(url), Ok(ca)) = (std::env::var("MAKE_PAPER_TEST_HTTPS_URL"), std::env::var("MAKE_PAPER_TEST_CA")) else {
        assert!(std::env::var_os("CI").is_none(), "no HTTPS server in CI: .ci/http-up.sh writes DIR/https-url");
        eprintln!("skipped: HTTPS (set MAKE_PAPER_TEST_HTTPS_URL=$(cat DIR/https-url) MAKE_PAPER_TEST_CA=DIR/ca.pem)");
        return;
    };
    let remote = format!("{url}/{name}");
    let sb = Sandbox::new();
    let out = sb.run_env(&["pull", "--remote", &remote, "--profile", "smoke"], &[("SSL_CERT_FILE", &ca)]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(output_digests(&sb.store()), output_digests(&published.store()));
    let untrusted = Sandbox::new();
    let out =
        untrusted.run_env(&["pull", "--remote", &remote, "--profile", "smoke"], &[("SSL_CERT_FILE", "/dev/null")]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.code() == Some(2) && err.contains(&url), "an unknown authority is refused: {err}");
    assert!(!untrusted.store().join("objects").exists() || output_digests(&untrusted.store()).is_empty());
}

#[test]
fn a_store_published_on_a_web_server_is_pulled_checked_and_reproduced_from() {
    let Some((root, url)) = http_server() else { return };
    let sb = Sandbox::new();
    sb.ok(&["reproduce", "--profile", "smoke", "--quiet"]);
    let name = format!("store-{}", std::process::id());
    let published = root.join(&name);
    sb.ok(&["push", "--remote", published.to_str().unwrap()]);
    let remote = format!("{url}/{name}");

    let other = Sandbox::new();
    let pulled: serde_json::Value =
        serde_json::from_str(&other.ok(&["pull", "--remote", &remote, "--profile", "smoke", "--json"])).unwrap();
    assert_eq!(pulled["instances"].as_u64(), Some(smoke_instances() as u64));
    assert_eq!(output_digests(&other.store()), output_digests(&sb.store()));
    let out = other.run(&["pull", "--remote", &remote]);
    assert!(out.status.code() == Some(2) && String::from_utf8_lossy(&out.stderr).contains("cannot list"));
    let out = other.run(&["push", "--remote", &remote]);
    assert!(out.status.code() == Some(2) && String::from_utf8_lossy(&out.stderr).contains("read-only"));

    reproduce_pulls_every_instance(&remote, &[]);
    pulled_over_https(&sb, &name);

    let key = manifest_of(&sb, "decoder[s02]")["key"].as_str().unwrap().to_string();
    flip_one_byte(&published.join("objects").join(&key).join("out/weights.safetensors"));
    let fresh = Sandbox::new();
    let out = fresh.run(&["pull", "--remote", &remote, "--profile", "smoke"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("remote decoder[s02] weights.safetensors is corrupt"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(!fresh.store().join("objects").join(&key).exists());
    std::fs::remove_dir_all(&published).unwrap();
}

/// The S3-compatible server `.ci/run` starts (`.ci/s3-up.sh`, bucket `make-paper-test`): its
/// endpoint. Without one: a failure in CI, a note elsewhere.
fn s3_endpoint() -> Option<String> {
    let endpoint = std::env::var("MAKE_PAPER_TEST_S3_ENDPOINT").ok();
    if endpoint.is_none() {
        assert!(std::env::var_os("CI").is_none(), "no S3 server in CI: .ci/run must start one (.ci/s3-up.sh)");
        eprintln!(
            "skipped: no S3 server. Start one with `endpoint=$(.ci/s3-up.sh DIR)`, set MAKE_PAPER_TEST_S3_ENDPOINT"
        );
    }
    endpoint
}

/// A secret no output, log, manifest or message may ever show.
const S3_SECRET: &str = "never-written-Kq81ZxT7";

#[test]
fn push_and_pull_through_an_s3_bucket_move_each_instance_once_check_every_file_and_never_show_the_secret() {
    let Some(endpoint) = s3_endpoint() else { return };
    let env = [
        ("AWS_ACCESS_KEY_ID", "make-paper-test"),
        ("AWS_SECRET_ACCESS_KEY", S3_SECRET),
        ("AWS_REGION", "us-east-1"),
        ("AWS_ENDPOINT_URL", endpoint.as_str()),
        ("AWS_ALLOW_HTTP", "true"),
    ];
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos();
    let prefix = format!("run-{}-{nanos}", std::process::id());
    let remote = format!("s3://make-paper-test/{prefix}");
    let n = smoke_instances() as u64;
    let mut said = String::new();
    let mut json = |sb: &Sandbox, args: &[&str]| -> serde_json::Value {
        let out = sb.run_env(args, &env);
        said.push_str(&String::from_utf8_lossy(&out.stdout));
        said.push_str(&String::from_utf8_lossy(&out.stderr));
        assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice(&out.stdout).unwrap()
    };

    let sb = Sandbox::new();
    sb.ok(&["reproduce", "--profile", "smoke", "--quiet"]);
    assert_eq!(json(&sb, &["push", "--remote", &remote, "--json"])["instances"].as_u64(), Some(n));
    let again = json(&sb, &["push", "--remote", &remote, "--json"]);
    assert_eq!((again["instances"].as_u64(), again["already_there"].as_u64()), (Some(0), Some(n)), "nothing new");

    // Into an empty store: the bucket lists its instances, each file checked on the way in.
    let other = Sandbox::new();
    assert_eq!(json(&other, &["pull", "--remote", &remote, "--json"])["instances"].as_u64(), Some(n));
    assert_eq!(output_digests(&other.store()), output_digests(&sb.store()));
    assert!(other.ok(&["verify"]).contains(&format!("verified {n} instances")));
    reproduce_pulls_every_instance(&remote, &env);

    // A corrupt object in the bucket is refused by name, and nothing of it is committed.
    let key = manifest_of(&sb, "decoder[s02]")["key"].as_str().unwrap().to_string();
    let corrupt = sb.dir.path().join("corrupt.bin");
    std::fs::copy(sb.store().join("objects").join(&key).join("out/weights.safetensors"), &corrupt).unwrap();
    flip_one_byte(&corrupt);
    let object = format!("{endpoint}/make-paper-test/{prefix}/objects/{key}/out/weights.safetensors");
    let mut put = Command::new("curl");
    let headers = ["-H", "Expect:", "-H", "Content-Type: application/octet-stream"];
    let signed = ["--aws-sigv4", "aws:amz:us-east-1:s3", "--user", "make-paper-test:other-secret"];
    put.args(["-s", "-f", "--max-time", "60"])
        .args(headers)
        .args(signed)
        .args(["-X", "PUT", "--data-binary"])
        .arg(format!("@{}", corrupt.display()))
        .arg(&object);
    assert!(put.status().unwrap().success(), "PUT {object}");
    let fresh = Sandbox::new();
    let out = fresh.run_env(&["pull", "--remote", &remote], &env);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(
        out.status.code() == Some(2) && err.contains("remote decoder[s02] weights.safetensors is corrupt"),
        "{err}"
    );
    assert!(!fresh.store().join("objects").join(&key).exists());
    said.push_str(&err);

    // Without credentials: a clear error naming the variables, before any request.
    let out = Sandbox::new().run_env(&["pull", "--remote", &remote], &[("AWS_ENDPOINT_URL", endpoint.as_str())]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.code() == Some(2) && err.contains("AWS_ACCESS_KEY_ID"), "{err}");

    // The secret is nowhere: not in what was said, not in any file of either store.
    assert!(!said.contains(S3_SECRET), "the secret was printed");
    for store in [sb.store(), other.store(), fresh.store()] {
        for file in files_under(&store) {
            let bytes = std::fs::read(&file).unwrap();
            assert!(
                !bytes.windows(S3_SECRET.len()).any(|w| w == S3_SECRET.as_bytes()),
                "{} holds the secret",
                file.display()
            );
        }
    }
}

/// Every regular file under `dir`.
fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for entry in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let path = entry.path();
            if path.is_dir() { todo.push(path) } else { out.push(path) }
        }
    }
    out
}

#[test]
fn a_pull_killed_in_the_middle_of_a_file_leaves_nothing_torn_and_the_next_pull_completes() {
    let sb = Sandbox::new();
    sb.ok(&["reproduce", "--profile", "smoke", "--quiet"]);
    let remote = sb.dir.path().join("remote");
    sb.ok(&["push", "--remote", remote.to_str().unwrap()]);
    // One instance made slow to copy: a 300 MB output, recorded in its manifest (its key is
    // computed from its stage, code, parameters and inputs, so it stays valid).
    let key = manifest_of(&sb, "dataset[s02]")["key"].as_str().unwrap().to_string();
    let instance = remote.join("objects").join(&key);
    let big: Vec<u8> = (0..300u32 << 20).map(|i| (i.wrapping_mul(2654435761) >> 24) as u8).collect();
    std::fs::write(instance.join("out/big.bin"), &big).unwrap();
    let path = instance.join("manifest.json");
    let mut manifest: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let digest = blake3::hash(&big).to_hex().to_string();
    manifest["outputs"]
        .as_array_mut()
        .unwrap()
        .push(serde_json::json!({ "path": "big.bin", "blake3": digest, "size": big.len() }));
    std::fs::write(&path, serde_json::to_string_pretty(&manifest).unwrap()).unwrap();

    let other = Sandbox::new();
    let mut pull = Command::new(BIN)
        .args(["pull", "--remote", remote.to_str().unwrap(), "--store"])
        .arg(other.store())
        .spawn()
        .unwrap();
    let staging = other.store().join("staging");
    let started = std::time::Instant::now();
    while !std::fs::read_dir(&staging)
        .map(|d| d.flatten().any(|e| e.file_name().to_string_lossy().starts_with(&key)))
        .unwrap_or(false)
    {
        assert!(started.elapsed().as_secs() < 60, "the pull never started the big instance");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    pull.kill().unwrap();
    pull.wait().unwrap();
    assert!(!other.store().join("objects").join(&key).exists(), "a killed pull committed a partial instance");
    let pulled: serde_json::Value =
        serde_json::from_str(&other.ok(&["pull", "--remote", remote.to_str().unwrap(), "--json"])).unwrap();
    assert!(pulled["instances"].as_u64().unwrap() >= 1);
    assert!(other.ok(&["verify"]).contains(&format!("verified {n} instances", n = smoke_instances())));
    assert_eq!(std::fs::read_dir(&staging).unwrap().count(), 0, "the dead attempt's staging is left");
}

fn manifest_of(sb: &Sandbox, identity: &str) -> serde_json::Value {
    let json: serde_json::Value =
        serde_json::from_str(&sb.ok(&["inspect", identity, "--profile", "smoke", "--json"])).unwrap();
    json["manifest"].clone()
}

#[test]
fn read_only_commands_create_no_store_and_suggest_what_was_meant() {
    let sb = Sandbox::new();
    for args in [&["inspect", "decoder[s02]"][..], &["verify"], &["gc", "--built-in", "--dry-run"]] {
        let out = sb.run(args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        assert!(String::from_utf8_lossy(&out.stderr).contains("no store at"), "{args:?}");
    }
    sb.ok(&["status", "--profile", "smoke"]);
    sb.ok(&["why", "preprocess[s02]", "--profile", "smoke"]);
    assert!(!sb.store().exists(), "a read-only command created the store");
    let out = sb.run(&["why", "preproces[s02]", "--profile", "smoke"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("did you mean preprocess[s02]"));
    let out = sb.run(&["why", "abcde", "--profile", "smoke"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("at least 6 hex digits"));
    let out = sb.run(&["sim", "record", "--episodes", "0", "--out", "x.mcap"]);
    assert_eq!(out.status.code(), Some(2));
    let out = sb.run(&["sim", "record", "--policy", "clever", "--out", "x.mcap"]);
    assert!(
        out.status.code() == Some(2)
            && String::from_utf8_lossy(&out.stderr).contains("[possible values: scripted, straight, random]")
    );

    // a store of another profile: why says so instead of answering for the default profile
    sb.ok(&["reproduce", "--profile", "smoke", "--quiet"]);
    let out = sb.run(&["why", "decoder[s02]"]);
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("none of them of profile quick (reports of: smoke"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run: serde_json::Value =
        serde_json::from_str(&sb.ok(&["reproduce", "--profile", "smoke", "--quiet", "--json"])).unwrap();
    assert_eq!((run["ran"].as_u64(), run["cached"].as_u64()), (Some(0), Some(smoke_instances() as u64)));
    assert_eq!(run["instances"][0]["outcome"], "cached");
    let gc: serde_json::Value =
        serde_json::from_str(&sb.ok(&["gc", "--profile", "smoke", "--dry-run", "--json"])).unwrap();
    assert_eq!(gc["removed"].as_array().unwrap().len(), 0);
    let tree = sb.ok(&["inspect", "report[smoke]", "--profile", "smoke", "--depth", "1"]);
    assert!(tree.contains("more instances upstream (--depth shows more levels)"), "{tree}");
}

#[test]
fn plan_json_lists_stage_key_status_and_reason() {
    let sb = Sandbox::new();
    let plan: serde_json::Value = serde_json::from_str(&sb.ok(&["plan", "--profile", "smoke", "--json"])).unwrap();
    let items = plan.as_array().unwrap();
    let counts = smoke_counts();
    assert_eq!(items.len() as u64, counts.iter().map(|c| c.1).sum::<u64>());
    for item in items {
        assert_eq!(item["status"], "run");
        assert_eq!(item["key"].as_str().unwrap().len(), 64);
        assert!(counts.iter().any(|(stage, _)| item["stage"] == stage.as_str()));
        assert_eq!(item["reason"], "new: never run in this store");
    }
}

#[test]
fn inspect_shows_lineage_and_json_manifest() {
    let sb = Sandbox::new();
    sb.ok(&["reproduce", "--profile", "smoke", "--quiet"]);
    let text = sb.ok(&["inspect", "preprocess[s02]", "--profile", "smoke"]);
    assert!(text.contains("└── raw: dataset[s02]"), "{text}");
    assert!(text.contains("epochs.parquet"));
    let json: serde_json::Value =
        serde_json::from_str(&sb.ok(&["inspect", "preprocess[s02]", "--profile", "smoke", "--json"])).unwrap();
    let key = json["manifest"]["key"].as_str().unwrap().to_string();
    assert_eq!(json["lineage"]["inputs"][0]["identity"], "dataset[s02]");
    // By key prefix and by path, the same manifest.
    let by_key: serde_json::Value = serde_json::from_str(&sb.ok(&["inspect", &key[..10], "--json"])).unwrap();
    assert_eq!(by_key["manifest"]["key"], key.as_str());
    let path = sb.store().join("objects").join(&key).join("out/epochs.parquet");
    let by_path: serde_json::Value =
        serde_json::from_str(&sb.ok(&["inspect", path.to_str().unwrap(), "--json"])).unwrap();
    assert_eq!(by_path["manifest"]["key"], key.as_str());
    assert!(json["last_training"].is_null() && !text.contains("  training "), "not a training stage: {text}");
}

#[test]
fn inspect_prints_a_runs_last_training_scalars() {
    let sb = Sandbox::new();
    sb.ok(&["reproduce", "--profile", "smoke", "--quiet"]);
    let text = sb.ok(&["inspect", "rollout[sparse/seed1]", "--profile", "smoke"]);
    assert!(text.contains("  training  (the last finished training episode)"), "{text}");
    for name in ["actor_loss", "critic_loss", "entropy_coef", "mean_q", "feedback_return"] {
        assert!(text.lines().any(|l| l.trim_start().starts_with(name)), "{name} missing:\n{text}");
    }
    let last = |identity: &str| -> serde_json::Value {
        let json: serde_json::Value =
            serde_json::from_str(&sb.ok(&["inspect", identity, "--profile", "smoke", "--json"])).unwrap();
        json["last_training"].clone()
    };
    let (rollout, metrics) = (last("rollout[sparse/seed1]"), last("metrics[sparse/seed1]"));
    assert!(rollout["critic_loss"].as_f64().is_some_and(f64::is_finite), "{rollout}");
    // The metrics table's last row is the log's last message, plus the run's identity.
    for field in ["timestep", "episode", "updates", "actor_loss", "critic_loss", "entropy_coef", "mean_q"] {
        assert_eq!(metrics[field], rollout[field], "{field}: {metrics} vs {rollout}");
    }
    assert_eq!(metrics["condition"], "sparse");
}

fn flip_one_byte(path: &Path) {
    let mut bytes = std::fs::read(path).unwrap();
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0x40;
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn a_corrupt_artifact_is_named_refused_as_an_input_and_repaired() {
    let sb = Sandbox::new();
    sb.ok(&["reproduce", "--profile", "smoke", "--quiet"]);
    assert!(sb.ok(&["verify"]).contains(&format!("verified {n} instances", n = smoke_instances())));
    let manifest = |identity: &str| -> serde_json::Value {
        let json: serde_json::Value =
            serde_json::from_str(&sb.ok(&["inspect", identity, "--profile", "smoke", "--json"])).unwrap();
        json["manifest"].clone()
    };
    let (epochs, decoder) = (manifest("preprocess[s04]"), manifest("decoder[s02]"));
    let objects = sb.store().join("objects");
    let epochs_key = epochs["key"].as_str().unwrap();
    flip_one_byte(&objects.join(epochs_key).join("out/epochs.parquet"));

    let out = sb.run(&["verify"]);
    assert_eq!(out.status.code(), Some(1));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("1 problems") && text.contains("preprocess[s04]") && text.contains("epochs.parquet"),
        "{text}"
    );
    assert!(text.contains("verify --repair"), "{text}");

    // replay tells damage in the store from a recomputation that differs
    let out = sb.run(&["replay", "preprocess[s04]", "--profile", "smoke", "--quiet"]);
    assert_eq!(out.status.code(), Some(1));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("CORRUPT    preprocess[s04]: stored preprocess[s04] epochs.parquet: content changed"),
        "{text}"
    );
    assert!(text.contains("identical  preprocess[s04]"), "the recomputation matches the manifest: {text}");
    let out = sb.run(&["replay", "decoder[s02]", "--profile", "smoke", "--quiet"]);
    assert_eq!(out.status.code(), Some(1));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("CORRUPT    decoder[s02]: stored preprocess[s04] epochs.parquet")
            && text.contains("not replayed"),
        "{text}"
    );

    // an instance that reads it refuses to run, naming the corrupt input
    let decoder_key = decoder["key"].as_str().unwrap();
    std::fs::remove_dir_all(objects.join(decoder_key)).unwrap();
    let out = sb.run(&["reproduce", "--profile", "smoke", "--quiet"]);
    assert_eq!(out.status.code(), Some(1));
    let error = std::fs::read_to_string(sb.store().join("failed").join(decoder_key).join("error.txt")).unwrap();
    assert!(error.starts_with("input preprocess[s04] epochs.parquet is corrupt (content changed: blake3 "), "{error}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("input preprocess[s04] epochs.parquet is corrupt"));

    let out = sb.run(&["verify", "--repair"]);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stdout));
    assert!(String::from_utf8_lossy(&out.stdout).contains("set aside 1 corrupt instances"));
    assert_eq!(std::fs::read_dir(sb.store().join("quarantine")).unwrap().count(), 1);
    sb.ok(&["reproduce", "--profile", "smoke", "--quiet"]);
    assert!(sb.ok(&["verify"]).contains(&format!("verified {n} instances in", n = smoke_instances())));
    assert_eq!(manifest("preprocess[s04]")["outputs_digest"], epochs["outputs_digest"]);
    assert_eq!(manifest("decoder[s02]")["outputs_digest"], decoder["outputs_digest"]);
}

/// A small tmpfs for the store, unmounted when dropped.
struct SmallDisk {
    dir: PathBuf,
}

impl SmallDisk {
    /// `None` where this user cannot mount (only root can: CI runs as root).
    fn mount(dir: PathBuf, size: &str) -> Option<SmallDisk> {
        let uid = Command::new("id").arg("-u").output().ok()?;
        if String::from_utf8_lossy(&uid.stdout).trim() != "0" {
            return None;
        }
        std::fs::create_dir_all(&dir).unwrap();
        let mounted = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(&dir)
            .status()
            .unwrap();
        assert!(mounted.success(), "root could not mount a tmpfs at {}", dir.display());
        Some(SmallDisk { dir })
    }

    fn remount(&self, options: &str) {
        let status = Command::new("mount").args(["-o", &format!("remount,{options}")]).arg(&self.dir).status().unwrap();
        assert!(status.success(), "remount {options}");
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.dir).status();
    }
}

#[test]
fn a_full_disk_and_a_read_only_store_are_named_and_a_rerun_after_freeing_space_completes() {
    let sb = Sandbox::new();
    let Some(disk) = SmallDisk::mount(sb.dir.path().join("small"), "3m") else {
        eprintln!("skipped: mounting a tmpfs needs root");
        return;
    };
    let store = disk.dir.join("store");
    let reproduce = |extra: &[&str]| {
        Command::new(BIN)
            .args(["reproduce", "--profile", "smoke", "--quiet", "--store"])
            .arg(&store)
            .args(extra)
            .current_dir(sb.dir.path())
            .output()
            .unwrap()
    };
    let out = reproduce(&[]);
    assert_eq!(out.status.code(), Some(1), "{}", String::from_utf8_lossy(&out.stderr));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("No space left on device") && err.contains("the disk is full"), "{err}");
    let recorded: Vec<String> = std::fs::read_dir(store.join("failed"))
        .unwrap()
        .flatten()
        .filter_map(|d| std::fs::read_to_string(d.path().join("error.txt")).ok())
        .collect();
    assert!(!recorded.is_empty() && recorded.iter().all(|e| e.contains("No space left on device")), "{recorded:?}");

    disk.remount("size=200m");
    let out = reproduce(&[]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let verify = Command::new(BIN).args(["verify", "--store"]).arg(&store).output().unwrap();
    assert!(
        String::from_utf8_lossy(&verify.stdout).contains(&format!("verified {n} instances", n = smoke_instances())),
        "{}",
        String::from_utf8_lossy(&verify.stdout)
    );

    disk.remount("ro");
    let edited = sb.edited_profile();
    let out = Command::new(BIN)
        .args(["reproduce", "--quiet", "--force", "--profile"])
        .arg(&edited)
        .arg("--store")
        .arg(&store)
        .current_dir(sb.dir.path())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("Read-only file system") && err.contains(&store.display().to_string()), "{err}");
    assert!(err.contains("hint: the store is on a read-only file system"), "{err}");
}

#[test]
fn bad_input_exits_2_with_a_message_naming_it() {
    let sb = Sandbox::new();
    let out = sb.run(&["plan", "--profile", "no-such-profile"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no profile `no-such-profile`"));
    let bad = sb.dir.path().join("bad.toml");
    std::fs::write(&bad, "name = \"bad\"\ndescription = \"\"\n[synthetic]\nn_subjects = \"many\"\n").unwrap();
    let out = sb.run(&["plan", "--profile", bad.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.toml") && err.contains("n_subjects"), "{err}");
    assert!(!sb.store().exists(), "a refused profile created the store");
    let out = sb.run(&["why", "preprocess[s99]", "--profile", "smoke"]);
    assert_eq!(out.status.code(), Some(2));
    let out = sb.run(&["eeg", "info", "missing.set"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing.set"));
}

#[test]
fn gc_removes_only_what_no_profile_reaches() {
    let sb = Sandbox::new();
    sb.ok(&["reproduce", "--profile", "smoke", "--quiet"]);
    let edited = sb.edited_profile();
    sb.ok(&["reproduce", "--profile", edited.to_str().unwrap(), "--quiet", "--force"]);
    let unnamed = sb.run(&["gc"]);
    assert_eq!(unnamed.status.code(), Some(2), "gc without the profiles to keep must not guess them");
    // What the edit reruns: every instance downstream of preprocessing but the sparse runs'.
    let keys = |profile: &str| -> std::collections::BTreeSet<String> {
        let plan: serde_json::Value = serde_json::from_str(&sb.ok(&["plan", "--profile", profile, "--json"])).unwrap();
        plan.as_array().unwrap().iter().map(|i| i["key"].as_str().unwrap().to_string()).collect()
    };
    let only_edited = keys(edited.to_str().unwrap()).difference(&keys("smoke")).count();
    let dry = sb.ok(&["gc", "--profile", "smoke", "--dry-run"]);
    assert!(dry.starts_with(&format!("would remove {only_edited} instances")), "{dry}");
    let done = sb.ok(&["gc", "--profile", "smoke"]);
    assert!(done.starts_with(&format!("removed {only_edited} instances")), "{done}");
    let status = sb.ok(&["status", "--profile", "smoke"]);
    assert!(status.contains(&format!("{n}/{n} instances done", n = smoke_instances())), "{status}");
    assert!(sb.ok(&["verify"]).contains(&format!("verified {n} instances", n = smoke_instances())));
}

#[test]
fn eeg_info_reads_a_generated_recording() {
    let sb = Sandbox::new();
    sb.ok(&["reproduce", "--profile", "smoke", "--quiet"]);
    let json: serde_json::Value =
        serde_json::from_str(&sb.ok(&["inspect", "dataset[s02]", "--profile", "smoke", "--json"])).unwrap();
    let key = json["manifest"]["key"].as_str().unwrap();
    let set = sb.store().join("objects").join(key).join("out/s02_robot.set");
    let info: serde_json::Value =
        serde_json::from_str(&sb.ok(&["eeg", "info", set.to_str().unwrap(), "--json"])).unwrap();
    assert_eq!(info["channels"].as_array().unwrap().len(), 30);
    assert_eq!(info["sfreq"], 256.0);
    assert!(info["n_samples"].as_u64().unwrap() > 60 * 256);
    assert!(info["marker_meanings"]["S6"].as_str().unwrap().contains("error (1)"));
    assert!(sb.ok(&["eeg", "info", set.to_str().unwrap()]).contains("S4     feedback without error"));
}

#[test]
fn replay_of_every_smoke_stage_family_is_identical() {
    let sb = Sandbox::new();
    sb.ok(&["reproduce", "--profile", "smoke", "--quiet"]);
    // The whole profile: every instance of the first stage and everything downstream of it.
    let out = sb.ok(&["replay", "dataset", "--profile", "smoke", "--downstream", "--quiet"]);
    snapshot!("replay_dataset_downstream", out);
    let json: serde_json::Value =
        serde_json::from_str(&sb.ok(&["replay", "preprocess[s04]", "--profile", "smoke", "--json"])).unwrap();
    assert_eq!(json["identical"], true);
    assert_eq!(json["instances"][0]["files_compared"], 2);
}

#[test]
fn replay_reports_which_parquet_columns_differ_and_exits_1() {
    let sb = Sandbox::new();
    sb.ok(&["reproduce", "--profile", "smoke", "--quiet"]);
    let json: serde_json::Value =
        serde_json::from_str(&sb.ok(&["inspect", "preprocess[s02]", "--profile", "smoke", "--json"])).unwrap();
    let key = json["manifest"]["key"].as_str().unwrap().to_string();
    // Make the store hold a different (but self-consistent) artifact, as a non-deterministic
    // stage would have: another subject's epochs, with the manifest updated to match them.
    let other: serde_json::Value =
        serde_json::from_str(&sb.ok(&["inspect", "preprocess[s03]", "--profile", "smoke", "--json"])).unwrap();
    let other_key = other["manifest"]["key"].as_str().unwrap();
    let objects = sb.store().join("objects");
    std::fs::copy(objects.join(other_key).join("out/epochs.parquet"), objects.join(&key).join("out/epochs.parquet"))
        .unwrap();
    let manifest_path = objects.join(&key).join("manifest.json");
    let mut manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&manifest_path).unwrap()).unwrap();
    let other_outputs = other["manifest"]["outputs"].as_array().unwrap();
    let epochs = other_outputs.iter().find(|o| o["path"] == "epochs.parquet").unwrap().clone();
    for output in manifest["outputs"].as_array_mut().unwrap() {
        if output["path"] == "epochs.parquet" {
            *output = epochs.clone();
        }
    }
    std::fs::write(&manifest_path, serde_json::to_string_pretty(&manifest).unwrap()).unwrap();
    assert!(sb.ok(&["verify"]).contains("every output matches"));
    let out = sb.run(&["replay", &key, "--profile", "smoke", "--quiet"]);
    assert_eq!(out.status.code(), Some(1));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("DIFFERS    preprocess[s02] (1 of 2 files)"), "{text}");
    assert!(text.contains("column data differs in"), "{text}");
}

#[test]
fn diff_of_two_stores_and_of_two_profiles() {
    let sb = Sandbox::new();
    sb.ok(&["reproduce", "--profile", "smoke", "--quiet"]);
    let edited = sb.edited_profile();
    let other_store = sb.dir.path().join("other");
    let out = Command::new(BIN)
        .args(["reproduce", "--quiet", "--force", "--profile", edited.to_str().unwrap(), "--store"])
        .arg(&other_store)
        .current_dir(sb.dir.path())
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = sb.ok(&["diff", sb.store().to_str().unwrap(), other_store.to_str().unwrap()]);
    snapshot!("diff_stores_one_parameter", redacted(&text, &sb));
    let json: serde_json::Value =
        serde_json::from_str(&sb.ok(&["diff", "smoke", edited.to_str().unwrap(), "--json"])).unwrap();
    let changed: Vec<&str> =
        json["differences"].as_array().unwrap().iter().map(|d| d["identity"].as_str().unwrap()).collect();
    // Everything downstream of preprocessing, except the sparse runs: they read no decoder.
    let reached = downstream_of("preprocess");
    let plan: serde_json::Value = serde_json::from_str(&sb.ok(&["plan", "--profile", "smoke", "--json"])).unwrap();
    let mut expected: Vec<&str> = plan
        .as_array()
        .unwrap()
        .iter()
        .filter(|i| reached.iter().any(|stage| i["stage"] == stage.as_str()))
        .map(|i| i["identity"].as_str().unwrap())
        .filter(|identity| !identity.contains("[sparse/"))
        .collect();
    expected.sort();
    assert_eq!(changed, expected);
}

/// Tag names and counts, and every text label, of an SVG: what a reader sees, without the
/// coordinates.
fn svg_structure(svg: &str) -> String {
    let mut tags: std::collections::BTreeMap<String, usize> = std::collections::BTreeMap::new();
    let mut texts = Vec::new();
    for part in svg.split('<').skip(1) {
        let name: String = part.chars().take_while(|c| c.is_ascii_alphanumeric()).collect();
        if !name.is_empty() {
            *tags.entry(name.clone()).or_default() += 1;
        }
        if name == "text" {
            let body = part.split_once('>').map(|(_, b)| b.trim()).unwrap_or("");
            texts.push(body.to_string());
        }
    }
    format!("{tags:#?}\ntexts: {texts:#?}\n")
}

#[test]
fn reproduce_smoke_writes_table_i_the_figures_and_the_report() {
    let sb = Sandbox::new();
    sb.ok(&["reproduce", "--profile", "smoke", "--quiet"]);
    let reports = sb.dir.path().join("reports/smoke");
    let read = |name: &str| std::fs::read_to_string(reports.join(name)).unwrap();
    for name in [
        "fig2_learning_curves.png",
        "fig3_subjects.png",
        "fig_decoders.png",
        "table1.csv",
        "learning_speed.csv",
        "decoders.csv",
    ] {
        assert!(reports.join(name).is_file(), "{name} missing");
    }
    let table = read("table1.md");
    assert!(
        table.contains("| RL sparse |")
            && table.contains("| RLIHF alpha = 0.1 |")
            && table.contains("| RLIHF alpha = 0.3 |"),
        "{table}"
    );
    snapshot!("smoke_table1_md", table);
    snapshot!("smoke_table1_tex", read("table1.tex"));
    snapshot!("smoke_report_md", redacted(&read("REPORT.md"), &sb));
    snapshot!("smoke_fig2_svg_structure", svg_structure(&read("fig2_learning_curves.svg")));
    // From a full store the report is copied again, nothing recomputed, byte for byte.
    let before = std::fs::read(reports.join("fig2_learning_curves.png")).unwrap();
    std::fs::remove_dir_all(&reports).unwrap();
    let out = sb.run(&["reproduce", "--profile", "smoke"]);
    assert!(
        String::from_utf8_lossy(&out.stderr).contains(&format!("done: 0 ran, {n} cached", n = smoke_instances())),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(before, std::fs::read(reports.join("fig2_learning_curves.png")).unwrap());
}

#[test]
fn a_failed_run_leaves_a_partial_report_that_names_the_gap() {
    let sb = Sandbox::new();
    sb.ok(&["reproduce", "--profile", "smoke", "--quiet"]);
    // Corrupt decoder[s03]'s feedback bank, then ask for new rollouts (a shorter run): the two
    // RLIHF runs of s03 fail reading it, everything else completes.
    let json: serde_json::Value =
        serde_json::from_str(&sb.ok(&["inspect", "decoder[s03]", "--profile", "smoke", "--json"])).unwrap();
    let key = json["manifest"]["key"].as_str().unwrap();
    std::fs::write(sb.store().join("objects").join(key).join("out/bank.parquet"), b"not parquet").unwrap();
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../profiles/smoke.toml")).unwrap();
    let shorter = text.replace("total_steps = 400", "total_steps = 200");
    assert_ne!(text, shorter);
    let profile = sb.dir.path().join("shorter.toml");
    std::fs::write(&profile, shorter).unwrap();
    let out = sb.run(&["reproduce", "--quiet", "--profile", profile.to_str().unwrap(), "--reports", "partial"]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("FAILED  rollout[a0.1/s03/seed1]") && stderr.contains("bank.parquet"), "{stderr}");
    assert!(stderr.contains("A partial report with 2 missing inputs"), "{stderr}");
    let hint = stderr.lines().skip_while(|l| !l.contains("run the same command again")).nth(1).unwrap_or_default();
    assert!(
        hint.contains("make-paper reproduce --quiet --profile")
            && hint.contains("shorter.toml --reports partial --store"),
        "{stderr}"
    );
    let report = std::fs::read_to_string(sb.dir.path().join("partial/REPORT.md")).unwrap();
    assert!(report.contains("metrics[a0.1/s03/seed1]") && report.contains("metrics[a0.3/s03/seed1]"), "{report}");
    assert!(report.contains("Missing"), "{report}");
}

#[test]
fn a_profile_file_named_like_a_shipped_profile_is_refused_unless_forced() {
    let sb = Sandbox::new();
    let copy = sb.dir.path().join("mine.toml");
    std::fs::copy(concat!(env!("CARGO_MANIFEST_DIR"), "/../profiles/smoke.toml"), &copy).unwrap();
    let out = sb.run(&["reproduce", "--quiet", "--profile", copy.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("mine.toml") && err.contains("name = \"smoke\"") && err.contains("--force"), "{err}");
    assert!(!sb.dir.path().join("reports").exists(), "nothing is written");
    let help = sb.ok(&["reproduce", "--help"]);
    assert!(help.contains("--force"), "{help}");
}

#[test]
fn two_profile_files_with_one_name_do_not_overwrite_each_others_reports() {
    let sb = Sandbox::new();
    let smoke = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../profiles/smoke.toml")).unwrap();
    let mine = smoke.replace("name = \"smoke\"", "name = \"mine\"");
    assert_ne!(smoke, mine);
    for dir in ["a", "b"] {
        std::fs::create_dir_all(sb.dir.path().join(dir)).unwrap();
        std::fs::write(sb.dir.path().join(dir).join("mine.toml"), &mine).unwrap();
    }
    sb.ok(&["reproduce", "--quiet", "--profile", "a/mine.toml"]);
    // The same file again: its own reports, written over.
    sb.ok(&["reproduce", "--quiet", "--profile", "a/mine.toml"]);
    let table = std::fs::read(sb.dir.path().join("reports/mine/table1.csv")).unwrap();

    let out = sb.run(&["reproduce", "--quiet", "--profile", "b/mine.toml"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("reports/mine") && err.contains("a/mine.toml") && err.contains("--force"), "{err}");
    assert_eq!(std::fs::read(sb.dir.path().join("reports/mine/table1.csv")).unwrap(), table);
    // Elsewhere, or forced, it runs.
    sb.ok(&["reproduce", "--quiet", "--profile", "b/mine.toml", "--reports", "b-reports"]);
    sb.ok(&["reproduce", "--quiet", "--profile", "b/mine.toml", "--force"]);
    let writer = std::fs::read_to_string(sb.dir.path().join("reports/mine/.written-by")).unwrap();
    assert!(writer.trim().ends_with("b/mine.toml"), "{writer}");
}

#[test]
fn bench_sac_json_reports_steps_per_second() {
    let out = Sandbox::new().ok(&["bench", "sac", "--steps", "50", "--hidden", "16,16", "--batch-size", "8", "--json"]);
    let json: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(json["steps_per_s"].as_f64().unwrap() > 0.0, "{json}");
    assert_eq!(json["steps"], 50);
}

#[test]
fn sim_record_writes_mcap_and_prints_metrics() {
    let sb = Sandbox::new();
    let out = sb.dir.path().join("run.mcap");
    let json: serde_json::Value = serde_json::from_str(&sb.ok(&[
        "sim",
        "record",
        "--task",
        "reach",
        "--episodes",
        "3",
        "--policy",
        "scripted",
        "--horizon",
        "120",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]))
    .unwrap();
    let rate = json["success_rate"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&rate));
    assert_eq!(json["per_episode"].as_array().unwrap().len(), 3);
    let bytes = std::fs::read(&out).unwrap();
    assert_eq!(&bytes[..8], b"\x89MCAP0\r\n", "an MCAP file starts with its magic");
    let bad = sb.run(&["sim", "record", "--task", "fly", "--out", out.to_str().unwrap()]);
    assert_eq!(bad.status.code(), Some(2));
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        err.contains("'fly'") && err.contains("--task") && err.contains("[possible values: lift-place, reach]"),
        "{err}"
    );
}

/// "done: N ran, M cached" -> N
fn ran_count(stderr: &[u8]) -> usize {
    let text = String::from_utf8_lossy(stderr);
    let line = text.lines().find(|l| l.starts_with("done: ")).unwrap_or_else(|| panic!("no summary in {text}"));
    line["done: ".len()..].split(' ').next().unwrap().parse().unwrap()
}

#[test]
fn two_concurrent_reproduce_runs_compute_each_instance_once() {
    let sb = Sandbox::new();
    let spawn = || {
        // The reports go into the sandbox, not the source tree.
        sb.command(&["reproduce", "--profile", "smoke", "--jobs", "2"])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap()
    };
    let (a, b) = (spawn(), spawn());
    let (a, b) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
    assert!(a.status.success() && b.status.success());
    assert_eq!(
        ran_count(&a.stderr) + ran_count(&b.stderr),
        smoke_instances(),
        "each instance is computed by exactly one run"
    );
    assert_eq!(std::fs::read_dir(sb.store().join("objects")).unwrap().count(), smoke_instances());
    assert_eq!(std::fs::read_dir(sb.store().join("staging")).unwrap().count(), 0);
    assert!(sb.ok(&["verify"]).contains("every output matches"));
}

#[test]
fn eeg_preprocess_of_one_file_equals_the_pipeline_stage_byte_for_byte() {
    let sb = Sandbox::new();
    sb.ok(&["reproduce", "--profile", "smoke", "--quiet"]);
    let key_of = |identity: &str| -> String {
        let json: serde_json::Value =
            serde_json::from_str(&sb.ok(&["inspect", identity, "--profile", "smoke", "--json"])).unwrap();
        json["manifest"]["key"].as_str().unwrap().to_string()
    };
    let objects = sb.store().join("objects");
    let set = objects.join(key_of("dataset[s03]")).join("out/s03_robot.set");
    let out = sb.dir.path().join("s03.parquet");
    let text = sb.ok(&["eeg", "preprocess", set.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(text.contains("27 channels x 128 samples at 128 Hz"), "{text}");
    let stage_output = std::fs::read(objects.join(key_of("preprocess[s03]")).join("out/epochs.parquet")).unwrap();
    assert_eq!(std::fs::read(&out).unwrap(), stage_output);
    let bad = sb.run(&["eeg", "preprocess", set.to_str().unwrap(), "--eog", "NoSuchChannel"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--eog NoSuchChannel"));
}

#[test]
fn bench_env_json_reports_steps_per_second() {
    let sb = Sandbox::new();
    let json: serde_json::Value = serde_json::from_str(&sb.ok(&["bench", "env", "--steps", "600", "--json"])).unwrap();
    assert_eq!(json["steps"], 600);
    // Random actions never solve lift-place, so the 500-step horizon ends the first episode.
    assert_eq!(json["episodes"], 2);
    assert!(json["steps_per_s"].as_f64().unwrap() > 0.0);
}

#[test]
fn real_dataset_directory_is_checked_named_and_hashed_by_content() {
    let sb = Sandbox::new();
    sb.ok(&["reproduce", "--profile", "smoke", "--quiet"]);
    let objects = sb.store().join("objects");
    let data = sb.dir.path().join("hri-errp");
    std::fs::create_dir_all(&data).unwrap();
    for subject in ["s02", "s03"] {
        let json: serde_json::Value =
            serde_json::from_str(&sb.ok(&["inspect", &format!("dataset[{subject}]"), "--profile", "smoke", "--json"]))
                .unwrap();
        let out = objects.join(json["manifest"]["key"].as_str().unwrap()).join("out");
        for ext in ["set", "fdt"] {
            std::fs::copy(out.join(format!("{subject}_robot.{ext}")), data.join(format!("{subject}_robot.{ext}")))
                .unwrap();
        }
    }
    let plan = sb.run(&["plan", "--profile", "smoke", "--json", "--dataset", data.to_str().unwrap()]);
    assert!(plan.status.success());
    let stderr = String::from_utf8_lossy(&plan.stderr);
    assert!(stderr.contains("10 of 12 recordings missing (s04_robot.set, s05_robot.set"), "{stderr}");
    let items: serde_json::Value = serde_json::from_slice(&plan.stdout).unwrap();
    let identities: Vec<&str> = items.as_array().unwrap().iter().map(|i| i["identity"].as_str().unwrap()).collect();
    assert_eq!(
        identities[..6],
        ["dataset[s02]", "preprocess[s02]", "dataset[s03]", "preprocess[s03]", "decoder[s02]", "decoder[s03]"]
    );
    assert_eq!(identities.last(), Some(&"report[smoke]"));
    // The sparse run reads no EEG: its key is the same whichever dataset the profile runs on.
    let synthetic: serde_json::Value = serde_json::from_str(&sb.ok(&["plan", "--profile", "smoke", "--json"])).unwrap();
    let key_of = |plan: &serde_json::Value| {
        plan.as_array().unwrap().iter().find(|i| i["identity"] == "rollout[sparse/seed1]").unwrap()["key"].clone()
    };
    assert_eq!(key_of(&items), key_of(&synthetic));
    // Moving the directory does not change any key: the files' digests are hashed, not their path.
    let moved = sb.dir.path().join("moved");
    std::fs::rename(&data, &moved).unwrap();
    let again: serde_json::Value =
        serde_json::from_str(&sb.ok(&["plan", "--profile", "smoke", "--json", "--dataset", moved.to_str().unwrap()]))
            .unwrap();
    assert_eq!(
        items.as_array().unwrap().iter().map(|i| &i["key"]).collect::<Vec<_>>(),
        again.as_array().unwrap().iter().map(|i| &i["key"]).collect::<Vec<_>>()
    );
    // A file that is not a MAT file is named before anything runs.
    std::fs::write(moved.join("s04_robot.set"), "not a recording").unwrap();
    let bad = sb.run(&["plan", "--profile", "smoke", "--dataset", moved.to_str().unwrap()]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("s04_robot.set: not an EEGLAB .set"));
    // And the imported subjects run end to end, reading the copies in the store.
    std::fs::remove_file(moved.join("s04_robot.set")).unwrap();
    sb.ok(&["reproduce", "--profile", "smoke", "--quiet", "--dataset", moved.to_str().unwrap()]);
    let status = sb.ok(&["status", "--profile", "smoke", "--dataset", moved.to_str().unwrap()]);
    let n = again.as_array().unwrap().len();
    assert!(status.contains(&format!("{n}/{n} instances done")), "{status}");
}

/// `identity -> outputs digest` of every committed rollout in a store.
/// Every committed instance's identity and output digest.
fn output_digests(store: &Path) -> std::collections::BTreeMap<String, String> {
    let mut out = std::collections::BTreeMap::new();
    for entry in std::fs::read_dir(store.join("objects")).unwrap().flatten() {
        let manifest: serde_json::Value =
            serde_json::from_slice(&std::fs::read(entry.path().join("manifest.json")).unwrap()).unwrap();
        out.insert(
            manifest["identity"].as_str().unwrap().to_string(),
            manifest["outputs_digest"].as_str().unwrap().to_string(),
        );
    }
    out
}

/// The identities a reproducer's per-instance lines (`  done  X (1.2 s)`) say it computed.
fn computed(stderr: &[u8]) -> Vec<String> {
    let text = String::from_utf8_lossy(stderr);
    text.lines()
        .filter(|l| !l.ends_with("(committed by another run)"))
        .filter_map(|l| l.trim_start().strip_prefix("done  "))
        .map(|l| l.split(' ').next().unwrap().to_string())
        .collect()
}

/// What one soak round saw.
struct Soak {
    kills: usize,
    audits: usize,
    computed: Vec<String>,
}

/// Three `reproduce --profile smoke` on `store`, `verify` and `gc --dry-run` in a loop beside
/// them, and one of the three SIGKILLed `rounds` times at moments drawn from `seed` and
/// started again, until all three have finished.
fn soak_round(dir: &Path, store: &Path, rounds: usize, mut seed: u64) -> Soak {
    let mut next = move || {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        seed >> 33
    };
    let run = |args: &[&str]| Command::new(BIN).args(args).arg("--store").arg(store).current_dir(dir).output().unwrap();
    let spawn = || {
        Command::new(BIN)
            .args(["reproduce", "--profile", "smoke", "--jobs", "1", "--store"])
            .arg(store)
            .current_dir(dir)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap()
    };
    let mut steady = vec![spawn(), spawn()];
    let mut victim = spawn();
    let mut finished = Vec::new();
    let mut soak = Soak { kills: 0, audits: 0, computed: Vec::new() };
    for round in 0..=rounds {
        if store.join("objects").is_dir() {
            let verify = run(&["verify"]);
            assert_eq!(
                verify.status.code(),
                Some(0),
                "verify beside the runs: {}",
                String::from_utf8_lossy(&verify.stdout)
            );
            let gc = run(&["gc", "--profile", "smoke", "--dry-run"]);
            let listed = String::from_utf8_lossy(&gc.stdout).to_string();
            assert!(gc.status.success() && listed.starts_with("would remove 0 instances"), "{listed}");
            soak.audits += 1;
        }
        if round == rounds {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(150 + next() % 900));
        if victim.try_wait().unwrap().is_none() {
            victim.kill().unwrap();
            soak.kills += 1;
        }
        finished.push(victim.wait_with_output().unwrap());
        victim = spawn();
    }
    for child in steady.drain(..).chain([victim]) {
        let out = child.wait_with_output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        finished.push(out);
    }
    soak.computed = finished.iter().flat_map(|o| computed(&o.stderr)).collect();
    soak
}

#[test]
fn a_soak_of_three_reproducers_with_audits_beside_them_and_random_kills_computes_each_instance_once() {
    let quiet = Sandbox::new();
    quiet.ok(&["reproduce", "--profile", "smoke", "--quiet"]);
    let expected = output_digests(&quiet.store());
    assert_eq!(expected.len(), smoke_instances());
    let sb = Sandbox::new();
    let started = std::time::Instant::now();
    let (mut kills, mut audits, mut rounds) = (0, 0, 0);
    while rounds < 3 && started.elapsed().as_secs() < 90 {
        let store = sb.dir.path().join(format!("store-{rounds}"));
        let soak = soak_round(sb.dir.path(), &store, 4, 0x9e37_79b9_7f4a_7c15 + rounds as u64);
        let mut unique = soak.computed.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), soak.computed.len(), "an instance was computed twice: {:?}", soak.computed);
        assert_eq!(output_digests(&store), expected, "the soaked store differs from a quiet run");
        assert_eq!(std::fs::read_dir(store.join("staging")).unwrap().count(), 0);
        let verify = Command::new(BIN).args(["verify", "--store"]).arg(&store).output().unwrap();
        assert!(
            String::from_utf8_lossy(&verify.stdout)
                .contains(&format!("verified {n} instances in", n = smoke_instances()))
        );
        (kills, audits, rounds) = (kills + soak.kills, audits + soak.audits, rounds + 1);
    }
    assert!(kills >= 2, "only {kills} kills landed in {rounds} rounds");
    eprintln!(
        "soak: {rounds} rounds, {kills} kills, {audits} verify + gc rounds, {:.0} s",
        started.elapsed().as_secs_f64()
    );
}

fn rollout_digests(store: &Path) -> std::collections::BTreeMap<String, String> {
    let mut out = std::collections::BTreeMap::new();
    for entry in std::fs::read_dir(store.join("objects")).unwrap().flatten() {
        let manifest: serde_json::Value =
            serde_json::from_slice(&std::fs::read(entry.path().join("manifest.json")).unwrap()).unwrap();
        let identity = manifest["identity"].as_str().unwrap().to_string();
        if identity.starts_with("rollout[") {
            out.insert(identity, manifest["outputs_digest"].as_str().unwrap().to_string());
        }
    }
    out
}

/// The furthest step any unfinished rollout has checkpointed.
fn checkpointed_step(store: &Path) -> u64 {
    checkpoints(store).into_values().max().unwrap_or(0)
}

/// Each rollout checkpoint in the store: its resume directory -> the timestep it holds.
fn checkpoints(store: &Path) -> BTreeMap<String, u64> {
    let dirs = std::fs::read_dir(store.join("resume")).into_iter().flatten().flatten();
    dirs.filter_map(|d| {
        let state: serde_json::Value =
            serde_json::from_slice(&std::fs::read(d.path().join("state.json")).ok()?).ok()?;
        Some((d.file_name().to_string_lossy().into_owned(), state["position"]["timestep"].as_u64()?))
    })
    .collect()
}

#[test]
fn a_reproduce_killed_during_the_rollouts_resumes_them_and_ends_with_the_same_bytes() {
    let sb = Sandbox::new();
    let smoke = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../profiles/smoke.toml")).unwrap();
    let long =
        smoke.replace("total_steps = 400", "total_steps = 3000").replace("alphas = [0.1, 0.3]", "alphas = [0.3]");
    assert_ne!(smoke, long);
    let profile = sb.dir.path().join("long.toml");
    std::fs::write(&profile, long).unwrap();
    let reproduce = |store: &Path| {
        let mut cmd = Command::new(BIN);
        cmd.args(["reproduce", "--quiet", "--profile"])
            .arg(&profile)
            .arg("--store")
            .arg(store)
            .arg("--reports")
            .arg(sb.dir.path().join("reports"));
        cmd.env("MAKE_PAPER_CHECKPOINT_SECS", "0")
            .current_dir(sb.dir.path())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null());
        cmd
    };
    let mut child = reproduce(&sb.store()).spawn().unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(300);
    while checkpointed_step(&sb.store()) < 500 {
        assert!(child.try_wait().unwrap().is_none(), "the run ended before it was killed");
        assert!(std::time::Instant::now() < deadline, "no rollout checkpointed step 500");
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let killed_at = checkpointed_step(&sb.store());
    assert!(rollout_digests(&sb.store()).len() < 4, "every rollout had finished before the kill");

    assert!(reproduce(&sb.store()).status().unwrap().success());
    let logs: Vec<String> = std::fs::read_dir(sb.store().join("objects"))
        .unwrap()
        .flatten()
        .filter_map(|e| std::fs::read_to_string(e.path().join("log.txt")).ok())
        .collect();
    assert!(
        logs.iter().any(|l| l.contains(&format!("resumed from the checkpoint after step {killed_at}"))),
        "no rollout resumed from step {killed_at}"
    );
    assert_eq!(
        std::fs::read_dir(sb.store().join("resume")).unwrap().count(),
        0,
        "checkpoints of committed runs are left"
    );

    let uninterrupted = sb.dir.path().join("store2");
    let mut cmd = reproduce(&uninterrupted);
    cmd.env("MAKE_PAPER_CHECKPOINT_SECS", "3600");
    assert!(cmd.status().unwrap().success());
    let (resumed, whole) = (rollout_digests(&sb.store()), rollout_digests(&uninterrupted));
    assert_eq!(resumed.len(), 4, "{resumed:?}");
    assert_eq!(resumed, whole, "a resumed rollout differs from the uninterrupted one");
}

/// Waits until a rollout of this run is running (it writes its log under `resume/` as it
/// goes), then sends `signal` and returns the exit code and what the process printed.
fn stop_with(mut child: std::process::Child, store: &Path, signal: &str) -> (Option<i32>, String) {
    let started = std::time::SystemTime::now();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(300);
    let running = || {
        let dirs = std::fs::read_dir(store.join("resume")).into_iter().flatten().flatten();
        let files = dirs.flat_map(|d| std::fs::read_dir(d.path()).into_iter().flatten().flatten());
        files.filter_map(|f| f.metadata().ok()?.modified().ok()).any(|t| t >= started)
    };
    while !running() {
        assert!(child.try_wait().unwrap().is_none(), "the run ended before the {signal}");
        assert!(std::time::Instant::now() < deadline, "no instance started");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    // Some steps into the rollouts.
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let pid = child.id().to_string();
    assert!(Command::new("kill").args([&format!("-{signal}"), &pid]).status().unwrap().success());
    let out = child.wait_with_output().unwrap();
    (out.status.code(), String::from_utf8_lossy(&out.stderr).to_string())
}

#[test]
fn sigint_and_sigterm_stop_a_run_at_its_rollouts_checkpoints_and_the_rerun_continues_from_them() {
    let sb = Sandbox::new();
    let smoke = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../profiles/smoke.toml")).unwrap();
    let long =
        smoke.replace("total_steps = 400", "total_steps = 3000").replace("alphas = [0.1, 0.3]", "alphas = [0.3]");
    let profile = sb.dir.path().join("long.toml");
    std::fs::write(&profile, long).unwrap();
    let reproduce = || {
        let mut cmd = Command::new(BIN);
        cmd.args(["reproduce", "--profile"]).arg(&profile).arg("--store").arg(sb.store());
        cmd.arg("--reports").arg(sb.dir.path().join("reports"));
        // Checkpoints are never due: only a stop makes one.
        cmd.env("MAKE_PAPER_CHECKPOINT_SECS", "3600").current_dir(sb.dir.path());
        cmd.stdout(std::process::Stdio::null()).stderr(std::process::Stdio::piped());
        cmd
    };
    for (signal, code) in [("INT", 130), ("TERM", 143)] {
        let before = checkpoints(&sb.store());
        let (status, stderr) = stop_with(reproduce().spawn().unwrap(), &sb.store(), signal);
        assert_eq!(status, Some(code), "SIG{signal}: {stderr}");
        assert!(stderr.contains(&format!("stopped by SIG{signal}")), "{stderr}");
        assert!(stderr.contains("  stop  rollout[") && !stderr.contains("FAIL"), "{stderr}");
        // Some rollout checkpointed further than before (the global furthest may be a rollout that
        // has since finished and taken its checkpoint with it).
        let advanced = checkpoints(&sb.store()).into_iter().any(|(dir, t)| before.get(&dir).is_none_or(|&b| t > b));
        assert!(advanced, "no rollout checkpointed on SIG{signal}: {stderr}");
        assert_eq!(std::fs::read_dir(sb.store().join("staging")).unwrap().count(), 0, "staging left after SIG{signal}");
        assert!(!sb.dir.path().join("reports").exists(), "a report was written by a stopped run");
        sb.ok(&["verify"]);
    }
    let out = reproduce().output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let resumed = std::fs::read_dir(sb.store().join("objects"))
        .unwrap()
        .flatten()
        .filter_map(|e| std::fs::read_to_string(e.path().join("log.txt")).ok())
        .filter(|l| l.contains("resumed from the checkpoint after step"))
        .count();
    assert!(resumed >= 1, "no rollout continued from its checkpoint");
    assert_eq!(rollout_digests(&sb.store()).len(), 4);
}

#[test]
fn bench_eegnet_json_reports_epoch_time_and_inference_rate() {
    let sb = Sandbox::new();
    let out = sb.ok(&["bench", "eegnet", "--epochs", "96", "--batch-size", "32", "--json"]);
    let json: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(
        (json["epochs"].as_u64(), json["batch_size"].as_u64(), json["threads"].as_u64()),
        (Some(96), Some(32), Some(1)),
        "{json}"
    );
    assert!(
        json["train_epoch_s"].as_f64().unwrap() > 0.0 && json["inference_epochs_per_s"].as_f64().unwrap() > 0.0,
        "{json}"
    );
    let bad = sb.run(&["bench", "eegnet", "--threads", "0"]);
    assert!(
        !bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains("--threads"),
        "{}",
        String::from_utf8_lossy(&bad.stderr)
    );
}

/// The identities of `plan --json` with these arguments, and their statuses.
fn planned(sb: &Sandbox, args: &[&str]) -> Vec<(String, String)> {
    let mut full = vec!["plan", "--profile", "smoke", "--json"];
    full.extend_from_slice(args);
    let items: serde_json::Value = serde_json::from_str(&sb.ok(&full)).unwrap();
    items
        .as_array()
        .unwrap()
        .iter()
        .map(|i| (i["identity"].as_str().unwrap().to_string(), i["status"].as_str().unwrap().to_string()))
        .collect()
}

fn names(items: &[(String, String)]) -> Vec<&str> {
    items.iter().map(|(identity, _)| identity.as_str()).collect()
}

#[test]
fn plan_only_lists_the_matches_and_their_upstream_only() {
    let sb = Sandbox::new();
    // The sparse baseline reads no decoder: nothing upstream of it.
    assert_eq!(names(&planned(&sb, &["--only", "rollout[sparse/*]"])), ["rollout[sparse/seed1]"]);
    // One RLIHF run needs its subject's decoder, which trains on every subject's epochs.
    let one = planned(&sb, &["--only", "rollout[a0.3/s02/*]"]);
    let mut expected = vec!["decoder[s02]".to_string(), "rollout[a0.3/s02/seed1]".to_string()];
    for s in ["s02", "s03", "s04"] {
        expected.extend([format!("dataset[{s}]"), format!("preprocess[{s}]")]);
    }
    let mut got = names(&one);
    got.sort();
    expected.sort();
    assert_eq!(got, expected);
    // Several patterns (a stage, a glob, a key prefix) are a union, in the graph's order.
    let key = planned(&sb, &[]).iter().position(|(i, _)| i == "metrics[sparse/seed1]").unwrap();
    let plan: serde_json::Value = serde_json::from_str(&sb.ok(&["plan", "--profile", "smoke", "--json"])).unwrap();
    let prefix = plan[key]["key"].as_str().unwrap()[..10].to_string();
    let union = planned(&sb, &["--only", "dataset", "preprocess[s0?]", "--only", &prefix]);
    assert_eq!(
        names(&union),
        [
            "dataset[s02]",
            "preprocess[s02]",
            "dataset[s03]",
            "preprocess[s03]",
            "dataset[s04]",
            "preprocess[s04]",
            "rollout[sparse/seed1]",
            "metrics[sparse/seed1]"
        ]
    );
    let text = sb.ok(&["plan", "--profile", "smoke", "--only", "rollout[sparse/*]"]);
    assert!(text.starts_with("profile smoke (--only rollout[sparse/*]): 1 instances, 0 cached, 1 to run"), "{text}");
}

#[test]
fn reproduce_only_computes_what_the_match_needs_and_nothing_else() {
    let sb = Sandbox::new();
    let out = sb.run(&["reproduce", "--profile", "smoke", "--only", "decoder[s02]"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains(&format!("--only selects 7 of {n} instances, 0 cached, 7 to run", n = smoke_instances())),
        "{stderr}"
    );
    assert!(stderr.contains("no report written"), "{stderr}");
    assert_eq!(ran_count(&out.stderr), 7);
    assert!(!sb.dir.path().join("reports").exists(), "--only without `report` wrote reports/");
    let status = sb.ok(&["status", "--profile", "smoke", "--json"]);
    let status: serde_json::Value = serde_json::from_str(&status).unwrap();
    // `status` lists the stages in the graph's order, which puts a map right after its input.
    let done: std::collections::BTreeMap<String, (u64, u64)> = status["stages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| {
            (l["stage"].as_str().unwrap().to_string(), (l["done"].as_u64().unwrap(), l["to_run"].as_u64().unwrap()))
        })
        .collect();
    let needed = [("dataset", 3), ("preprocess", 3), ("decoder", 1)];
    let expected: std::collections::BTreeMap<String, (u64, u64)> = smoke_counts()
        .into_iter()
        .map(|(stage, n)| {
            let done = needed.iter().find(|(s, _)| *s == stage).map_or(0, |(_, d)| *d);
            (stage, (done, n - done))
        })
        .collect();
    assert_eq!(done, expected);
    // The rest is still to run, and the same pattern again finds it all cached.
    let plan = planned(&sb, &[]);
    let cached: Vec<&str> = plan.iter().filter(|(_, s)| s == "cached").map(|(i, _)| i.as_str()).collect();
    assert_eq!(
        cached,
        [
            "dataset[s02]",
            "preprocess[s02]",
            "dataset[s03]",
            "preprocess[s03]",
            "dataset[s04]",
            "preprocess[s04]",
            "decoder[s02]"
        ]
    );
    let again = sb.run(&["reproduce", "--profile", "smoke", "--only", "decoder[s02]"]);
    assert_eq!(ran_count(&again.stderr), 0);
}

#[test]
fn reproduce_only_report_builds_a_partial_report_naming_the_missing_runs() {
    let sb = Sandbox::new();
    let plan = planned(&sb, &["--only", "metrics[sparse/*]", "report"]);
    assert_eq!(names(&plan), ["rollout[sparse/seed1]", "metrics[sparse/seed1]", "report[smoke]"]);
    let text = sb.ok(&["plan", "--profile", "smoke", "--only", "metrics[sparse/*]", "report"]);
    assert!(text.contains("partial: 9 of its 10 inputs neither cached nor selected"), "{text}");
    let out =
        sb.run(&["reproduce", "--profile", "smoke", "--only", "metrics[sparse/*]", "report", "--reports", "partial"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert_eq!(ran_count(&out.stderr), 2);
    assert!(stderr.contains("a partial report, 9 inputs missing"), "{stderr}");
    let report = std::fs::read_to_string(sb.dir.path().join("partial/REPORT.md")).unwrap();
    assert!(
        report.contains("Missing") && report.contains("metrics[a0.3/s04/seed1]") && report.contains("decoder[s03]"),
        "{report}"
    );
    // Not cached: a report with gaps is never a result.
    let status = sb.ok(&["status", "--profile", "smoke"]);
    assert!(status.contains(&format!("2/{n} instances done", n = smoke_instances())), "{status}");
}

#[test]
fn a_pattern_that_matches_nothing_exits_2_naming_it_and_the_closest() {
    let sb = Sandbox::new();
    for args in [&["plan", "--only", "decoder[s99]"][..], &["reproduce", "--only", "rollout[sparse/*]", "decoder[s99]"]]
    {
        let mut args = args.to_vec();
        args.extend(["--profile", "smoke"]);
        let out = sb.run(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(
                "--only: `decoder[s99]` matches no instance; the closest: decoder[s02], decoder[s03], decoder[s04]"
            ),
            "{err}"
        );
    }
    assert!(
        !sb.store().join("objects").read_dir().map(|mut d| d.next().is_some()).unwrap_or(false),
        "a refused run computed something"
    );
    // Help wraps at the terminal's width: compare words, not lines.
    let help = sb.ok(&["reproduce", "--help"]).split_whitespace().collect::<Vec<_>>().join(" ");
    for words in [
        "--only <PATTERN>...",
        "rollout[a0.3/s02/*]",
        "brackets are literal",
        "a key prefix",
        "make-paper plan --only 'rollout[sparse/*]'",
    ] {
        assert!(help.contains(words), "{words} not in {help}");
    }
}
