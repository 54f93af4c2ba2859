//! The rapier scene: a fixed table and obstacles, a dynamic cube, and the arm, either as
//! kinematic bodies posed from forward kinematics every physics substep
//! ([`ArmKind::Kinematic`]) or as a rapier multibody driven by joint motors
//! ([`ArmKind::Dynamic`]).
//!
//! With the kinematic arm rapier resolves what a kinematic arm cannot: the cube being pushed,
//! falling, resting on the table; the arm's own contacts with the table and obstacles are
//! geometric queries here (`touching`), so obstacles stop the arm instead of being passed
//! through. With the dynamic arm rapier resolves every contact, the arm's included; the same
//! geometric queries only count them.
//!
//! # The dynamic arm
//!
//! A reduced-coordinates multibody (`MultibodyJointSet`) rooted at the fixed base: seven
//! revolute joints whose frames are the modified-DH frames of [`crate::arm`] (joint i turns
//! link i about the z axis of DH frame i, so the links carry the same colliders as the
//! kinematic arm). Each joint has Panda's position limits (0.5 mrad inside, as rapier's limits
//! give way by a few mrad under load) and a position motor (acceleration-based, i.e.
//! stiffness and damping per unit of the joint's effective inertia: `k = w^2`, `c = 2 zeta w`
//! from [`DynamicsConfig::joint_frequency`] and `damping_ratio`; target position and velocity
//! from the controller; torque bounded by Panda's limits). The links have Panda's masses and
//! no gravity: robosuite's OSC compensates gravity exactly, and so does switching it off for
//! the arm (the cube keeps gravity). The fingers are rigid bodies on prismatic impulse joints
//! on link 7 along the hand's closing axis (0..4 cm, anchored at the pads, position motors
//! with a bounded force), not multibody links: two more multibody dofs would grow the mass
//! matrix rebuilt every substep. The robot's colliders do not collide with each other
//! (collision groups; neighbouring capsules overlap at the joints). While the cube is held
//! it is welded to link 7 by a fixed multibody joint (the attach rule of [`crate::env`]), so
//! a held cube that hits an obstacle pushes the arm back.

use std::str::FromStr;

use rapier3d::na::{Isometry3, Vector3};
use rapier3d::parry::bounding_volume::Aabb;
use rapier3d::parry::query;
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

use crate::RobotError;
use crate::arm::{self, DH, DOF, FLANGE_D, Frames, HAND_YAW, LIMIT_MARGIN, Q_MAX, Q_MIN};
use crate::layout::Layout;

/// How the arm is simulated.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ArmKind {
    /// Links posed from forward kinematics each substep; a substep that would penetrate is
    /// not taken (the default).
    #[default]
    Kinematic,
    /// A rapier multibody with joint motors (see the module docs).
    Dynamic,
}

impl ArmKind {
    /// The name used in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            ArmKind::Kinematic => "kinematic",
            ArmKind::Dynamic => "dynamic",
        }
    }
}

impl std::fmt::Display for ArmKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for ArmKind {
    type Err = RobotError;
    fn from_str(s: &str) -> Result<ArmKind, RobotError> {
        match s {
            "kinematic" => Ok(ArmKind::Kinematic),
            "dynamic" => Ok(ArmKind::Dynamic),
            other => Err(RobotError::UnknownArm(other.to_string())),
        }
    }
}

/// Settings of the dynamic arm (unused by the kinematic one).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DynamicsConfig {
    /// rapier's `num_solver_iterations` (each is an internal substep that rebuilds and
    /// factorises the multibody's mass matrix: the cost of the dynamic arm is about linear in it).
    pub solver_iterations: usize,
    /// rapier's `num_internal_pgs_iterations` per solver iteration (2: the joint limits
    /// hold within 3 mrad under saturated actions, 11 mrad with 1, at no measurable cost).
    pub pgs_iterations: usize,
    /// rapier's `num_internal_stabilization_iterations` per solver iteration.
    pub stabilization_iterations: usize,
    /// Natural frequency of the joint position motors (Hz).
    pub joint_frequency: f64,
    /// Damping ratio of the joint position motors.
    pub damping_ratio: f64,
    /// Natural frequency of the finger motors (Hz).
    pub finger_frequency: f64,
    /// Largest force of each finger motor (N).
    pub finger_force: f64,
    /// Continuous collision detection (`max_ccd_substeps` 1; off: 0).
    pub ccd: bool,
    /// Contact skin of the robot's and the cube's colliders (m).
    pub contact_skin: f64,
}

