//! MCAP -> metrics tables: contents, schema files, determinism, errors.

mod common;

use std::path::Path;

use arrow::datatypes::DataType;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::Compression;
use report::ReportError;
use report::fixture::{FixtureWriter, run_message};
use report::log::{Condition, EPISODE_TOPIC, EVAL_TOPIC, RUN_TOPIC};
use report::metrics::{from_mcap, read};
use serde_json::Value;

fn one_run(dir: &Path) -> report::RunMetrics {
    let p = dir.join("rlihf.mcap");
    report::fixture::write_run(&p, &common::hand_runs()[2]).unwrap();
    from_mcap(&p).unwrap()
}

#[test]
fn tables_hold_the_log() {
    let dir = tempfile::tempdir().unwrap();
    let m = one_run(dir.path());
    assert_eq!(m.run.label(), "a0.3/s02/seed1");
    assert_eq!((m.episodes.height(), m.curve.height(), m.final_eval.height()), (3, 4, 2));
    let subject: Vec<Option<&str>> = m.curve.column("subject").unwrap().str().unwrap().iter().collect();
    assert_eq!(subject, vec![Some("s02"); 4]);
    let t: Vec<Option<u64>> = m.curve.column("timestep").unwrap().u64().unwrap().iter().collect();
    assert_eq!(t, vec![Some(0), Some(100), Some(200), Some(300)]);
    let eval: Vec<Option<f64>> = m.curve.column("eval_env_return").unwrap().f64().unwrap().iter().collect();
    assert_eq!(eval, vec![Some(0.0), Some(0.5), Some(0.7), Some(1.0)]);
    // Training episodes end at 100, 150, 300: windows (-, 0], (0, 100], (100, 200], (200, 300].
    let n: Vec<Option<u32>> = m.curve.column("train_episodes").unwrap().u32().unwrap().iter().collect();
    assert_eq!(n, vec![Some(0), Some(1), Some(1), Some(1)]);
    let tr: Vec<Option<f64>> = m.curve.column("train_env_return").unwrap().f64().unwrap().iter().collect();
    assert_eq!(tr, vec![None, Some(0.1 + 0.1), Some(0.2 + 0.1), Some(0.4 + 0.1)]);
    let fin: Vec<Option<bool>> = m.curve.column("final").unwrap().bool().unwrap().iter().collect();
    assert_eq!(fin, vec![Some(false), Some(false), Some(false), Some(true)]);
    let coll: Vec<Option<u32>> = m.final_eval.column("collisions").unwrap().u32().unwrap().iter().collect();
    assert_eq!(coll, vec![Some(0), Some(3)]);
    // Steps: every 4th erroneous, p_t 0.75 on those and 0.25 otherwise.
    let s = &m.run.steps;
    assert_eq!((s.steps, s.feedback_steps, s.erroneous_steps, s.collision_steps), (300, 300, 75, 6));
    assert_eq!((s.mean_p_t_erroneous, s.mean_p_t_correct), (Some(0.75), Some(0.25)));
    // The largest reward SAC learned from: r_hf = 0.3 (0.5 - 0.25) on correct steps.
    assert_eq!(s.max_reward, Some(f64::from(0.075f32)));
}

#[test]
fn the_training_scalars_are_one_row_per_training_episode() {
    let dir = tempfile::tempdir().unwrap();
    let m = one_run(dir.path());
    let f64s = |name: &str| -> Vec<Option<f64>> { m.train.column(name).unwrap().f64().unwrap().iter().collect() };
    // Episode 0 is the fixture's warm-up: no gradient steps, so no losses.
    assert_eq!(f64s("actor_loss"), vec![None, Some(-1.0), Some(-2.0)]);
    assert_eq!(f64s("critic_loss"), vec![None, Some(0.5), Some(1.0 / 3.0)]);
    let episodes: Vec<Option<u64>> = m.episodes.column("timestep").unwrap().u64().unwrap().iter().collect();
    let train: Vec<Option<u64>> = m.train.column("timestep").unwrap().u64().unwrap().iter().collect();
    assert_eq!(train, episodes);
    let env = |t: &polars::prelude::DataFrame| -> Vec<Option<f64>> {
        t.column("env_return").unwrap().f64().unwrap().iter().collect()
    };
    assert_eq!(env(&m.train), env(&m.episodes));
    let fb: Vec<f64> = f64s("feedback_return").into_iter().map(Option::unwrap).collect();
    let total: Vec<f64> = m.episodes.column("total_return").unwrap().f64().unwrap().into_no_null_iter().collect();
    for ((fb, total), env) in fb.iter().zip(&total).zip(env(&m.episodes)) {
        assert!((fb - (total - env.unwrap())).abs() < 1e-12);
    }
    let last = report::metrics::last_row(&m.train);
    let get = |k: &str| last.iter().find(|(name, _)| name == k).map(|(_, v)| v.clone()).unwrap();
    assert_eq!((get("episode"), get("actor_loss"), get("subject")), (2.into(), (-2.0).into(), "s02".into()));
}

