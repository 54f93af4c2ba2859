//! The engine's promises, tested with small stages: keys, caching, atomic commits, locking,
//! failure isolation and verification.

mod common;

use std::collections::HashSet;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::*;
use engine::{Decision, Graph, Outcome, RunOptions, Stage, Store, plan, run_local};
use serde_json::json;

fn opts(jobs: usize) -> RunOptions {
    RunOptions { jobs, ..RunOptions::default() }
}

fn run(graph: &Graph, store: &Store, jobs: usize) -> engine::RunReport {
    let p = plan(graph, store).unwrap();
    run_local(graph, &p, store, &opts(jobs)).unwrap()
}

fn keys(g: &Graph) -> Vec<String> {
    g.nodes().iter().map(|n| n.key.to_hex()).collect()
}

fn versioned(name: &str, version: &str) -> Arc<dyn Stage> {
    Arc::new(Echo { name: name.into(), version: version.into(), behaviour: Behaviour::Normal, journal: None })
}

#[test]
fn key_changes_exactly_when_params_inputs_or_code_change() {
    let base = keys(&diamond(echo("src"), echo("a"), echo("b"), 1));
    // Same description, built again: same keys.
    assert_eq!(base, keys(&diamond(echo("src"), echo("a"), echo("b"), 1)));
    // A parameter of the source: it and everything downstream change.
    let seed2 = keys(&diamond(echo("src"), echo("a"), echo("b"), 2));
    assert!(base.iter().zip(&seed2).all(|(a, b)| a != b));
    // The code of `a`: both a instances and b change, the source does not.
    let code = keys(&diamond(echo("src"), versioned("a", "v2"), echo("b"), 1));
    assert_eq!(base[0], code[0]);
    assert!(base[1..].iter().zip(&code[1..]).all(|(a, b)| a != b));
    // The code of `b` only: only b changes.
    let code_b = keys(&diamond(echo("src"), echo("a"), versioned("b", "v2"), 1));
    assert_eq!(base[..3], code_b[..3]);
    assert_ne!(base[3], code_b[3]);
    // The explicit version alone changes the key too.
    struct Bumped;
    impl Stage for Bumped {
        fn name(&self) -> &str {
            "b"
        }
        fn code_version(&self) -> engine::CodeVersion {
            engine::CodeVersion::new("v1", 2)
        }
        fn run(&self, _: &engine::RunContext) -> Result<(), engine::StageFailure> {
            Ok(())
        }
    }
    let bumped = keys(&diamond(echo("src"), echo("a"), Arc::new(Bumped), 1));
    assert_eq!(base[..3], bumped[..3]);
    assert_ne!(base[3], bumped[3]);
}

#[test]
fn key_ignores_parameter_order_and_input_order() {
    let s = echo("src");
    let a = echo("a");
    let mut g1 = Graph::new();
    let x = g1.add(spec(&s, "x", json!({"p": 1, "q": [1.5, 2]}), vec![])).unwrap();
    let y = g1.add(spec(&s, "y", json!({}), vec![])).unwrap();
    let k1 = g1.add(spec(&a, "", json!({}), vec![("l", x), ("r", y)])).unwrap();
    let mut g2 = Graph::new();
    let x = g2.add(spec(&s, "x", json!({"q": [1.5, 2], "p": 1}), vec![])).unwrap();
    let y = g2.add(spec(&s, "y", json!({}), vec![])).unwrap();
    let k2 = g2.add(spec(&a, "", json!({}), vec![("r", y), ("l", x)])).unwrap();
    assert_eq!(g1.node(k1).key, g2.node(k2).key);
    // Swapping which upstream plays which role is a different instance.
    let mut g3 = Graph::new();
    let x = g3.add(spec(&s, "x", json!({"p": 1, "q": [1.5, 2]}), vec![])).unwrap();
    let y = g3.add(spec(&s, "y", json!({}), vec![])).unwrap();
    let k3 = g3.add(spec(&a, "", json!({}), vec![("l", y), ("r", x)])).unwrap();
    assert_ne!(g1.node(k1).key, g3.node(k3).key);
}

