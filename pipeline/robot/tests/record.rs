//! The MCAP recording read back with mcap's reader: channels, schema names, message counts,
//! and every message valid against its channel's JSON Schema (compiled with boon).

use std::collections::BTreeMap;

use robot::policy::PolicyKind;
use robot::record::{RecordOptions, record};
use robot::{ArmKind, Task};

fn compile(schemas: &mut boon::Schemas, name: &str, text: &str) -> boon::SchemaIndex {
    let mut c = boon::Compiler::new();
    let url = format!("file:///schemas/mcap/{name}.json");
    c.add_resource(&url, serde_json::from_str(text).unwrap()).unwrap();
    c.compile(&url, schemas).unwrap()
}

#[test]
fn recording_reads_back_with_valid_foxglove_and_task_channels() {
    recording_reads_back(ArmKind::Kinematic);
}

#[test]
fn recording_of_the_dynamic_arm_reads_back_with_valid_channels() {
    recording_reads_back(ArmKind::Dynamic);
}

fn recording_reads_back(arm: ArmKind) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run.mcap");
    let mut opts = RecordOptions::new(Task::LiftPlace, 3, PolicyKind::Scripted, 4, &out);
    // The dynamic arm's scripted episodes take ~60 steps, the kinematic one's ~30.
    opts.horizon = match arm {
        ArmKind::Kinematic => 60,
        ArmKind::Dynamic => 120,
    };
    opts.arm = arm;
    let mut seen = Vec::new();
    let summary = record(&opts, &mut |n| seen.push(n)).unwrap();
    assert_eq!(seen, vec![1, 2, 3]);
    assert_eq!(summary.per_episode.len(), 3);
    assert!(summary.success_rate > 0.5, "scripted success {}", summary.success_rate);
    let json = serde_json::to_value(&summary).unwrap();
    assert!(json["success_rate"].is_number() && json["per_episode"][0]["path_efficiency"].is_number());

    let bytes = std::fs::read(&out).unwrap();
    let mut schemas = boon::Schemas::new();
    let mut compiled = BTreeMap::new();
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    for msg in mcap::MessageStream::new(&bytes).unwrap() {
        let msg = msg.unwrap();
        let schema = msg.channel.schema.as_ref().expect("every channel has a schema");
        assert_eq!(schema.encoding, "jsonschema");
        assert_eq!(msg.channel.message_encoding, "json");
        let idx = *compiled
            .entry(schema.name.clone())
            .or_insert_with(|| compile(&mut schemas, &schema.name, std::str::from_utf8(&schema.data).unwrap()));
        let value: serde_json::Value = serde_json::from_slice(&msg.data).unwrap();
        if let Err(e) = schemas.validate(&value, idx) {
            panic!("{} message invalid: {e}", msg.channel.topic);
        }
        *counts.entry(format!("{} {}", msg.channel.topic, schema.name)).or_default() += 1;
    }
    let steps = summary.steps;
    assert_eq!(counts["/step robot.Step"], steps);
    assert_eq!(counts["/tf foxglove.FrameTransforms"], steps + 3);
    assert_eq!(counts["/scene foxglove.SceneUpdate"], 3);
    assert_eq!(counts["/episode robot.Episode"], 3);
    assert_eq!(counts.len(), 4);
    assert_eq!(summary.messages as usize, 2 * steps + 3 + 3 + 3);

    // The recording is deterministic: same options, same bytes.
    let out2 = dir.path().join("again.mcap");
    let opts2 = RecordOptions { out: out2.clone(), ..opts };
    record(&opts2, &mut |_| {}).unwrap();
    assert_eq!(bytes, std::fs::read(&out2).unwrap());
}

#[test]
fn schemas_reject_a_message_missing_a_required_field() {
    let mut schemas = boon::Schemas::new();
    let idx = compile(&mut schemas, "foxglove.FrameTransforms", robot::foxglove::FRAME_TRANSFORMS_SCHEMA);
    let bad = serde_json::json!({"transforms": [{"parent_frame_id": "world", "child_frame_id": "cube"}]});
    assert!(schemas.validate(&bad, idx).is_err());
}

#[test]
fn unwritable_output_is_an_error() {
    let opts = RecordOptions::new(Task::Reach, 1, PolicyKind::Random, 0, "/nonexistent-dir/x.mcap");
    assert!(matches!(record(&opts, &mut |_| {}), Err(robot::RobotError::Io { .. })));
}
