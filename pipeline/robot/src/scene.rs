//! The rapier scene: a fixed table and obstacles, a dynamic cube, and the arm as kinematic
//! bodies posed from forward kinematics every physics substep.
//!
//! The arm is kinematic (see the crate docs for the measured reason); rapier resolves what a
//! kinematic arm cannot: the cube being pushed, falling, resting on the table. The arm's own
//! contacts with the table and obstacles are geometric queries here (`penetrating`,
//! `touching`), so obstacles stop the arm instead of being passed through.

use rapier3d::na::{Isometry3, Vector3};
use rapier3d::parry::bounding_volume::Aabb;
use rapier3d::parry::query;
use rapier3d::prelude::*;

use crate::arm::{self, Frames, DOF, FLANGE_D, HAND_YAW};
use crate::layout::Layout;

/// Largest opening of each finger from the jaw centre (Panda: 4 cm per finger).
pub const FINGER_MAX: f64 = 0.04;
/// Half extents of a finger pad box (x: width, y: thickness, z: length).
pub const FINGER_HALF: [f64; 3] = [0.01, 0.01, 0.0275];
/// Height of the finger pads' centre in the hand frame (pads span 0.0584 .. 0.1134).
pub const FINGER_Z: f64 = 0.0859;

/// Which body carries a robot part.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Carrier {
    /// 0 is the fixed base, 1..=7 the links of joints 1..7.
    Link(usize),
    /// The +y finger of the hand.
    FingerLeft,
    /// The -y finger of the hand.
    FingerRight,
}

/// One collision shape of the robot, fixed in its carrier's frame.
#[derive(Clone)]
pub struct Part {
    pub name: &'static str,
    pub carrier: Carrier,
    pub shape: SharedShape,
    pub local: Isometry3<f64>,
    /// Table contacts of this part count as collisions (not for the fingers, which must
    /// touch the table to pick a cube up).
    pub table_counts: bool,
}

/// What a static collider is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StaticKind {
    Table,
    Obstacle(usize),
}

/// A fixed collider with its precomputed pose and bounding box.
#[derive(Clone)]
pub struct StaticPart {
    pub kind: StaticKind,
    pub shape: SharedShape,
    pub pose: Pose,
    pub aabb: Aabb,
}

/// World poses of every robot body for one configuration.
#[derive(Debug, Clone)]
pub struct RobotPose {
    pub frames: Frames,
    /// Index 0 is the base, i the link of joint i.
    pub links: [Isometry3<f64>; DOF + 1],
    pub fingers: [Isometry3<f64>; 2],
}

impl RobotPose {
    /// Forward kinematics plus the finger offsets along the hand's closing (y) axis.
    pub fn new(base: &Isometry3<f64>, q: &[f64; DOF], opening: f64) -> RobotPose {
        let frames = arm::forward(base, q);
        let mut links = [*base; DOF + 1];
        links[1..].copy_from_slice(&frames.joints);
        let hand = frames.flange * Isometry3::rotation(Vector3::z() * HAND_YAW);
        let fingers = [
            hand * Isometry3::translation(0.0, opening, 0.0),
            hand * Isometry3::translation(0.0, -opening, 0.0),
        ];
        RobotPose { frames, links, fingers }
    }

    /// The pose of a carrier body.
    pub fn carrier(&self, c: Carrier) -> &Isometry3<f64> {
        match c {
            Carrier::Link(i) => &self.links[i],
            Carrier::FingerLeft => &self.fingers[0],
            Carrier::FingerRight => &self.fingers[1],
        }
    }
}

/// A pair in contact: a robot part (index into `parts`, or `parts.len()` for the held cube)
/// and a static collider (index into `statics`).
pub type Pair = (usize, usize);

/// The physics world and the bookkeeping that maps its bodies to the arm.
pub struct Scene {
    pub world: PhysicsWorld,
    pub base: Isometry3<f64>,
    pub links: [RigidBodyHandle; DOF + 1],
    pub fingers: [RigidBodyHandle; 2],
    pub cube: RigidBodyHandle,
    pub cube_shape: SharedShape,
    pub parts: Vec<Part>,
    pub statics: Vec<StaticPart>,
}

fn v3(x: f64, y: f64, z: f64) -> Vector {
    Vector::new(x as f32, y as f32, z as f32)
}

fn capsule(name: &'static str, link: usize, a: [f64; 3], b: [f64; 3], r: f64) -> Part {
    Part {
        name,
        carrier: Carrier::Link(link),
        shape: SharedShape::capsule(v3(a[0], a[1], a[2]), v3(b[0], b[1], b[2]), r as f32),
        local: Isometry3::identity(),
        table_counts: true,
    }
}