#[test]
fn rerun_of_a_finished_plan_executes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path().join("store")).unwrap();
    let journal = dir.path().join("journal");
    let stage = |name: &str| -> Arc<dyn Stage> {
        Arc::new(Echo {
            name: name.into(),
            version: "v1".into(),
            behaviour: Behaviour::Normal,
            journal: Some(journal.clone()),
        })
    };
    let g = diamond(stage("src"), stage("a"), stage("b"), 1);
    let first = run(&g, &store, 2);
    assert!(first.succeeded());
    assert_eq!(first.ran(), 4);
    let second_plan = plan(&g, &store).unwrap();
    assert!(second_plan.iter().all(|p| p.status == Decision::Cached));
    let second = run(&g, &store, 2);
    assert_eq!(second.ran(), 0);
    assert_eq!(journal_lines(&journal).len(), 4);
    // The output of b holds what both inputs wrote: inputs were wired by role.
    let b = g.by_identity("b").unwrap();
    let text = std::fs::read_to_string(store.out_dir(&b.key).join("out.txt")).unwrap();
    assert!(text.contains("left: a[x]") && text.contains("right: a[y]"), "{text}");
}

#[test]
fn plan_says_which_part_of_the_key_changed() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path()).unwrap();
    run(&diamond(echo("src"), echo("a"), echo("b"), 1), &store, 1);
    let p = plan(&diamond(echo("src"), versioned("a", "v2"), echo("b"), 1), &store).unwrap();
    let reason = |id: &str| p.iter().find(|i| i.identity == id).unwrap().reason.clone();
    assert_eq!(p[0].status, Decision::Cached);
    assert!(reason("a[x]").starts_with("code changed"), "{}", reason("a[x]"));
    assert_eq!(reason("b"), "input left (a[x]) changed; input right (a[y]) changed");
    let p = plan(&diamond(echo("src"), echo("a"), echo("b"), 7), &store).unwrap();
    assert_eq!(p[0].reason, "parameter seed: 1 -> 7");
}

#[test]
fn a_failure_stops_only_its_dependents() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path()).unwrap();
    for behaviour in [Behaviour::Fail, Behaviour::Panic] {
        let src = echo("src");
        let ok = echo("ok");
        let bad: Arc<dyn Stage> =
            Arc::new(Echo { name: "bad".into(), version: "v1".into(), behaviour: behaviour.clone(), journal: None });
        let after = echo("after");
        let mut g = Graph::new();
        let s = g.add(spec(&src, "", json!({}), vec![])).unwrap();
        let b = g.add(spec(&bad, "", json!({}), vec![("src", s)])).unwrap();
        g.add(spec(&ok, "", json!({}), vec![("src", s)])).unwrap();
        g.add(spec(&after, "", json!({}), vec![("in", b)])).unwrap();
        let report = run(&g, &store, 2);
        let outcome = |id: &str| report.outcomes.iter().find(|(i, _)| i == id).unwrap().1.clone();
        assert!(matches!(outcome("ok"), Outcome::Ran { .. } | Outcome::Cached));
        match outcome("bad") {
            Outcome::Failed { error, log } => {
                assert!(error.contains("told to"), "{error}");
                assert!(std::fs::read_to_string(log).unwrap().contains("writing"));
            }
            other => panic!("bad: {other:?}"),
        }
        assert_eq!(outcome("after"), Outcome::Skipped { failed_input: "bad".into() });
        assert_eq!(report.failures().len(), 2);
        assert!(store.is_committed(&g.by_identity("ok").unwrap().key));
        assert!(!store.is_committed(&g.by_identity("bad").unwrap().key));
        let p = plan(&g, &store).unwrap();
        assert!(p.iter().find(|i| i.identity == "bad").unwrap().reason.starts_with("failed last time"));
        assert_eq!(std::fs::read_dir(store.root().join("staging")).unwrap().count(), 0);
    }
}

#[test]
fn verify_catches_one_flipped_byte_and_an_extra_file() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path()).unwrap();
    let g = diamond(echo("src"), echo("a"), echo("b"), 1);
    run(&g, &store, 2);
    assert_eq!(store.verify().unwrap(), (4, vec![]));
    let target = g.by_identity("a[y]").unwrap();
    let file = store.out_dir(&target.key).join("out.txt");
    let mut bytes = std::fs::read(&file).unwrap();
    bytes[3] ^= 0x01;
    std::fs::write(&file, &bytes).unwrap();
    let (checked, problems) = store.verify().unwrap();
    assert_eq!(checked, 4);
    assert_eq!(problems.len(), 1);
    assert_eq!(problems[0].identity, "a[y]");
    assert_eq!(problems[0].path, "out.txt");
    assert!(problems[0].problem.starts_with("content changed"));
    std::fs::write(store.out_dir(&g.nodes()[0].key).join("stray"), "x").unwrap();
    assert_eq!(store.verify().unwrap().1.len(), 2);
}

