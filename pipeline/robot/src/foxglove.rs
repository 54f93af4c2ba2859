//! Foxglove-compatible MCAP channels (JSON encoding): `foxglove.FrameTransforms` for the
//! robot's bodies and the cube, `foxglove.SceneUpdate` for table, obstacles, goal, cube and the
//! arm's collision shapes. The JSON Schemas are the files in `schemas/mcap/`, embedded here,
//! so a file opened in Foxglove renders the episode. Reusable by any crate that holds an
//! [`Env`](crate::Env) and an `mcap::Writer`.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use rapier3d::na::{Isometry3, UnitQuaternion, Vector3};
use serde_json::{Value, json};

use crate::RobotError;
use crate::layout::Layout;
use crate::scene::{Carrier, RobotPose, Scene};

/// JSON Schema of `foxglove.FrameTransforms`.
pub const FRAME_TRANSFORMS_SCHEMA: &str = include_str!("../../../schemas/mcap/foxglove.FrameTransforms.json");
/// JSON Schema of `foxglove.SceneUpdate`.
pub const SCENE_UPDATE_SCHEMA: &str = include_str!("../../../schemas/mcap/foxglove.SceneUpdate.json");
/// Topic of the transforms (Foxglove's convention).
pub const TF_TOPIC: &str = "/tf";
/// Topic of the scene entities.
pub const SCENE_TOPIC: &str = "/scene";
/// The fixed frame everything is expressed in.
pub const WORLD_FRAME: &str = "world";

/// Registers a JSON schema and a JSON channel on it; returns the channel id.
pub fn add_json_channel<W: Write + Seek>(
    w: &mut mcap::Writer<W>,
    schema_name: &str,
    schema: &str,
    topic: &str,
) -> Result<u16, RobotError> {
    let id = w.add_schema(schema_name, "jsonschema", schema.as_bytes())?;
    Ok(w.add_channel(id, topic, "json", &BTreeMap::new())?)
}

/// The two Foxglove channels of a recording.
#[derive(Debug, Clone, Copy)]
pub struct FoxgloveChannels {
    pub tf: u16,
    pub scene: u16,
}