/// The arm's collision geometry: capsules along the DH segments (each segment is constant in
/// its link's frame), a box for the hand and one per finger pad.
pub fn robot_parts() -> Vec<Part> {
    let hand = Isometry3::translation(0.0, 0.0, FLANGE_D) * Isometry3::rotation(Vector3::z() * HAND_YAW);
    let finger = |name, carrier, y: f64| Part {
        name,
        carrier,
        shape: SharedShape::cuboid(FINGER_HALF[0] as f32, FINGER_HALF[1] as f32, FINGER_HALF[2] as f32),
        local: Isometry3::translation(0.0, y, FINGER_Z),
        table_counts: false,
    };
    vec![
        capsule("link0", 0, [0.0, 0.0, 0.03], [0.0, 0.0, 0.2], 0.07),
        capsule("link1", 1, [0.0, 0.0, -0.13], [0.0, 0.0, 0.0], 0.06),
        capsule("link2", 2, [0.0, 0.0, 0.0], [0.0, -0.316, 0.0], 0.06),
        capsule("link3", 3, [0.0, 0.0, 0.0], [0.0825, 0.0, 0.0], 0.06),
        capsule("link4-elbow", 4, [0.0, 0.0, 0.0], [-0.0825, 0.0, 0.0], 0.055),
        capsule("link4-forearm", 4, [-0.0825, 0.0, 0.0], [-0.0825, 0.384, 0.0], 0.05),
        capsule("link5", 5, [0.0, 0.0, -0.02], [0.0, 0.0, 0.02], 0.05),
        capsule("link6", 6, [0.0, 0.0, 0.0], [0.088, 0.0, 0.0], 0.05),
        capsule("link7", 7, [0.0, 0.0, 0.0], [0.0, 0.0, 0.06], 0.045),
        Part {
            name: "hand",
            carrier: Carrier::Link(7),
            shape: SharedShape::cuboid(0.025, 0.1, 0.03),
            local: hand * Isometry3::translation(0.0, 0.0, 0.03),
            table_counts: true,
        },
        finger("finger-left", Carrier::FingerLeft, FINGER_HALF[1]),
        finger("finger-right", Carrier::FingerRight, -FINGER_HALF[1]),
    ]
}

/// The table and the obstacles as fixed shapes.
pub fn static_parts(layout: &Layout) -> Vec<StaticPart> {
    let t = &layout.table;
    let mut out = vec![static_box(
        StaticKind::Table,
        [0.0, 0.0, t.top_z - t.thickness / 2.0],
        [t.half_x, t.half_y, t.thickness / 2.0],
    )];
    for (k, o) in layout.obstacles.iter().enumerate() {
        out.push(static_box(StaticKind::Obstacle(k), o.center, o.half_extent));
    }
    out
}

fn static_box(kind: StaticKind, c: [f64; 3], h: [f64; 3]) -> StaticPart {
    let shape = SharedShape::cuboid(h[0] as f32, h[1] as f32, h[2] as f32);
    let pose = Pose::from_translation(v3(c[0], c[1], c[2]));
    let aabb = shape.compute_aabb(&pose);
    StaticPart { kind, shape, pose, aabb }
}

/// Whether two boxes overlap once the first is grown by `margin`.
fn aabb_near(a: &Aabb, b: &Aabb, margin: f32) -> bool {
    (0..3).all(|i| a.mins[i] - margin <= b.maxs[i] && b.mins[i] <= a.maxs[i] + margin)
}

/// Physics settings of the scene.
#[derive(Debug, Clone, Copy)]
pub struct PhysicsSettings {
    pub dt: f64,
    pub solver_iterations: usize,
}