#[test]
fn a_corrupt_input_fails_its_reader_by_name_and_quarantine_lets_it_be_recomputed() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path()).unwrap();
    let g = diamond(echo("src"), echo("a"), echo("b"), 1);
    run(&g, &store, 2);
    let (src, b) = (g.nodes()[0].key, g.by_identity("b").unwrap().key);
    let original = store.manifest(&src).unwrap().outputs_digest;
    let file = store.out_dir(&src).join("out.txt");
    let mut bytes = std::fs::read(&file).unwrap();
    bytes[0] ^= 0x01;
    std::fs::write(&file, &bytes).unwrap();
    // a reader of the damaged instance runs again: it refuses the input instead of reading it
    std::fs::remove_dir_all(store.instance_dir(&g.by_identity("a[x]").unwrap().key)).unwrap();
    let report = run(&g, &store, 1);
    let failed = report.outcomes.iter().find(|(id, _)| id == "a[x]").unwrap();
    match &failed.1 {
        Outcome::Failed { error, .. } => {
            assert!(error.starts_with("input src out.txt is corrupt (content changed: blake3 "), "{error}")
        }
        other => panic!("{other:?}"),
    }
    assert!(store.is_committed(&b), "what is cached downstream stays");
    let moved = store.quarantine(&src).unwrap();
    assert!(moved.join("out/out.txt").is_file() && !store.is_committed(&src));
    let report = run(&g, &store, 1);
    assert!(report.succeeded());
    assert_eq!(store.manifest(&src).unwrap().outputs_digest, original);
    assert_eq!(store.verify().unwrap().1, vec![]);
}

#[test]
fn a_dead_attempts_staging_directory_goes_when_its_key_runs_again() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path()).unwrap();
    let g = diamond(echo("src"), echo("a"), echo("b"), 1);
    let key = g.nodes()[0].key;
    let dead = store.root().join("staging").join(format!("{}.999999.0", key.to_hex()));
    std::fs::create_dir_all(dead.join("out")).unwrap();
    // held, as when another live process runs the key: `clean_stale` leaves it alone...
    let lock = store.lock_instance(&key).unwrap();
    assert_eq!(store.clean_stale().unwrap(), 0);
    // ...but whoever holds the lock knows it is a dead attempt's
    let staging = store.begin(&key).unwrap();
    assert!(!dead.exists() && staging.dir.exists());
    drop(lock);
}

#[test]
fn the_stage_graph_draws_every_stage_and_role_edge_in_mermaid_and_dot() {
    use engine::dag::{StageEdge, StageNode};
    let node = |name: &str, instances| StageNode { name: name.into(), instances };
    let edge = |from: &str, to: &str, role: &str, count| StageEdge {
        from: from.into(),
        to: to.into(),
        role: role.into(),
        count,
    };
    let dag = engine::StageGraph {
        stages: vec![node("src", 1), node("a", 2), node("b", 1)],
        edges: vec![edge("src", "a", "src", 2), edge("a", "b", "left", 1)],
    };
    let mermaid = dag.to_mermaid();
    assert!(mermaid.starts_with("flowchart LR\n"), "{mermaid}");
    assert!(mermaid.contains("  a[\"a x2\"]\n") && mermaid.contains("  src -->|\"src (2)\"| a\n"), "{mermaid}");
    let dot = dag.to_dot();
    assert!(dot.contains("\"a\" -> \"b\" [label=\"left (1)\"];"), "{dot}");
}

#[test]
fn plan_flags_a_cached_instance_whose_outputs_are_missing_or_resized() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path()).unwrap();
    let g = diamond(echo("src"), echo("a"), echo("b"), 1);
    run(&g, &store, 2);
    let reason = |id: &str| plan(&g, &store).unwrap().into_iter().find(|i| i.identity == id).unwrap().reason;
    assert_eq!(reason("a[y]"), "cached");
    let file = store.out_dir(&g.by_identity("a[y]").unwrap().key).join("out.txt");
    let bytes = std::fs::read(&file).unwrap();
    std::fs::write(&file, [&bytes[..], b"!"].concat()).unwrap();
    let r = reason("a[y]");
    assert!(
        r.contains("DAMAGED")
            && r.contains(&format!("out.txt is {} bytes, its manifest says {}", bytes.len() + 1, bytes.len())),
        "{r}"
    );
    std::fs::remove_file(&file).unwrap();
    assert!(reason("a[y]").contains("out.txt is missing"));
    assert_eq!(reason("a[x]"), "cached");
}