impl Default for DynamicsConfig {
    fn default() -> Self {
        DynamicsConfig {
            solver_iterations: 1,
            pgs_iterations: 2,
            stabilization_iterations: 1,
            joint_frequency: 20.0,
            damping_ratio: 1.0,
            finger_frequency: 10.0,
            finger_force: 20.0,
            ccd: false,
            contact_skin: 0.0,
        }
    }
}

/// Panda's link masses (kg), links 1..7 (franka_description); the hand 0.73, a finger 0.015.
pub const LINK_MASS: [f64; DOF] = [4.9707, 0.6469, 3.2286, 3.5879, 1.2259, 1.6666, 0.7355];
/// Mass of the hand (kg).
pub const HAND_MASS: f64 = 0.73;
/// Mass of one finger (kg).
pub const FINGER_MASS: f64 = 0.015;
/// Panda's joint torque limits (Nm).
pub const TORQUE_MAX: [f64; DOF] = [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0];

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
        let fingers =
            [hand * Isometry3::translation(0.0, opening, 0.0), hand * Isometry3::translation(0.0, -opening, 0.0)];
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
    /// How the arm is simulated.
    pub arm: ArmKind,
    /// The dynamic arm's settings.
    pub dynamics: DynamicsConfig,
    /// The cube's weld to link 7 while held (dynamic arm).
    weld: Option<MultibodyJointHandle>,
    /// The fingers' prismatic joints on link 7 (dynamic arm).
    finger_joints: [ImpulseJointHandle; 2],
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