impl FoxgloveChannels {
    /// Registers `/tf` and `/scene` with their schemas.
    pub fn register<W: Write + Seek>(w: &mut mcap::Writer<W>) -> Result<Self, RobotError> {
        Ok(FoxgloveChannels {
            tf: add_json_channel(w, "foxglove.FrameTransforms", FRAME_TRANSFORMS_SCHEMA, TF_TOPIC)?,
            scene: add_json_channel(w, "foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA, SCENE_TOPIC)?,
        })
    }
}

/// Writes one JSON message with `log_time = publish_time = t_ns`.
pub fn write_json<W: Write + Seek>(
    w: &mut mcap::Writer<W>,
    channel_id: u16,
    sequence: u32,
    t_ns: u64,
    msg: &Value,
) -> Result<(), RobotError> {
    let data = serde_json::to_vec(msg)?;
    let header = mcap::records::MessageHeader { channel_id, sequence, log_time: t_ns, publish_time: t_ns };
    Ok(w.write_to_known_channel(&header, &data)?)
}

/// Foxglove `time` from nanoseconds.
pub fn time(t_ns: u64) -> Value {
    json!({ "sec": t_ns / 1_000_000_000, "nsec": t_ns % 1_000_000_000 })
}

fn vector(v: &Vector3<f64>) -> Value {
    json!({ "x": v.x, "y": v.y, "z": v.z })
}

fn quaternion(q: &UnitQuaternion<f64>) -> Value {
    let c = q.quaternion().coords;
    json!({ "x": c.x, "y": c.y, "z": c.z, "w": c.w })
}

fn pose(iso: &Isometry3<f64>) -> Value {
    json!({ "position": vector(&iso.translation.vector), "orientation": quaternion(&iso.rotation) })
}

/// Frame name of a robot body.
pub fn carrier_frame(c: Carrier) -> String {
    match c {
        Carrier::Link(0) => "base".to_string(),
        Carrier::Link(i) => format!("link{i}"),
        Carrier::FingerLeft => "finger_left".to_string(),
        Carrier::FingerRight => "finger_right".to_string(),
    }
}

fn transform(t_ns: u64, child: &str, iso: &Isometry3<f64>) -> Value {
    json!({
        "timestamp": time(t_ns),
        "parent_frame_id": WORLD_FRAME,
        "child_frame_id": child,
        "translation": vector(&iso.translation.vector),
        "rotation": quaternion(&iso.rotation),
    })
}

/// `foxglove.FrameTransforms` for the base, links 1..7, both fingers, the grip site and the cube.
pub fn frame_transforms(t_ns: u64, robot: &RobotPose, cube: &Isometry3<f64>) -> Value {
    let mut tfs: Vec<Value> =
        (0..robot.links.len()).map(|i| transform(t_ns, &carrier_frame(Carrier::Link(i)), &robot.links[i])).collect();
    tfs.push(transform(t_ns, "finger_left", &robot.fingers[0]));
    tfs.push(transform(t_ns, "finger_right", &robot.fingers[1]));
    tfs.push(transform(t_ns, "grip_site", &robot.frames.tcp));
    tfs.push(transform(t_ns, "cube", cube));
    json!({ "transforms": tfs })
}

/// A scene entity with every array Foxglove's schema names (empty where unused).
fn entity(
    t_ns: u64,
    id: &str,
    frame: &str,
    locked: bool,
    kind: &str,
    cubes: Vec<Value>,
    cylinders: Vec<Value>,
) -> Value {
    json!({
        "timestamp": time(t_ns),
        "frame_id": frame,
        "id": id,
        "lifetime": { "sec": 0, "nsec": 0 },
        "frame_locked": locked,
        "metadata": [{ "key": "kind", "value": kind }],
        "arrows": [], "cubes": cubes, "spheres": [], "cylinders": cylinders,
        "lines": [], "triangles": [], "texts": [], "models": [],
    })
}

fn cube_prim(iso: &Isometry3<f64>, size: [f64; 3], rgba: [f64; 4]) -> Value {
    json!({
        "pose": pose(iso),
        "size": { "x": size[0], "y": size[1], "z": size[2] },
        "color": { "r": rgba[0], "g": rgba[1], "b": rgba[2], "a": rgba[3] },
    })
}

fn cylinder_prim(a: Vector3<f64>, b: Vector3<f64>, r: f64, rgba: [f64; 4]) -> Value {
    let axis = b - a;
    let rot = UnitQuaternion::rotation_between(&Vector3::z(), &axis).unwrap_or_else(UnitQuaternion::identity);
    let iso = Isometry3::from_parts(((a + b) / 2.0).into(), rot);
    json!({
        "pose": pose(&iso),
        "size": { "x": 2.0 * r, "y": 2.0 * r, "z": axis.norm() + 2.0 * r },
        "bottom_scale": 1.0, "top_scale": 1.0,
        "color": { "r": rgba[0], "g": rgba[1], "b": rgba[2], "a": rgba[3] },
    })
}

fn at(c: [f64; 3]) -> Isometry3<f64> {
    Isometry3::translation(c[0], c[1], c[2])
}

/// `foxglove.SceneUpdate` with the table, obstacles, goal region, the cube (locked to the
/// `cube` frame) and the arm's collision shapes (locked to their bodies' frames).
pub fn scene_update(t_ns: u64, layout: &Layout, scene: &Scene) -> Value {
    let t = &layout.table;
    let mut ents = vec![entity(
        t_ns,
        "table",
        WORLD_FRAME,
        false,
        "table",
        vec![cube_prim(
            &at([0.0, 0.0, t.top_z - t.thickness / 2.0]),
            [2.0 * t.half_x, 2.0 * t.half_y, t.thickness],
            [0.55, 0.4, 0.25, 1.0],
        )],
        vec![],
    )];
    for o in &layout.obstacles {
        let size = o.half_extent.map(|h| 2.0 * h);
        ents.push(entity(
            t_ns,
            &format!("obstacle/{}", o.name),
            WORLD_FRAME,
            false,
            "obstacle",
            vec![cube_prim(&at(o.center), size, [0.8, 0.2, 0.2, 1.0])],
            vec![],
        ));
    }
    let g = &layout.goal;
    ents.push(entity(
        t_ns,
        "goal",
        WORLD_FRAME,
        false,
        "goal",
        vec![cube_prim(
            &at([g.center[0], g.center[1], t.top_z + g.height / 2.0]),
            [2.0 * g.half_extent[0], 2.0 * g.half_extent[1], g.height],
            [0.1, 0.8, 0.2, 0.35],
        )],
        vec![],
    ));
    let s = 2.0 * layout.cube.half_size;
    ents.push(entity(
        t_ns,
        "cube",
        "cube",
        true,
        "cube",
        vec![cube_prim(&Isometry3::identity(), [s, s, s], [0.2, 0.3, 0.9, 1.0])],
        vec![],
    ));
    ents.extend(robot_entities(t_ns, scene));
    json!({ "deletions": [], "entities": ents })
}

fn robot_entities(t_ns: u64, scene: &Scene) -> Vec<Value> {
    let grey = [0.85, 0.85, 0.88, 1.0];
    scene
        .parts
        .iter()
        .map(|p| {
            let frame = carrier_frame(p.carrier);
            let (mut cubes, mut cyls) = (vec![], vec![]);
            if let Some(c) = p.shape.as_capsule() {
                let f =
                    |v: rapier3d::math::Vector| p.local * rapier3d::na::Point3::new(v.x as f64, v.y as f64, v.z as f64);
                let (a, b) = (f(c.segment.a).coords, f(c.segment.b).coords);
                cyls.push(cylinder_prim(a, b, c.radius as f64, grey));
            } else if let Some(b) = p.shape.as_cuboid() {
                let h = b.half_extents;
                cubes.push(cube_prim(&p.local, [2.0 * h.x as f64, 2.0 * h.y as f64, 2.0 * h.z as f64], grey));
            }
            entity(t_ns, &format!("robot/{}", p.name), &frame, true, "robot", cubes, cyls)
        })
        .collect()
}