#[test]
fn manifest_records_inputs_outputs_and_seeds() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path()).unwrap();
    let mut g = diamond(echo("src"), echo("a"), echo("b"), 1);
    let last = echo("seeded");
    let mut s = spec(&last, "", json!({"seed": 5}), vec![("in", engine::NodeId(3))]);
    s.seeds.insert("init".into(), 5);
    g.add(s).unwrap();
    run(&g, &store, 1);
    let node = g.by_identity("seeded").unwrap();
    let m = store.manifest(&node.key).unwrap();
    assert_eq!(m.key, node.key);
    assert_eq!(m.seeds.get("init"), Some(&5));
    assert_eq!(m.inputs.len(), 1);
    let upstream = store.manifest(&g.by_identity("b").unwrap().key).unwrap();
    assert_eq!(m.inputs[0].outputs_digest, upstream.outputs_digest);
    assert_eq!(m.outputs.len(), 1);
    assert_eq!(m.outputs[0].size, std::fs::metadata(store.out_dir(&node.key).join("out.txt")).unwrap().len());
}

#[test]
fn gc_keeps_what_is_reachable() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path()).unwrap();
    let g1 = diamond(echo("src"), echo("a"), echo("b"), 1);
    let g2 = diamond(echo("src"), echo("a"), echo("b"), 2);
    run(&g1, &store, 2);
    run(&g2, &store, 2);
    let keep: HashSet<_> = g1.nodes().iter().map(|n| n.key).collect();
    let dry = store.gc(&keep, true).unwrap();
    assert_eq!(dry.len(), 4);
    assert_eq!(store.keys().unwrap().len(), 8);
    let removed = store.gc(&keep, false).unwrap();
    assert_eq!(removed.len(), 4);
    assert_eq!(store.keys().unwrap().into_iter().collect::<HashSet<_>>(), keep);
}

// ---- crash and concurrency: these run this test binary again as a child process ----

const CHILD: &str = "ENGINE_TEST_CHILD";

/// The child's graph: a slow source and two quick consumers. `hang` makes the source stop
/// halfway through writing; the key is the same either way.
fn child_graph(journal: &std::path::Path, hang: bool) -> Graph {
    let behaviour = if hang { Behaviour::Hang } else { Behaviour::Normal };
    let mk = |name: &str, behaviour: Behaviour| -> Arc<dyn Stage> {
        Arc::new(Echo { name: name.into(), version: "v1".into(), behaviour, journal: Some(journal.to_path_buf()) })
    };
    diamond(mk("src", behaviour), mk("a", Behaviour::Normal), mk("b", Behaviour::Normal), 1)
}

/// Entry point of the child process; a no-op in the normal test run.
#[test]
fn child_process_entry() {
    let Ok(mode) = std::env::var(CHILD) else { return };
    let store_dir = std::env::var("ENGINE_TEST_STORE").unwrap();
    let journal = std::path::PathBuf::from(std::env::var("ENGINE_TEST_JOURNAL").unwrap());
    let store = Store::open(store_dir).unwrap();
    let report = run(&child_graph(&journal, mode == "hang"), &store, 2);
    assert!(report.succeeded());
}

fn spawn_child(mode: &str, store: &std::path::Path, journal: &std::path::Path) -> std::process::Child {
    Command::new(std::env::current_exe().unwrap())
        .args(["child_process_entry", "--exact", "--nocapture", "--test-threads=1"])
        .env(CHILD, mode)
        .env("ENGINE_TEST_STORE", store)
        .env("ENGINE_TEST_JOURNAL", journal)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

#[test]
fn sigkill_in_the_middle_of_a_stage_leaves_no_partial_instance() {
    let dir = tempfile::tempdir().unwrap();
    let store_dir = dir.path().join("store");
    let journal = dir.path().join("journal");
    let mut child = spawn_child("hang", &store_dir, &journal);
    // Wait until the source stage has written half of its output into staging.
    let deadline = Instant::now() + Duration::from_secs(60);
    let partial = loop {
        let found = std::fs::read_dir(store_dir.join("staging"))
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| e.path().join("out/partial.txt"))
            .find(|p| p.exists());
        if let Some(p) = found {
            break p;
        }
        assert!(Instant::now() < deadline, "the child never started its stage");
        std::thread::sleep(Duration::from_millis(20));
    };
    child.kill().unwrap(); // SIGKILL on Unix
    child.wait().unwrap();
    let store = Store::open(&store_dir).unwrap();
    assert!(store.keys().unwrap().is_empty(), "nothing may be committed by a killed run");
    assert!(partial.exists(), "the leftover is there until the next run cleans it");
    let g = child_graph(&journal, false);
    let report = run(&g, &store, 2);
    assert!(report.succeeded());
    assert_eq!(report.ran(), 4);
    assert!(!partial.exists());
    assert_eq!(std::fs::read_dir(store_dir.join("staging")).unwrap().count(), 0);
    assert_eq!(store.verify().unwrap(), (4, vec![]));
    let src = store.out_dir(&g.nodes()[0].key);
    assert!(!src.join("partial.txt").exists());
}