/// The mass of a robot part in the dynamic arm (kg): link 4's mass split over its two
/// capsules, link 7's between its capsule and the hand.
fn part_mass(name: &str) -> f64 {
    match name {
        "link1" => LINK_MASS[0],
        "link2" => LINK_MASS[1],
        "link3" => LINK_MASS[2],
        "link4-elbow" => 0.3 * LINK_MASS[3],
        "link4-forearm" => 0.7 * LINK_MASS[3],
        "link5" => LINK_MASS[4],
        "link6" => LINK_MASS[5],
        "link7" => LINK_MASS[6],
        "hand" => HAND_MASS,
        "finger-left" | "finger-right" => FINGER_MASS,
        _ => 1.0,
    }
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
#[derive(Debug, Clone)]
pub struct PhysicsSettings {
    pub dt: f64,
    /// Solver iterations of the kinematic arm's world (the dynamic arm uses its own).
    pub solver_iterations: usize,
    pub arm: ArmKind,
    pub dynamics: DynamicsConfig,
}

/// The multibody joint frame of joint i (0-based) in link i's parent: DH's
/// Rx(alpha) Tx(a) Tz(d), turned so that rapier's revolute axis (x) is DH's z.
fn joint_frame(i: usize) -> Isometry3<f64> {
    let (a, d, alpha) = DH[i];
    arm::dh_transform(a, d, alpha, 0.0) * z_to_x()
}

/// The hand frame (fingers' frames at zero opening) in link 7's frame.
fn hand_frame() -> Isometry3<f64> {
    Isometry3::translation(0.0, 0.0, FLANGE_D) * Isometry3::rotation(Vector3::z() * HAND_YAW)
}

/// A rotation whose x axis is the z axis of the frame it is applied in.
fn z_to_x() -> Isometry3<f64> {
    Isometry3::rotation(Vector3::y() * -std::f64::consts::FRAC_PI_2)
}

/// A rotation whose x axis is the y axis (sign `s`) of the frame it is applied in.
fn y_to_x(s: f64) -> Isometry3<f64> {
    Isometry3::rotation(Vector3::z() * (s * std::f64::consts::FRAC_PI_2))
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
        let ip = &mut world.integration_parameters;
        ip.dt = settings.dt as f32;
        match settings.arm {
            ArmKind::Kinematic => ip.num_solver_iterations = settings.solver_iterations.max(1),
            ArmKind::Dynamic => {
                let d = &settings.dynamics;
                ip.num_solver_iterations = d.solver_iterations.max(1);
                ip.num_internal_pgs_iterations = d.pgs_iterations.max(1);
                ip.num_internal_stabilization_iterations = d.stabilization_iterations;
                ip.max_ccd_substeps = if d.ccd { 1 } else { 0 };
            }
        }
        let statics = static_parts(layout);
        for s in &statics {
            let c = ColliderBuilder::new(s.shape.clone()).position(s.pose).friction(layout.cube.friction as f32);
            world.colliders.insert(c);
        }
        let b = layout.robot.base;
        let base = Isometry3::translation(b[0], b[1], b[2]);
        let pose = RobotPose::new(&base, q, opening);
        let dynamic = settings.arm == ArmKind::Dynamic;
        let moving = || {
            if dynamic {
                RigidBodyBuilder::dynamic().gravity_scale(0.0).can_sleep(false)
            } else {
                RigidBodyBuilder::kinematic_position_based()
            }
        };
        let links = std::array::from_fn(|i| {
            let builder = if i == 0 { RigidBodyBuilder::fixed() } else { moving() };
            world.bodies.insert(builder.pose(arm::to_pose(&pose.links[i])))
        });
        let fingers = std::array::from_fn(|i| world.bodies.insert(moving().pose(arm::to_pose(&pose.fingers[i]))));
        let mut scene = Scene {
            world,
            base,
            links,
            fingers,
            cube: RigidBodyHandle::invalid(),
            cube_shape: SharedShape::cuboid(1.0, 1.0, 1.0),
            parts: robot_parts(),
            statics,
            arm: settings.arm,
            dynamics: settings.dynamics.clone(),
            weld: None,
            finger_joints: [ImpulseJointHandle::invalid(); 2],
        };
        scene.attach_part_colliders();
        scene.insert_cube(layout, cube_pose);
        if dynamic {
            scene.build_multibody(q, opening);
        }
        scene
    }

    fn attach_part_colliders(&mut self) {
        let dynamic = self.arm == ArmKind::Dynamic;
        for p in &self.parts {
            let body = self.carrier_handle(p.carrier);
            let mut c = ColliderBuilder::new(p.shape.clone()).position(arm::to_pose(&p.local)).friction(1.0);
            if dynamic {
                // The robot's parts never collide with each other (neighbouring capsules
                // overlap at the joints; the fingers slide along the hand).
                let groups = InteractionGroups::new(
                    Group::GROUP_1,
                    Group::ALL.difference(Group::GROUP_1),
                    InteractionTestMode::And,
                );
                c = c
                    .mass(part_mass(p.name) as f32)
                    .contact_skin(self.dynamics.contact_skin as f32)
                    .collision_groups(groups);
            }
            self.world.colliders.insert_with_parent(c, body, &mut self.world.bodies);
        }
    }

    fn insert_cube(&mut self, layout: &Layout, pose: &Isometry3<f64>) {
        let h = layout.cube.half_size as f32;
        self.cube_shape = SharedShape::cuboid(h, h, h);
        let body = RigidBodyBuilder::dynamic().pose(arm::to_pose(pose)).can_sleep(false);
        self.cube = self.world.bodies.insert(body);
        let mut c = ColliderBuilder::new(self.cube_shape.clone())
            .density(layout.cube.density as f32)
            .friction(layout.cube.friction as f32);
        if self.arm == ArmKind::Dynamic {
            c = c.contact_skin(self.dynamics.contact_skin as f32);
        }
        self.world.colliders.insert_with_parent(c, self.cube, &mut self.world.bodies);
    }

    /// Joins the links and fingers into one multibody rooted at the base and puts it at
    /// `q` with the fingers at `opening`.
    fn build_multibody(&mut self, q: &[f64; DOF], opening: f64) {
        let d = &self.dynamics;
        let w = 2.0 * std::f64::consts::PI * d.joint_frequency;
        let (k, c) = ((w * w) as f32, (2.0 * d.damping_ratio * w) as f32);
        let wf = 2.0 * std::f64::consts::PI * d.finger_frequency;
        let (kf, cf) = ((wf * wf) as f32, (2.0 * d.damping_ratio * wf) as f32);
        let mb = &mut self.world.multibody_joints;
        for i in 0..DOF {
            let joint = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
                .local_frame1(arm::to_pose(&joint_frame(i)))
                .local_frame2(arm::to_pose(&z_to_x()))
                // Half the IK's margin inside Panda's limits: rapier's limits are soft by
                // a fraction of a milliradian, the published ones then still hold.
                .limits(
                    JointAxis::AngX,
                    [(Q_MIN[i] + 0.5 * LIMIT_MARGIN) as f32, (Q_MAX[i] - 0.5 * LIMIT_MARGIN) as f32],
                )
                .motor_position(JointAxis::AngX, q[i] as f32, k, c)
                .motor_max_force(JointAxis::AngX, TORQUE_MAX[i] as f32)
                .build();
            mb.insert(self.links[i], self.links[i + 1], joint, true).expect("a chain link has one parent");
        }
        let pad = Isometry3::translation(0.0, 0.0, FINGER_Z);
        for (f, s) in [(0, 1.0), (1, -1.0)] {
            let joint = GenericJointBuilder::new(JointAxesMask::LOCKED_PRISMATIC_AXES)
                // Anchored at the pad's height, near the finger's centre of mass.
                .local_frame1(arm::to_pose(&(hand_frame() * pad * y_to_x(s))))
                .local_frame2(arm::to_pose(&(pad * y_to_x(s))))
                .limits(JointAxis::LinX, [0.0, FINGER_MAX as f32])
                .motor_position(JointAxis::LinX, opening as f32, kf, cf)
                .motor_max_force(JointAxis::LinX, d.finger_force as f32)
                .contacts_enabled(false)
                .build();
            self.finger_joints[f] = self.world.impulse_joints.insert(self.links[DOF], self.fingers[f], joint, true);
        }
        let mb = &mut self.world.multibody_joints;
        let (body, _) = mb.get_mut(MultibodyJointHandle(self.links[1].0)).expect("joint 1");
        body.set_self_contacts_enabled(false);
        // Fixes the root at the base (it counts as free until then) before reading dof ids.
        body.forward_kinematics(&self.world.bodies, true);
        let disp: Vec<f32> = q.iter().map(|&v| v as f32).collect();
        let disp = self.dof_order(&disp);
        let (body, _) = self.world.multibody_joints.get_mut(MultibodyJointHandle(self.links[1].0)).expect("joint 1");
        body.apply_displacements(&disp);
        body.forward_kinematics(&self.world.bodies, false);
        body.update_rigid_bodies(&mut self.world.bodies, true);
    }

    /// Reorders per-joint values (joints 1..7) into the
    /// multibody's generalized coordinates (ordered by its links' assembly ids).
    fn dof_order(&self, v: &[f32]) -> Vec<f32> {
        let mut out = vec![0.0; v.len()];
        for (j, h) in self.joint_handles().iter().enumerate() {
            let (mb, id) = self.world.multibody_joints.get(*h).expect("arm joint");
            out[mb.link(id).expect("link").assembly_id()] = v[j];
        }
        out
    }

    /// The multibody joint handles of joints 1..7.
    fn joint_handles(&self) -> [MultibodyJointHandle; DOF] {
        std::array::from_fn(|j| MultibodyJointHandle(self.links[j + 1].0))
    }

    /// Sets the motor targets (position and velocity) of the dynamic arm's joints and fingers.
    pub fn set_motor_targets(&mut self, q: &[f64; DOF], qd: &[f64; DOF], opening: f64, opening_vel: f64) {
        let d = &self.dynamics;
        let w = 2.0 * std::f64::consts::PI * d.joint_frequency;
        let (k, c) = ((w * w) as f32, (2.0 * d.damping_ratio * w) as f32);
        let wf = 2.0 * std::f64::consts::PI * d.finger_frequency;
        let (kf, cf) = ((wf * wf) as f32, (2.0 * d.damping_ratio * wf) as f32);
        for (j, h) in self.joint_handles().into_iter().enumerate() {
            let Some((mb, id)) = self.world.multibody_joints.get_mut(h) else { continue };
            let Some(link) = mb.link_mut(id) else { continue };
            link.joint.data.set_motor(JointAxis::AngX, q[j] as f32, qd[j] as f32, k, c);
        }
        for h in self.finger_joints {
            if let Some(j) = self.world.impulse_joints.get_mut(h, false) {
                j.data.set_motor(JointAxis::LinX, opening as f32, opening_vel as f32, kf, cf);
            }
        }
    }

    /// The dynamic arm's joint angles and finger openings (left, right).
    pub fn joint_state(&self) -> ([f64; DOF], [f64; 2]) {
        let mut q = [0.0; DOF];
        let mut o = [0.0; 2];
        for (j, h) in self.joint_handles().into_iter().enumerate() {
            let Some((mb, id)) = self.world.multibody_joints.get(h) else { continue };
            let Some(link) = mb.link(id) else { continue };
            q[j] = link.joint().coords()[3] as f64;
        }
        let hand = arm::from_pose(self.world.bodies[self.links[DOF]].position()) * hand_frame();
        for (f, s) in [(0, 1.0), (1, -1.0)] {
            let p = arm::from_pose(self.world.bodies[self.fingers[f]].position());
            o[f] = s * (hand.inverse() * p).translation.vector.y;
        }
        (q, o)
    }

    /// Welds the cube to link 7 where it is now (dynamic arm).
    pub fn weld_cube(&mut self) {
        if self.weld.is_some() {
            return;
        }
        let l7 = arm::from_pose(self.world.bodies[self.links[DOF]].position());
        let rel = l7.inverse() * self.cube_pose();
        let joint = GenericJointBuilder::new(JointAxesMask::LOCKED_FIXED_AXES)
            .local_frame1(arm::to_pose(&rel))
            .local_frame2(Pose::IDENTITY)
            .build();
        self.weld = self.world.multibody_joints.insert(self.links[DOF], self.cube, joint, true);
        if let Some(h) = self.weld {
            // The weld adds no degree of freedom; the cube's pose follows from link 7's.
            if let Some((mb, _)) = self.world.multibody_joints.get_mut(h) {
                mb.forward_kinematics(&self.world.bodies, false);
                mb.update_rigid_bodies(&mut self.world.bodies, true);
            }
        }
    }

    /// Removes the cube's weld (dynamic arm); the cube is free again with its velocity.
    pub fn release_cube(&mut self) {
        if let Some(h) = self.weld.take() {
            self.world.multibody_joints.remove(h, true);
        }
    }

    /// Distance from a finger pad (0: left, 1: right) to the cube (m).
    pub fn finger_cube_distance(&self, pose: &RobotPose, finger: usize) -> f64 {
        let carrier = if finger == 0 { Carrier::FingerLeft } else { Carrier::FingerRight };
        let Some(p) = self.parts.iter().find(|p| p.carrier == carrier) else { return f64::INFINITY };
        let pp = arm::to_pose(&(pose.carrier(carrier) * p.local));
        let cp = self.world.bodies[self.cube].position();
        query::distance(&pp, p.shape.as_ref(), cp, self.cube_shape.as_ref())
            .map(|d| d.distance as f64)
            .unwrap_or(f64::INFINITY)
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
        let mut out: Vec<(Pose, &SharedShape)> =
            self.parts.iter().map(|p| (arm::to_pose(&(pose.carrier(p.carrier) * p.local)), &p.shape)).collect();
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