#[test]
fn final_evaluation_replaces_a_periodic_one_at_the_same_timestep() {
    let dir = tempfile::tempdir().unwrap();
    let mut run = common::hand_runs()[0].clone();
    run.evaluations.insert(3, report::fixture::evaluation(300, false, vec![common::ep(false, 0.1, 9, -5.0)]));
    let p = dir.path().join("dup.mcap");
    report::fixture::write_run(&p, &run).unwrap();
    let m = from_mcap(&p).unwrap();
    assert_eq!(m.curve.height(), 4);
    let last = m.curve.column("eval_env_return").unwrap().f64().unwrap().get(3);
    assert_eq!(last, Some(0.5));
}

#[test]
fn the_episodes_table_carries_the_stage_counts_after_length() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("staged.mcap");
    report::fixture::write_run(&p, &common::staged_runs()[2]).unwrap();
    let m = from_mcap(&p).unwrap();
    let names: Vec<&str> = m.episodes.columns().iter().map(|c| c.name().as_str()).collect();
    let at = names.iter().position(|n| *n == "length").unwrap();
    assert_eq!(names[at + 1..at + 4], ["held_steps", "lifted_steps", "success_steps"]);
    let col = |n: &str| m.episodes.column(n).unwrap().u32().unwrap().into_no_null_iter().collect::<Vec<u32>>();
    assert_eq!(
        (col("held_steps"), col("lifted_steps"), col("success_steps")),
        (vec![10, 30, 50], vec![5, 20, 40], vec![0, 2, 10])
    );
}

#[test]
fn an_episodes_table_without_the_stage_counts_is_refused_naming_file_and_column() {
    use polars::prelude::{ParquetReader, ParquetWriter, SerReader};
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("metrics");
    one_run(dir.path()).write(&out).unwrap();
    let path = out.join("episodes.parquet");
    let old = ParquetReader::new(std::fs::File::open(&path).unwrap()).finish().unwrap();
    let mut old = old.drop_many(["held_steps", "lifted_steps", "success_steps"]);
    ParquetWriter::new(std::fs::File::create(&path).unwrap()).finish(&mut old).unwrap();
    let e = read(&out).unwrap_err();
    assert!(matches!(e, ReportError::SchemaMismatch { .. }), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("episodes.parquet") && msg.contains("no column held_steps, lifted_steps, success_steps"),
        "{msg}"
    );
}

#[test]
fn write_then_read_gives_the_same_tables() {
    let dir = tempfile::tempdir().unwrap();
    let m = one_run(dir.path());
    let out = dir.path().join("metrics");
    m.write(&out).unwrap();
    let back = read(&out).unwrap();
    assert_eq!(back.run, m.run);
    let tables = [
        (&m.episodes, &back.episodes),
        (&m.curve, &back.curve),
        (&m.final_eval, &back.final_eval),
        (&m.train, &back.train),
    ];
    for (a, b) in tables {
        assert_eq!(a.get_column_names(), b.get_column_names());
        for (x, y) in a.columns().iter().zip(b.columns()) {
            assert_eq!(x.dtype(), y.dtype(), "{}", x.name());
            assert!(x.equals_missing(y), "column {} differs", x.name());
        }
    }
}

#[test]
fn same_mcap_gives_byte_identical_parquet() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("run.mcap");
    report::fixture::write_run(&p, &common::hand_runs()[1]).unwrap();
    from_mcap(&p).unwrap().write(&dir.path().join("a")).unwrap();
    from_mcap(&p).unwrap().write(&dir.path().join("b")).unwrap();
    for f in ["episodes.parquet", "curve.parquet", "final.parquet", "train.parquet", "run.json"] {
        let a = std::fs::read(dir.path().join("a").join(f)).unwrap();
        let b = std::fs::read(dir.path().join("b").join(f)).unwrap();
        assert!(!a.is_empty());
        assert_eq!(a, b, "{f} differs between two writes");
    }
}

fn arrow_type_name(t: &DataType) -> String {
    match t {
        DataType::Utf8 => "Utf8".into(),
        DataType::Boolean => "Boolean".into(),
        DataType::UInt32 => "UInt32".into(),
        DataType::UInt64 => "UInt64".into(),
        DataType::Float64 => "Float64".into(),
        other => format!("{other:?}"),
    }
}