#[test]
fn two_concurrent_runs_produce_one_copy_of_each_instance() {
    let dir = tempfile::tempdir().unwrap();
    let store_dir = dir.path().join("store");
    let journal = dir.path().join("journal");
    let children: Vec<_> = (0..2).map(|_| spawn_child("run", &store_dir, &journal)).collect();
    for mut child in children {
        assert!(child.wait().unwrap().success());
    }
    let mut ran = journal_lines(&journal);
    ran.sort();
    assert_eq!(ran, vec!["a[x]", "a[y]", "b", "src"], "each instance runs exactly once across both processes");
    let store = Store::open(&store_dir).unwrap();
    assert_eq!(store.keys().unwrap().len(), 4);
    assert_eq!(store.verify().unwrap().1, vec![]);
}

#[test]
fn manifests_validate_against_the_schema() {
    let schema_path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../schemas/manifest.schema.json");
    let schema: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(schema_path).unwrap()).unwrap();
    let mut schemas = boon::Schemas::new();
    let mut compiler = boon::Compiler::new();
    compiler.add_resource("manifest.schema.json", schema).unwrap();
    let index = compiler.compile("manifest.schema.json", &mut schemas).unwrap();

    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path()).unwrap();
    let g = diamond(echo("src"), echo("a"), echo("b"), 1);
    run(&g, &store, 2);
    for key in store.keys().unwrap() {
        let text = std::fs::read_to_string(store.instance_dir(&key).join("manifest.json")).unwrap();
        let value: serde_json::Value = serde_json::from_str(&text).unwrap();
        if let Err(e) = schemas.validate(&value, index) {
            panic!("manifest of {key} does not match the schema: {e}");
        }
        // And the schema is strict enough to reject a manifest missing its outputs.
        let mut broken = value.clone();
        broken.as_object_mut().unwrap().remove("outputs");
        assert!(schemas.validate(&broken, index).is_err());
        // A code version with a platform and its parts (what make-paper's stages record).
        let mut full = value.clone();
        full["code_version"]["platform"] = json!("x86_64-avx512");
        full["code_version"]["parts"] =
            json!({"pipeline/agent/src/sac.rs": "0123456789abcdef", "dependency rand": "0.10.0"});
        if let Err(e) = schemas.validate(&full, index) {
            panic!("a manifest with code parts does not match the schema: {e}");
        }
        full["code_version"]["parts"] = json!({"pipeline/agent/src/sac.rs": 1});
        assert!(schemas.validate(&full, index).is_err());
    }
}

#[test]
fn external_digest_uses_the_stat_cache_and_notices_changes() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path().join("store")).unwrap();
    let file = dir.path().join("rec.set");
    std::fs::write(&file, b"first").unwrap();
    let first = store.external_digest(&file).unwrap();
    assert_eq!(first, engine::Digest::of_bytes(b"first"));
    assert_eq!(store.external_digest(&file).unwrap(), first);
    assert!(std::fs::read_to_string(store.root().join("statcache.json")).unwrap().contains("rec.set"));
    std::thread::sleep(Duration::from_millis(20));
    std::fs::write(&file, b"second, longer").unwrap();
    assert_eq!(store.external_digest(&file).unwrap(), engine::Digest::of_bytes(b"second, longer"));
}

/// Writes the time of day: a stage that breaks the determinism promise, for replay to catch.
struct Clock;
impl Stage for Clock {
    fn name(&self) -> &str {
        "clock"
    }
    fn code_version(&self) -> engine::CodeVersion {
        engine::CodeVersion::new("v1", 1)
    }
    fn run(&self, ctx: &engine::RunContext) -> Result<(), engine::StageFailure> {
        let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH)?.as_nanos();
        std::fs::write(ctx.out_dir().join("same.txt"), "constant")?;
        std::fs::write(ctx.out_dir().join("now.txt"), now.to_string())?;
        Ok(())
    }
}