impl Scene {
    /// Builds a fresh world: the arm at `q` with fingers at `opening`, the cube at `cube_pose`.
    pub fn build(
        layout: &Layout,
        settings: PhysicsSettings,
        q: &[f64; DOF],
        opening: f64,
        cube_pose: &Isometry3<f64>,
    ) -> Scene {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -9.81);
        world.integration_parameters.dt = settings.dt as f32;
        world.integration_parameters.num_solver_iterations = settings.solver_iterations.max(1);
        let statics = static_parts(layout);
        for s in &statics {
            let c = ColliderBuilder::new(s.shape.clone()).position(s.pose).friction(layout.cube.friction as f32);
            world.colliders.insert(c);
        }
        let b = layout.robot.base;
        let base = Isometry3::translation(b[0], b[1], b[2]);
        let pose = RobotPose::new(&base, q, opening);
        let links = std::array::from_fn(|i| {
            let builder = if i == 0 { RigidBodyBuilder::fixed() } else { RigidBodyBuilder::kinematic_position_based() };
            world.bodies.insert(builder.pose(arm::to_pose(&pose.links[i])))
        });
        let fingers = std::array::from_fn(|i| {
            world.bodies.insert(RigidBodyBuilder::kinematic_position_based().pose(arm::to_pose(&pose.fingers[i])))
        });
        let mut scene = Scene {
            world,
            base,
            links,
            fingers,
            cube: RigidBodyHandle::invalid(),
            cube_shape: SharedShape::cuboid(1.0, 1.0, 1.0),
            parts: robot_parts(),
            statics,
        };
        scene.attach_part_colliders();
        scene.insert_cube(layout, cube_pose);
        scene
    }

    fn attach_part_colliders(&mut self) {
        for p in &self.parts {
            let body = self.carrier_handle(p.carrier);
            let c = ColliderBuilder::new(p.shape.clone()).position(arm::to_pose(&p.local)).friction(1.0);
            self.world.colliders.insert_with_parent(c, body, &mut self.world.bodies);
        }
    }

    fn insert_cube(&mut self, layout: &Layout, pose: &Isometry3<f64>) {
        let h = layout.cube.half_size as f32;
        self.cube_shape = SharedShape::cuboid(h, h, h);
        let body = RigidBodyBuilder::dynamic().pose(arm::to_pose(pose)).can_sleep(false);
        self.cube = self.world.bodies.insert(body);
        let c = ColliderBuilder::new(self.cube_shape.clone())
            .density(layout.cube.density as f32)
            .friction(layout.cube.friction as f32);
        self.world.colliders.insert_with_parent(c, self.cube, &mut self.world.bodies);
    }

    fn carrier_handle(&self, c: Carrier) -> RigidBodyHandle {
        match c {
            Carrier::Link(i) => self.links[i],
            Carrier::FingerLeft => self.fingers[0],
            Carrier::FingerRight => self.fingers[1],
        }
    }

    /// Sets every kinematic body's pose for the end of the next physics step.
    pub fn set_robot_targets(&mut self, pose: &RobotPose) {
        for i in 1..=DOF {
            if let Some(b) = self.world.bodies.get_mut(self.links[i]) {
                b.set_next_kinematic_position(arm::to_pose(&pose.links[i]));
            }
        }
        for i in 0..2 {
            if let Some(b) = self.world.bodies.get_mut(self.fingers[i]) {
                b.set_next_kinematic_position(arm::to_pose(&pose.fingers[i]));
            }
        }
    }

    /// The cube's current pose.
    pub fn cube_pose(&self) -> Isometry3<f64> {
        arm::from_pose(self.world.bodies[self.cube].position())
    }

    /// Switches the cube between carried (kinematic, posed by the gripper) and free (dynamic).
    pub fn set_cube_held(&mut self, held: bool) {
        let b = &mut self.world.bodies[self.cube];
        if held {
            b.set_body_type(RigidBodyType::KinematicPositionBased, true);
        } else {
            b.set_body_type(RigidBodyType::Dynamic, true);
            b.set_linvel(Vector::ZERO, true);
            b.set_angvel(Vector::ZERO, true);
        }
    }

    /// Poses the carried cube for the end of the next physics step.
    pub fn set_cube_target(&mut self, pose: &Isometry3<f64>) {
        self.world.bodies[self.cube].set_next_kinematic_position(arm::to_pose(pose));
    }

    /// One physics step.
    pub fn step(&mut self) {
        self.world.step();
    }

    /// World poses of the robot parts (and the held cube, last) for a configuration.
    fn part_poses(&self, pose: &RobotPose, held: Option<&Isometry3<f64>>) -> Vec<(Pose, &SharedShape)> {
        let mut out: Vec<(Pose, &SharedShape)> = self
            .parts
            .iter()
            .map(|p| (arm::to_pose(&(pose.carrier(p.carrier) * p.local)), &p.shape))
            .collect();
        if let Some(h) = held {
            out.push((arm::to_pose(h), &self.cube_shape));
        }
        out
    }

    /// Pairs (robot part or held cube, static) closer than `margin` (0: overlapping).
    pub fn touching(&self, pose: &RobotPose, held: Option<&Isometry3<f64>>, margin: f64) -> Vec<Pair> {
        let mut out = Vec::new();
        for (i, (p, shape)) in self.part_poses(pose, held).iter().enumerate() {
            if i < self.parts.len() && self.parts[i].carrier == Carrier::Link(0) {
                continue; // the base never moves
            }
            let aabb = shape.compute_aabb(p);
            for (k, s) in self.statics.iter().enumerate() {
                if !aabb_near(&aabb, &s.aabb, margin as f32) {
                    continue;
                }
                let hit = if margin <= 0.0 {
                    query::intersection_test(p, shape.as_ref(), &s.pose, s.shape.as_ref()).map(|r| r.intersecting)
                } else {
                    query::distance(p, shape.as_ref(), &s.pose, s.shape.as_ref()).map(|d| (d.distance as f64) < margin)
                };
                if hit.unwrap_or(false) {
                    out.push((i, k));
                }
            }
        }
        out
    }

    /// Whether a pair in contact is a collision: robot or held cube against an obstacle, or a
    /// non-finger part against the table (the held cube resting on the table is placing).
    pub fn counts(&self, pair: Pair) -> bool {
        match self.statics[pair.1].kind {
            StaticKind::Obstacle(_) => true,
            StaticKind::Table => pair.0 < self.parts.len() && self.parts[pair.0].table_counts,
        }
    }
}