/// Reads each written file with arrow-rs and checks it against `schemas/<table>.arrow.json`.
#[test]
fn written_files_match_the_schema_files() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("metrics");
    one_run(dir.path()).write(&out).unwrap();
    let schemas = concat!(env!("CARGO_MANIFEST_DIR"), "/../../schemas");
    for (file, table) in [
        ("episodes.parquet", "metrics_episodes"),
        ("curve.parquet", "metrics_curve"),
        ("final.parquet", "metrics_final"),
        ("train.parquet", "metrics_train"),
    ] {
        let spec: Value =
            serde_json::from_str(&std::fs::read_to_string(format!("{schemas}/{table}.arrow.json")).unwrap()).unwrap();
        assert_eq!(spec["table"], table);
        let builder = ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(out.join(file)).unwrap()).unwrap();
        let schema = builder.schema().clone();
        let fields = spec["fields"].as_array().unwrap();
        assert_eq!(schema.fields().len(), fields.len(), "{table}: column count");
        for (f, s) in schema.fields().iter().zip(fields) {
            assert_eq!(f.name(), s["name"].as_str().unwrap(), "{table}: column order");
            assert_eq!(arrow_type_name(f.data_type()), s["type"].as_str().unwrap(), "{table}.{}: type", f.name());
            assert_eq!(f.is_nullable(), s["nullable"].as_bool().unwrap(), "{table}.{}: nullability", f.name());
        }
        let meta = builder.metadata().file_metadata().key_value_metadata().cloned().unwrap_or_default();
        for key in spec["metadata"].as_object().unwrap().keys() {
            assert!(meta.iter().any(|kv| &kv.key == key), "{table}: metadata key {key} missing");
        }
        let rg = builder.metadata().row_group(0);
        for c in rg.columns() {
            assert!(matches!(c.compression(), Compression::ZSTD(_)), "{table}: {} not zstd", c.column_path());
        }
        let rows: usize = builder.build().unwrap().map(|b| b.unwrap().num_rows()).sum();
        assert!(rows > 0);
    }
}

fn write_raw(path: &Path, messages: &[(&str, &[u8])]) {
    let mut w = FixtureWriter::create(path).unwrap();
    for (i, (topic, data)) in messages.iter().enumerate() {
        w.raw(topic, i as u64, data).unwrap();
    }
    w.finish().unwrap();
}

fn run_json() -> Vec<u8> {
    serde_json::to_vec(&run_message(Condition::Sparse, 0.0, None, 3, 100, 100)).unwrap()
}

fn final_eval_json() -> Vec<u8> {
    serde_json::to_vec(&report::fixture::evaluation(100, true, vec![common::ep(true, 0.9, 0, 1.0)])).unwrap()
}

#[test]
fn missing_run_topic_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("norun.mcap");
    write_raw(&p, &[(EVAL_TOPIC, &final_eval_json())]);
    let e = from_mcap(&p).unwrap_err();
    assert!(matches!(e, ReportError::MissingTopic { topic: RUN_TOPIC, .. }), "{e}");
    assert!(e.to_string().contains("norun.mcap") && e.to_string().contains("/rl/run"), "{e}");
}

#[test]
fn bad_json_names_the_message() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.mcap");
    let good = serde_json::to_vec(&common::train(0, 10, 0.0, 0.0)).unwrap();
    write_raw(
        &p,
        &[
            (RUN_TOPIC, &run_json()),
            (EPISODE_TOPIC, &good),
            (EPISODE_TOPIC, &good),
            (EPISODE_TOPIC, b"{\"episode\": 2,"),
            (EVAL_TOPIC, &final_eval_json()),
        ],
    );
    let e = from_mcap(&p).unwrap_err();
    assert!(matches!(e, ReportError::BadJson { index: 2, topic: EPISODE_TOPIC, .. }), "{e}");
    assert!(e.to_string().contains("message 2"), "{e}");
}

#[test]
fn no_final_evaluation_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("nofinal.mcap");
    let periodic =
        serde_json::to_vec(&report::fixture::evaluation(0, false, vec![common::ep(false, 0.5, 0, 0.0)])).unwrap();
    write_raw(&p, &[(RUN_TOPIC, &run_json()), (EVAL_TOPIC, &periodic)]);
    let e = from_mcap(&p).unwrap_err();
    assert!(matches!(e, ReportError::NoFinalEvaluation { .. }), "{e}");
    let p = dir.path().join("noeval.mcap");
    write_raw(&p, &[(RUN_TOPIC, &run_json())]);
    assert!(matches!(from_mcap(&p).unwrap_err(), ReportError::MissingTopic { topic: EVAL_TOPIC, .. }));
    let p = dir.path().join("twofinal.mcap");
    write_raw(&p, &[(RUN_TOPIC, &run_json()), (EVAL_TOPIC, &final_eval_json()), (EVAL_TOPIC, &final_eval_json())]);
    assert!(matches!(from_mcap(&p).unwrap_err(), ReportError::ManyFinalEvaluations { count: 2, .. }));
}

#[test]
fn wrong_encoding_and_garbage_files_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("cbor.mcap");
    let mut w = FixtureWriter::create(&p).unwrap();
    w.raw_with_encoding(RUN_TOPIC, "cbor", 0, &run_json()).unwrap();
    w.finish().unwrap();
    assert!(matches!(from_mcap(&p).unwrap_err(), ReportError::Encoding { .. }));
    let p = dir.path().join("garbage.mcap");
    std::fs::write(&p, b"not an mcap file").unwrap();
    let e = from_mcap(&p).unwrap_err();
    assert!(matches!(e, ReportError::Mcap { .. }) && e.to_string().contains("garbage.mcap"), "{e}");
    let e = from_mcap(&dir.path().join("absent.mcap")).unwrap_err();
    assert!(matches!(e, ReportError::Io { .. }), "{e}");
}

#[test]
fn reading_a_directory_without_metrics_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let e = read(dir.path()).unwrap_err();
    assert!(e.to_string().contains("run.json"), "{e}");
}