#[test]
fn replay_finds_deterministic_stages_identical_and_catches_a_nondeterministic_one() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path().join("store")).unwrap();
    let mut g = diamond(echo("src"), echo("a"), echo("b"), 1);
    let clock: Arc<dyn Stage> = Arc::new(Clock);
    g.add(spec(&clock, "", json!({}), vec![("in", engine::NodeId(3))])).unwrap();
    run(&g, &store, 2);
    for node in &g.nodes()[..4] {
        let manifest = store.manifest(&node.key).unwrap();
        let result = engine::replay(node.stage.as_ref(), &manifest, &store, &dir.path().join("scratch")).unwrap();
        assert!(result.identical(), "{}: {:?}", node.identity, result.differences);
        assert!(!result.code_changed);
        assert_eq!(result.files_compared, 1);
    }
    let node = g.by_identity("clock").unwrap();
    let manifest = store.manifest(&node.key).unwrap();
    std::thread::sleep(Duration::from_millis(2));
    let result = engine::replay(&Clock, &manifest, &store, &dir.path().join("scratch")).unwrap();
    assert!(!result.identical());
    assert_eq!(result.files_compared, 2);
    assert_eq!(result.differences.len(), 1);
    assert_eq!(result.differences[0].path, "now.txt");
    assert_eq!(result.differences[0].difference, engine::FileDifference::Changed);
    // A replay with edited code says so.
    let edited = versioned("a", "v2");
    let a = g.by_identity("a[x]").unwrap();
    let result =
        engine::replay(edited.as_ref(), &store.manifest(&a.key).unwrap(), &store, &dir.path().join("s2")).unwrap();
    assert!(result.code_changed && result.identical());
}

#[test]
fn diff_of_two_stores_names_exactly_the_instances_downstream_of_a_changed_parameter() {
    let dir = tempfile::tempdir().unwrap();
    let store_a = Store::open(dir.path().join("a")).unwrap();
    let store_b = Store::open(dir.path().join("b")).unwrap();
    // Change a parameter of a[y] only: b reads it, a[x] and src do not.
    let build = |which_y: &str| {
        let (s, a, b) = (echo("src"), echo("a"), echo("b"));
        let mut g = Graph::new();
        let src = g.add(spec(&s, "", json!({"seed": 1}), vec![])).unwrap();
        let x = g.add(spec(&a, "x", json!({"which": "x"}), vec![("src", src)])).unwrap();
        let y = g.add(spec(&a, "y", json!({"which": which_y}), vec![("src", src)])).unwrap();
        g.add(spec(&b, "", json!({}), vec![("left", x), ("right", y)])).unwrap();
        g
    };
    run(&build("y"), &store_a, 2);
    run(&build("y2"), &store_b, 2);
    let entries =
        engine::diff(&engine::instances_of_store(&store_a).unwrap(), &engine::instances_of_store(&store_b).unwrap());
    let named: Vec<&str> = entries.iter().map(|e| e.identity()).collect();
    assert_eq!(named, vec!["a[y]", "b"]);
    match &entries[0] {
        engine::DiffEntry::Changed { parts, changes, .. } => {
            assert_eq!(parts, &vec!["params"]);
            assert_eq!(changes[0].to_string(), r#"parameter which: "y" -> "y2""#);
        }
        other => panic!("{other:?}"),
    }
    match &entries[1] {
        engine::DiffEntry::Changed { parts, .. } => assert_eq!(parts, &vec!["inputs"]),
        other => panic!("{other:?}"),
    }
}

/// Fails on its first attempt after leaving a note in its resume directory; the second
/// attempt finds the note.
struct Resumable;
impl Stage for Resumable {
    fn name(&self) -> &str {
        "resumable"
    }
    fn code_version(&self) -> engine::CodeVersion {
        engine::CodeVersion::new("v1", 1)
    }
    fn run(&self, ctx: &engine::RunContext) -> Result<(), engine::StageFailure> {
        let dir = ctx.resume_dir().ok_or("no resume dir")?;
        std::fs::create_dir_all(dir).map_err(|e| e.to_string())?;
        let note = dir.join("attempts");
        let attempts = std::fs::read_to_string(&note).map(|s| s.len()).unwrap_or(0) + 1;
        std::fs::write(&note, "x".repeat(attempts)).map_err(|e| e.to_string())?;
        if attempts == 1 {
            return Err("first attempt dies".into());
        }
        std::fs::write(ctx.out_dir().join("out.txt"), format!("attempt {attempts}")).map_err(|e| e.to_string())?;
        Ok(())
    }
}

#[test]
fn a_stage_resume_dir_outlives_a_failed_attempt_and_goes_on_commit_or_gc() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path()).unwrap();
    let stage: Arc<dyn Stage> = Arc::new(Resumable);
    let mut g = Graph::new();
    g.add(spec(&stage, "", json!({}), vec![])).unwrap();
    let key = g.nodes()[0].key;
    assert!(!run(&g, &store, 1).succeeded());
    assert!(store.resume_dir(&key).join("attempts").is_file(), "the failed attempt's checkpoint is gone");
    let reason = &plan(&g, &store).unwrap()[0].reason;
    assert!(
        reason.starts_with("interrupted, continues from its checkpoint (failed last time: first attempt dies"),
        "{reason}"
    );
    assert!(run(&g, &store, 1).succeeded());
    assert_eq!(std::fs::read_to_string(store.out_dir(&key).join("out.txt")).unwrap(), "attempt 2");
    assert!(!store.resume_dir(&key).exists(), "a committed instance keeps its checkpoint");

    let mut other = Graph::new();
    other.add(spec(&stage, "", json!({ "n": 2 }), vec![])).unwrap();
    assert!(!run(&other, &store, 1).succeeded());
    let orphan = store.resume_dir(&other.nodes()[0].key);
    assert!(orphan.exists());
    let removed = store.gc(&HashSet::from([key]), false).unwrap();
    assert!(removed.iter().any(|e| e.key == other.nodes()[0].key.to_hex()), "{removed:?}");
    assert!(!orphan.exists());
    assert!(store.is_committed(&key));
}

/// Two diamonds side by side (p -> q[x], q[y] -> r, and u -> v), to tell a closure from the whole.
fn two_components(journal: &std::path::Path) -> Graph {
    let stage = |name: &str| -> Arc<dyn Stage> {
        Arc::new(Echo {
            name: name.into(),
            version: "v1".into(),
            behaviour: Behaviour::Normal,
            journal: Some(journal.to_path_buf()),
        })
    };
    let (p, q, r, u, v) = (stage("p"), stage("q"), stage("r"), stage("u"), stage("v"));
    let mut g = Graph::new();
    let root = g.add(spec(&p, "", json!({}), vec![])).unwrap();
    let other = g.add(spec(&u, "", json!({}), vec![])).unwrap();
    let x = g.add(spec(&q, "x", json!({"which": "x"}), vec![("src", root)])).unwrap();
    let y = g.add(spec(&q, "y", json!({"which": "y"}), vec![("src", root)])).unwrap();
    g.add(spec(&v, "", json!({}), vec![("src", other)])).unwrap();
    g.add(spec(&r, "", json!({}), vec![("left", x), ("right", y)])).unwrap();
    g
}

fn identities(g: &Graph, ids: &[engine::NodeId]) -> Vec<String> {
    ids.iter().map(|id| g.node(*id).identity.clone()).collect()
}

#[test]
fn upstream_closure_holds_the_roots_and_all_they_read_and_nothing_else() {
    let dir = tempfile::tempdir().unwrap();
    let g = two_components(&dir.path().join("journal"));
    let id = |name: &str| g.by_identity(name).unwrap().id;
    assert_eq!(identities(&g, &g.upstream_closure(&[id("r")]).unwrap()), ["p", "q[x]", "q[y]", "r"]);
    assert_eq!(identities(&g, &g.upstream_closure(&[id("q[y]")]).unwrap()), ["p", "q[y]"]);
    // A union, in topological order whatever the order of the roots; a source is its own closure.
    assert_eq!(identities(&g, &g.upstream_closure(&[id("v"), id("q[x]")]).unwrap()), ["p", "u", "q[x]", "v"]);
    assert_eq!(identities(&g, &g.upstream_closure(&[id("u")]).unwrap()), ["u"]);
    assert!(g.upstream_closure(&[]).unwrap().is_empty());
    let foreign = engine::NodeId(g.len());
    assert!(matches!(g.upstream_closure(&[foreign]), Err(engine::EngineError::NoSuchNode { .. })));
}

#[test]
fn a_graph_needed_by_some_roots_runs_only_them_and_commits_the_same_keys() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path().join("store")).unwrap();
    let journal = dir.path().join("journal");
    let g = two_components(&journal);
    let sub = g.needed_by(&[g.by_identity("q[y]").unwrap().id]).unwrap();
    let names: Vec<&str> = sub.nodes().iter().map(|n| n.identity.as_str()).collect();
    assert_eq!(names, ["p", "q[y]"]);
    for node in sub.nodes() {
        assert_eq!(node.key, g.by_identity(&node.identity).unwrap().key, "{} changed key", node.identity);
    }
    assert!(run(&sub, &store, 2).succeeded());
    let mut ran = journal_lines(&journal);
    ran.sort();
    assert_eq!(ran, ["p", "q[y]"]);
    // The whole graph then finds those two cached and runs the other four.
    let p = plan(&g, &store).unwrap();
    let cached: Vec<&str> = p.iter().filter(|i| i.status == Decision::Cached).map(|i| i.identity.as_str()).collect();
    assert_eq!(cached, ["p", "q[y]"]);
    assert_eq!(run(&g, &store, 2).ran(), 4);
}

#[test]
fn select_takes_stage_names_globs_and_key_prefixes_and_names_near_misses() {
    let dir = tempfile::tempdir().unwrap();
    let g = two_components(&dir.path().join("journal"));
    let select = |patterns: &[&str]| {
        let patterns: Vec<String> = patterns.iter().map(|p| p.to_string()).collect();
        engine::select(&g, &patterns).map(|ids| identities(&g, &ids))
    };
    assert_eq!(select(&["q"]).unwrap(), ["q[x]", "q[y]"]);
    assert_eq!(select(&["q[?]"]).unwrap(), ["q[x]", "q[y]"]);
    assert_eq!(select(&["q[y]", "v", "q[*]"]).unwrap(), ["q[x]", "q[y]", "v"]);
    let key = g.by_identity("v").unwrap().key.to_hex();
    assert_eq!(select(&[&key[..8].to_ascii_uppercase()]).unwrap(), ["v"]);
    let Err(engine::EngineError::NoMatch { pattern, closest }) = select(&["q", "q[z]"]) else { panic!("q[z] matched") };
    assert_eq!(pattern, "q[z]");
    assert_eq!(closest[..2], ["q[x]".to_string(), "q[y]".to_string()]);
}

#[test]
fn why_names_the_code_parts_that_changed_and_the_platform_is_keyed() {
    use engine::{Change, CodeVersion, KeyParts, compare_parts};
    let parts = |code: CodeVersion| KeyParts {
        stage: "s".into(),
        code_version: code,
        params: json!({}),
        inputs: Default::default(),
    };
    let before =
        CodeVersion::new("d1", 1).with_parts([("src/a.rs", "1"), ("src/b.rs", "2"), ("dependency rand", "0.8.5")]);
    let after =
        CodeVersion::new("d2", 1).with_parts([("src/a.rs", "1"), ("src/b.rs", "3"), ("dependency rand", "0.9.0")]);
    let changes = compare_parts(&parts(before.clone()), &parts(after.clone()));
    let [Change::Code { parts: named, .. }] = changes.as_slice() else {
        panic!("expected one code change, got {changes:?}")
    };
    assert_eq!(named, &["dependency rand 0.8.5 -> 0.9.0".to_string(), "src/b.rs".to_string()]);
    // A dependency that gains or loses a second locked version says which.
    let two = |v: &str| CodeVersion::new(v, 1).with_parts([("dependency block-buffer", v)]);
    let changes = compare_parts(&parts(two("0.12.2")), &parts(two("0.10.4 0.12.2")));
    assert!(changes[0].to_string().contains("block-buffer 0.12.2 -> 0.10.4 0.12.2 (+0.10.4)"), "{}", changes[0]);
    let changes = compare_parts(&parts(two("0.9.0 0.10.4")), &parts(two("0.10.4")));
    assert!(changes[0].to_string().ends_with("0.9.0 0.10.4 -> 0.10.4 (-0.9.0)"), "{}", changes[0]);

    // Parts are what the digest is made of: the same digest with other parts is the same key.
    let same = CodeVersion::new("d1", 1);
    assert_eq!(parts(before.clone()).key(), parts(same).key());
    // The platform is part of the key, and why says so.
    let avx2 = before.clone().with_platform("x86_64-avx2");
    let avx512 = before.with_platform("x86_64-avx512");
    assert_ne!(parts(avx2.clone()).key(), parts(avx512.clone()).key());
    let changes = compare_parts(&parts(avx2), &parts(avx512));
    assert!(changes[0].to_string().contains("platform x86_64-avx2 -> x86_64-avx512"), "{}", changes[0]);
}
