//! The environment: a world you reset with a seed and step with 7-D actions at 20 Hz.

use std::str::FromStr;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::na::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::RobotError;
use crate::arm::{self, DOF, INIT_Q, IkSettings};
use crate::layout::Layout;
use crate::obs;
use crate::oracle::{Observed, OracleConfig};
use crate::path::{self, Box3};
use crate::scene::{ArmKind, DynamicsConfig, FINGER_MAX, Pair, PhysicsSettings, RobotPose, Scene};

mod dynamic;
mod kinematic;

/// How an arm moves in one control step: the kinematic arm or the multibody one
/// ([`ArmKind`]), one implementation each. [`Env`] keeps the state both read (joint angles,
/// finger opening, grasp) and does the rest of the step (IK, contacts, reward, oracle).
trait ArmModel {
    /// Sets up the arm's state after the scene was rebuilt for a new episode.
    fn reset(&self, env: &mut Env);
    /// Runs the control step's substeps towards the joint goal `q_goal` with gripper command
    /// `g` (-1 open .. 1 closed), grasping or releasing the cube; returns the contact pairs
    /// that blocked the arm.
    fn actuate(&self, env: &mut Env, q_goal: &[f64; DOF], g: f64) -> Vec<Pair>;
    /// Where a held cube is when the robot is at `pose` (`None`: nothing held).
    fn held_pose(&self, env: &Env, pose: &RobotPose) -> Option<Isometry3<f64>>;
}

/// Which task the episode scores.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Task {
    /// Bring the grip site to the cube (within `reach_tolerance`).
    Reach,
    /// The paper's task: grasp the cube, carry it over or around the obstacles, and put it
    /// into the goal region.
    LiftPlace,
}

impl Task {
    /// The name used in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Task::Reach => "reach",
            Task::LiftPlace => "lift-place",
        }
    }
}

impl std::fmt::Display for Task {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Task {
    type Err = RobotError;
    fn from_str(s: &str) -> Result<Task, RobotError> {
        match s {
            "reach" => Ok(Task::Reach),
            "lift-place" | "lift_place" => Ok(Task::LiftPlace),
            other => Err(RobotError::UnknownTask(other.to_string())),
        }
    }
}

/// Everything that defines an environment; every field has a default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnvConfig {
    pub task: Task,
    pub layout: Layout,
    /// Control steps per episode before truncation (robosuite benchmark: 500).
    pub horizon: usize,
    /// Sparse reward of a step that ends in success.
    pub success_reward: f32,
    /// Lift-place only: a dense reach stage, robosuite PickPlace's: a step that ends with the
    /// cube not held earns `reach_reward * (1 - tanh(10 d))`, with d the grip site's distance
    /// to the cube centre (0: no reach stage). It pays for being near the cube, so it must stay
    /// below `grasp_reward` for the grasp to be worth more than hovering.
    pub reach_reward: f32,
    /// Lift-place only: reward of a step that ends with the cube held (0: pure sparse).
    /// With `lift_reward`, robosuite's PickPlace staged rewards, their dense parts optional
    /// (`reach_reward`, `dense_lift`, `carry_reward`): a step earns the highest stage it ends
    /// in (held, held above the obstacles, success), so every stage pays for reaching the next
    /// one and a sparse learner can discover the chain one link at a time.
    pub grasp_reward: f32,
    /// Lift-place only: reward of a step that ends with the cube held high enough to carry
    /// it over the obstacles: its underside half of `path_clearance` above their top (the
    /// reference route carries it a little higher, `path_clearance` for its centre).
    pub lift_reward: f32,
    /// Lift-place only: a dense lift stage, robosuite PickPlace's. A held step below the lift
    /// height earns `grasp_reward + (lift_reward - grasp_reward) * h / H` instead of
    /// `grasp_reward`, with h how far the cube's underside has risen above the table and H
    /// how far it must rise to count as lifted: the one gradient from holding to lifting.
    /// Without it a learner that holds the cube must find the lift by chance, and random
    /// actions never lift it over the obstacles while keeping the grip.
    pub dense_lift: bool,
    /// Lift-place only: a dense carry stage, after robosuite PickPlace's hover stage. A step
    /// that ends with the cube held above the obstacles, or held at any height above the goal
    /// region, earns up to this much on top of `lift_reward`, `carry_reward * max(0, 1 - d / D)`,
    /// with d the cube centre's horizontal distance to the goal centre and D that of the cube's
    /// start centre: the one gradient toward the goal (0: the stages stay sparse).
    /// robosuite's `1 - tanh(10 d)` is flat beyond about 15 cm, shorter than the carry of the
    /// lift scenes.
    ///
    /// Above the goal the height does not matter, as in robosuite ("to encourage dropping"):
    /// lowering the cube into the goal never pays less than holding it up there, where a step
    /// below the lift height would otherwise fall back to the dense lift's share, about a
    /// quarter of the success reward less. Elsewhere the carry term needs the lift: robosuite
    /// pays it at any height, but its bins have no wall between them, and here a cube held low
    /// would be paid for being pushed against the wall.
    pub carry_reward: f32,
    /// Success ends the episode. When false (the default, robosuite's Lift), the episode runs
    /// to the horizon and every step that ends in the success state earns `success_reward`;
    /// the episode counts as a success if it reached that state at all. A learner with a
    /// positive per-step shaping term needs this: otherwise ending the episode early by
    /// succeeding forfeits the shaping it would collect by staying.
    pub end_on_success: bool,
    /// Reward added per collision onset (negative).
    pub collision_penalty: f32,
    /// How the error oracle judges a step (see [`crate::oracle`]).
    pub oracle: OracleConfig,
    /// The reference route (path efficiency, the oracle's progress) keeps the grip site, or
    /// the held cube's centre, this far from every obstacle (m): about the open fingers'
    /// half-span, so following the route never touches.
    pub path_clearance: f64,
    /// Reach succeeds when the grip site is this close to the cube centre (m).
    pub reach_tolerance: f64,
    /// Control period (s): 20 Hz.
    pub control_dt: f64,
    /// Physics substeps per control step: 25 gives robosuite's 500 Hz.
    pub substeps: usize,
    /// rapier's solver iterations per substep with the kinematic arm (only the cube is
    /// dynamic); the dynamic arm takes its own from `dynamics`.
    pub solver_iterations: usize,
    /// How the arm is simulated: `kinematic` (the default) or `dynamic` (a multibody with
    /// joint motors, see [`crate::scene`]).
    pub arm: ArmKind,
    /// Settings of the dynamic arm.
    pub dynamics: DynamicsConfig,
    /// OSC_POSE scaling of the action's position part (m per step).
    pub max_translation: f64,
    /// OSC_POSE scaling of the action's rotation part (rad per step).
    pub max_rotation: f64,
    /// Finger speed (m/s).
    pub finger_speed: f64,
}

impl Default for EnvConfig {
    fn default() -> Self {
        EnvConfig {
            task: Task::LiftPlace,
            layout: Layout::default_layout(),
            horizon: 500,
            success_reward: 1.0,
            reach_reward: 0.0,
            grasp_reward: 0.0,
            lift_reward: 0.0,
            dense_lift: false,
            carry_reward: 0.0,
            end_on_success: false,
            collision_penalty: -0.1,
            oracle: OracleConfig::default(),
            path_clearance: 0.05,
            reach_tolerance: 0.02,
            control_dt: 0.05,
            substeps: 25,
            solver_iterations: 4,
            arm: ArmKind::Kinematic,
            dynamics: DynamicsConfig::default(),
            max_translation: 0.05,
            max_rotation: 0.5,
            finger_speed: 0.2,
        }
    }
}

impl EnvConfig {
    /// The default configuration for a task, in the task's shipped layout.
    pub fn for_task(task: Task) -> EnvConfig {
        EnvConfig { task, layout: Layout::for_task(task), ..EnvConfig::default() }
    }

    fn validate(&self) -> Result<(), RobotError> {
        let bad = |m: &str| Err(RobotError::Config(m.to_string()));
        self.layout.validate().map_err(|m| RobotError::Config(format!("layout: {m}")))?;
        self.oracle.validate().map_err(RobotError::Config)?;
        if !(self.success_reward.is_finite() && self.collision_penalty.is_finite() && self.collision_penalty <= 0.0) {
            return Err(RobotError::Config(format!(
                "success_reward must be finite and collision_penalty finite and <= 0, got {} and {}",
                self.success_reward, self.collision_penalty
            )));
        }
        for (name, v) in [
            ("reach_reward", self.reach_reward),
            ("grasp_reward", self.grasp_reward),
            ("lift_reward", self.lift_reward),
            ("carry_reward", self.carry_reward),
        ] {
            if !(v.is_finite() && v >= 0.0 && v <= self.success_reward) {
                return Err(RobotError::Config(format!(
                    "{name} must be finite, >= 0 and <= success_reward ({}), got {v}",
                    self.success_reward
                )));
            }
            if v > 0.0 && self.task != Task::LiftPlace {
                return Err(RobotError::Config(format!(
                    "{name} applies to the lift-place task only, got {v} with task {}",
                    self.task
                )));
            }
        }
        if self.reach_reward > 0.0 && self.reach_reward >= self.grasp_reward {
            return Err(RobotError::Config(format!(
                "reach_reward must be below grasp_reward, or hovering by the cube pays as much as holding it; got {} and {}",
                self.reach_reward, self.grasp_reward
            )));
        }
        if self.dense_lift && self.task != Task::LiftPlace {
            return Err(RobotError::Config(format!(
                "dense_lift applies to the lift-place task only, got task {}",
                self.task
            )));
        }
        if self.lift_reward.max(self.grasp_reward) + self.carry_reward > self.success_reward {
            return Err(RobotError::Config(format!(
                "lift_reward + carry_reward must be <= success_reward ({}), got {} + {}",
                self.success_reward, self.lift_reward, self.carry_reward
            )));
        }
        if self.horizon == 0 {
            return bad("horizon must be >= 1");
        }
        if self.substeps == 0 || self.solver_iterations == 0 {
            return bad("substeps and solver_iterations must be >= 1");
        }
        let d = &self.dynamics;
        if d.solver_iterations == 0 || d.pgs_iterations == 0 {
            return bad("dynamics.solver_iterations and dynamics.pgs_iterations must be >= 1");
        }
        for (name, v) in [
            ("dynamics.joint_frequency", d.joint_frequency),
            ("dynamics.damping_ratio", d.damping_ratio),
            ("dynamics.finger_frequency", d.finger_frequency),
            ("dynamics.finger_force", d.finger_force),
            ("dynamics.contact_skin", d.contact_skin),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(RobotError::Config(format!("{name} must be finite and >= 0, got {v}")));
            }
        }
        if !(self.control_dt > 0.0 && self.control_dt.is_finite()) {
            return bad("control_dt must be > 0");
        }
        for (name, v) in [
            ("path_clearance", self.path_clearance),
            ("reach_tolerance", self.reach_tolerance),
            ("max_translation", self.max_translation),
            ("max_rotation", self.max_rotation),
            ("finger_speed", self.finger_speed),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(RobotError::Config(format!("{name} must be finite and >= 0, got {v}")));
            }
        }
        Ok(())
    }
}

/// How far through the task's chain a step ended, in the chain's order: what the staged
/// reward pays for and what an episode's stage counts count, from one computation
/// ([`Env::step`]) so the two never disagree.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Stage {
    /// Short of everything below: the cube not held and not in the goal. Every step of the
    /// reach task short of success is here, held cube or not: reach has no carrying stages.
    Free,
    /// Lift-place: the cube held, its underside at or below the lift height.
    Held,
    /// Lift-place: the cube held with its underside above the lift height (half of
    /// `path_clearance` above the obstacles' top), high enough to be carried over them.
    Lifted,
    /// The task's success state (reach: grip site at the cube; lift-place: cube in the goal).
    Success,
}

impl Stage {
    /// Whether a step that ended in this stage got at least as far as `stage`: the stages are
    /// a chain, so a lifted step was also held, and a step in the goal was carried there.
    pub fn reached(self, stage: Stage) -> bool {
        self >= stage
    }
}

/// What one control step returns.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Step {
    pub obs: Vec<f32>,
    /// Environment reward: the stage reached (`success_reward` on success; held, the lift
    /// reward plus the carry term) plus `collision_penalty` per collision onset.
    pub reward: f32,
    /// The episode ended in success.
    pub done: bool,
    /// The episode hit the horizon without success.
    pub truncated: bool,
    /// At least one new robot (or held cube) contact with an obstacle, or link with the table.
    pub collision_onset: bool,
    /// How many contact pairs started this step.
    pub collisions: u32,
    /// The error oracle's verdict for ErrP emulation (see [`crate::oracle`]).
    pub erroneous: bool,
    pub success: bool,
    /// Change of the obstacle-aware remaining path over the step (m; positive: farther to go).
    pub path_delta: f64,
    /// The cube is held by the gripper at the end of the step.
    pub grasped: bool,
    /// The stage of the task the step ended in (what its task reward pays for).
    pub stage: Stage,
}

/// Per-episode metrics (Table I's columns plus what explains them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMetrics {
    pub success: bool,
    /// Progress along the reference path over the path the grip site travelled, in [0, 1]:
    /// `(L(start) - L(end)) / travelled` where `L` is the remaining feasible path length
    /// (`L(end)` = 0 on success); 0 when the grip site did not move.
    pub path_efficiency: f64,
    /// Collision onsets (contact pairs that started).
    pub collisions: u32,
    /// Control steps taken.
    pub length: usize,
    /// Sum of the sparse rewards.
    pub sparse_return: f64,
    /// Grip-site path length travelled (m).
    pub travelled: f64,
    /// Reference path length at the start (m).
    pub reference_length: f64,
    /// Steps the oracle flagged erroneous.
    pub erroneous_steps: usize,
    /// Steps that ended with the cube held or further along ([`Stage::Held`] or later:
    /// lifted or not, or in the goal); always 0 in the reach task.
    pub held_steps: usize,
    /// Steps that ended with the cube held above the lift height or further along
    /// ([`Stage::Lifted`] or later); always 0 in the reach task.
    pub lifted_steps: usize,
    /// Steps that ended in the success state ([`Stage::Success`]).
    pub success_steps: usize,
}

/// The environment.
pub struct Env {
    cfg: EnvConfig,
    scene: Scene,
    obstacles: Vec<Box3>,
    ik: IkSettings,
    q: [f64; DOF],
    q_prev: [f64; DOF],
    opening: f64,
    opening_prev: f64,
    /// The finger motors' last target (dynamic arm).
    opening_cmd: f64,
    /// The cube's pose in the grip-site frame while held, and the finger opening holding it.
    grasp: Option<(Isometry3<f64>, f64)>,
    contacts: Vec<Pair>,
    t: usize,
    ended: bool,
    m: EpisodeMetrics,
}

/// Dimension of the action: position delta (3), rotation delta (3), gripper (1).
pub const ACTION_DIM: usize = 7;

impl Env {
    /// Dimension of the action.
    pub const ACTION_DIM: usize = ACTION_DIM;

    /// Validates the config and builds an environment reset with seed 0.
    pub fn new(cfg: EnvConfig) -> Result<Env, RobotError> {
        cfg.validate()?;
        let obstacles = cfg
            .layout
            .obstacles
            .iter()
            .map(|o| Box3 {
                min: std::array::from_fn(|i| o.center[i] - o.half_extent[i]),
                max: std::array::from_fn(|i| o.center[i] + o.half_extent[i]),
            })
            .collect();
        let scene = Self::build_scene(&cfg, 0);
        let mut env = Env {
            cfg,
            scene,
            obstacles,
            ik: IkSettings::default(),
            q: INIT_Q,
            q_prev: INIT_Q,
            opening: FINGER_MAX,
            opening_prev: FINGER_MAX,
            opening_cmd: FINGER_MAX,
            grasp: None,
            contacts: Vec::new(),
            t: 0,
            ended: false,
            m: empty_metrics(),
        };
        env.reset(0);
        Ok(env)
    }

    fn build_scene(cfg: &EnvConfig, seed: u64) -> Scene {
        let settings = PhysicsSettings {
            dt: cfg.control_dt / cfg.substeps as f64,
            solver_iterations: cfg.solver_iterations,
            arm: cfg.arm,
            dynamics: cfg.dynamics.clone(),
        };
        let cube = cube_start_pose(&cfg.layout, seed);
        Scene::build(&cfg.layout, settings, &INIT_Q, FINGER_MAX, &cube)
    }

    /// The configuration.
    pub fn config(&self) -> &EnvConfig {
        &self.cfg
    }

    /// Length of the observation vector (see [`crate::obs`]).
    pub fn obs_dim(&self) -> usize {
        obs::OBS_DIM
    }

    /// Starts an episode: the arm at robosuite's initial pose, the cube drawn from its start
    /// area with `seed`. The world is rebuilt, so the episode depends on the seed alone.
    pub fn reset(&mut self, seed: u64) -> Vec<f32> {
        self.scene = Self::build_scene(&self.cfg, seed);
        self.q = INIT_Q;
        self.q_prev = INIT_Q;
        self.opening = FINGER_MAX;
        self.opening_prev = FINGER_MAX;
        self.opening_cmd = FINGER_MAX;
        self.grasp = None;
        self.contacts.clear();
        let model = self.model();
        model.reset(self);
        self.t = 0;
        self.ended = false;
        self.m = empty_metrics();
        self.m.reference_length = self.remaining_path();
        self.observation()
    }

    /// The metrics of the current (or just ended) episode.
    pub fn episode_metrics(&self) -> EpisodeMetrics {
        let mut m = self.m.clone();
        let remaining = if m.success { 0.0 } else { self.remaining_path() };
        m.path_efficiency =
            if m.travelled > 1e-9 { ((m.reference_length - remaining) / m.travelled).clamp(0.0, 1.0) } else { 0.0 };
        m
    }

    /// Control steps taken in this episode.
    pub fn elapsed(&self) -> usize {
        self.t
    }

    /// The current robot pose (for recording).
    pub fn robot_pose(&self) -> RobotPose {
        RobotPose::new(&self.scene.base, &self.q, self.opening)
    }

    /// The cube's pose.
    pub fn cube_pose(&self) -> Isometry3<f64> {
        self.scene.cube_pose()
    }

    /// The joint configuration.
    pub fn joints(&self) -> [f64; DOF] {
        self.q
    }

    /// Whether the gripper holds the cube.
    pub fn grasped(&self) -> bool {
        self.grasp.is_some()
    }

    /// The scene (bodies, parts, statics), for visualisation.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// One control step of `control_dt`: the action is clipped to [-1, 1] (NaN reads as 0).
    pub fn step(&mut self, action: &[f32; 7]) -> Step {
        let a: [f64; 7] = std::array::from_fn(|i| {
            let v = action[i] as f64;
            if v.is_nan() { 0.0 } else { v.clamp(-1.0, 1.0) }
        });
        let path_before = self.remaining_path();
        let hand_before = self.robot_pose().frames.tcp;
        let opening_before = self.opening;
        let q_goal = self.joint_goal(&a);
        let model = self.model();
        let blocked = model.actuate(self, &q_goal, a[6]);
        let onsets = self.update_contacts(blocked);
        let hand_after = self.robot_pose().frames.tcp;
        let success = self.is_success();
        let seen = Observed {
            collision_onset: onsets > 0,
            path_delta: if success { -path_before } else { self.remaining_path() - path_before },
            moved: (hand_after.translation.vector - hand_before.translation.vector).norm(),
            rotated: hand_after.rotation.angle_to(&hand_before.rotation),
            fingers: (self.opening - opening_before).abs(),
            success,
        };
        self.finish_step(onsets, &seen)
    }

    fn finish_step(&mut self, onsets: u32, seen: &Observed) -> Step {
        let success = seen.success;
        let collision_onset = onsets > 0;
        let erroneous = self.cfg.oracle.is_erroneous(seen);
        let stage = self.stage(success);
        let reward = self.cfg.collision_penalty * onsets as f32 + self.stage_reward(stage);
        self.t += 1;
        let done = success && self.cfg.end_on_success;
        let truncated = !done && self.t >= self.cfg.horizon;
        if !self.ended {
            self.m.length = self.t;
            self.m.collisions += onsets;
            self.m.sparse_return += reward as f64;
            self.m.travelled += seen.moved;
            self.m.erroneous_steps += erroneous as usize;
            // Reach succeeds without carrying anything: its success steps are neither held nor lifted.
            let carries = self.cfg.task == Task::LiftPlace;
            self.m.held_steps += usize::from(carries && stage.reached(Stage::Held));
            self.m.lifted_steps += usize::from(carries && stage.reached(Stage::Lifted));
            self.m.success_steps += usize::from(stage.reached(Stage::Success));
            self.m.success |= success;
            self.ended = done || truncated;
        }
        Step {
            obs: self.observation(),
            reward,
            done,
            truncated,
            collision_onset,
            collisions: onsets,
            erroneous,
            success,
            path_delta: seen.path_delta,
            grasped: self.grasp.is_some(),
            stage,
        }
    }

    /// The stage the current state is in, given whether it is the success state.
    fn stage(&self, success: bool) -> Stage {
        if success {
            return Stage::Success;
        }
        if self.cfg.task != Task::LiftPlace || self.grasp.is_none() {
            return Stage::Free;
        }
        if self.cube_underside() > self.lift_height() { Stage::Lifted } else { Stage::Held }
    }

    /// Height of the cube's underside (m).
    fn cube_underside(&self) -> f64 {
        self.scene.cube_pose().translation.vector.z - self.cfg.layout.cube.half_size
    }

    /// How high the cube's underside must be to be carried over the obstacles (m).
    fn lift_height(&self) -> f64 {
        self.cfg.layout.obstacle_top() + 0.5 * self.cfg.path_clearance
    }

    /// The task part of the sparse reward: what the stage the step ends in pays, with the
    /// configured dense terms within it.
    fn stage_reward(&self, stage: Stage) -> f32 {
        let (cfg, layout) = (&self.cfg, &self.cfg.layout);
        let lift = cfg.lift_reward.max(cfg.grasp_reward);
        match stage {
            Stage::Success => cfg.success_reward,
            Stage::Free if cfg.reach_reward == 0.0 => 0.0,
            Stage::Free => {
                let d = (self.scene.cube_pose().translation.vector - self.tcp_position()).norm();
                cfg.reach_reward * (1.0 - (10.0 * d).tanh()) as f32
            }
            Stage::Held | Stage::Lifted => {
                let cube = self.scene.cube_pose().translation.vector;
                let xy = [cube.x, cube.y];
                if stage == Stage::Lifted || layout.over_goal(xy) {
                    lift + cfg.carry_reward * layout.carry_progress(xy) as f32
                } else {
                    self.held_low_reward(lift)
                }
            }
        }
    }

    /// What a held step below the lift height and off the goal earns: `grasp_reward`, or with
    /// the dense lift the share of the way to `lift` that the cube has risen.
    fn held_low_reward(&self, lift: f32) -> f32 {
        let cfg = &self.cfg;
        if !cfg.dense_lift {
            return cfg.grasp_reward;
        }
        let table = cfg.layout.table.top_z;
        let span = self.lift_height() - table;
        let risen = if span > 0.0 { ((self.cube_underside() - table) / span).clamp(0.0, 1.0) } else { 1.0 };
        cfg.grasp_reward + (lift - cfg.grasp_reward) * risen as f32
    }

    /// OSC_POSE-like: the action's pose delta applied to the grip site, then damped least
    /// squares to joint targets within the limits, then the joint velocity limits.
    fn joint_goal(&self, a: &[f64; 7]) -> [f64; DOF] {
        let tcp = arm::forward(&self.scene.base, &self.q).tcp;
        let dp = Vector3::new(a[0], a[1], a[2]) * self.cfg.max_translation;
        let dr = Vector3::new(a[3], a[4], a[5]) * self.cfg.max_rotation;
        let target = Isometry3::from_parts(
            Translation3::from(tcp.translation.vector + dp),
            UnitQuaternion::from_scaled_axis(dr) * tcp.rotation,
        );
        let q = arm::solve_ik(&self.scene.base, &self.q, &target, &INIT_Q, &self.ik);
        arm::limit_velocity(&self.q, &q, self.cfg.control_dt)
    }

    /// The model of the configured arm.
    fn model(&self) -> &'static dyn ArmModel {
        match self.cfg.arm {
            ArmKind::Kinematic => &kinematic::Kinematic,
            ArmKind::Dynamic => &dynamic::Dynamic,
        }
    }

    fn held_pose(&self, pose: &RobotPose) -> Option<Isometry3<f64>> {
        self.model().held_pose(self, pose)
    }

    /// Contact pairs now (within 2 mm, or blocking this step); returns how many of the
    /// counted ones are new. A pair that stays in contact is counted once.
    fn update_contacts(&mut self, blocked: Vec<Pair>) -> u32 {
        let pose = self.robot_pose();
        let mut now = self.scene.touching(&pose, self.held_pose(&pose).as_ref(), 0.002);
        for p in blocked {
            if !now.contains(&p) {
                now.push(p);
            }
        }
        now.retain(|p| self.scene.counts(*p));
        let onsets = now.iter().filter(|p| !self.contacts.contains(p)).count() as u32;
        self.contacts = now;
        onsets
    }

    fn tcp_position(&self) -> Vector3<f64> {
        arm::forward(&self.scene.base, &self.q).tcp.translation.vector
    }

    fn goal_vector(&self) -> Vector3<f64> {
        Vector3::from(self.cfg.layout.goal_point())
    }

    fn is_success(&self) -> bool {
        let cube = self.scene.cube_pose().translation.vector;
        match self.cfg.task {
            Task::Reach => (cube - self.tcp_position()).norm() < self.cfg.reach_tolerance,
            Task::LiftPlace => self.cfg.layout.in_goal([cube.x, cube.y, cube.z]),
        }
    }

    /// Remaining reference path length from the current state (see [`crate::path`]).
    fn remaining_path(&self) -> f64 {
        let clearance = self.cfg.path_clearance;
        let cube = self.scene.cube_pose().translation.vector;
        let tcp = self.tcp_position();
        let to_cube = path::feasible_length(&tcp, &cube, &self.obstacles, clearance);
        match (self.cfg.task, self.grasp.is_some()) {
            (Task::Reach, _) => to_cube,
            (Task::LiftPlace, true) => path::feasible_length(&cube, &self.goal_vector(), &self.obstacles, clearance),
            (Task::LiftPlace, false) => {
                to_cube + path::feasible_length(&cube, &self.goal_vector(), &self.obstacles, clearance)
            }
        }
    }

    fn observation(&self) -> Vec<f32> {
        let tcp = arm::forward(&self.scene.base, &self.q).tcp;
        let state = obs::State {
            q: &self.q,
            q_prev: &self.q_prev,
            dt: self.cfg.control_dt,
            tcp: &tcp,
            opening: self.opening,
            opening_prev: self.opening_prev,
            cube: &self.scene.cube_pose(),
            goal: self.goal_vector(),
            grasped: self.grasp.is_some(),
        };
        obs::build(&state)
    }
}

fn empty_metrics() -> EpisodeMetrics {
    EpisodeMetrics {
        success: false,
        path_efficiency: 0.0,
        collisions: 0,
        length: 0,
        sparse_return: 0.0,
        travelled: 0.0,
        reference_length: 0.0,
        erroneous_steps: 0,
        held_steps: 0,
        lifted_steps: 0,
        success_steps: 0,
    }
}

/// The cube's start pose: uniform in the start area, uniform yaw, resting on the table.
pub fn cube_start_pose(layout: &Layout, seed: u64) -> Isometry3<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let c = &layout.cube;
    let mut draw = |half: f64| if half > 0.0 { rng.random_range(-half..=half) } else { 0.0 };
    let x = c.start_center[0] + draw(c.start_half_extent[0]);
    let y = c.start_center[1] + draw(c.start_half_extent[1]);
    let yaw = draw(c.yaw_range);
    Isometry3::from_parts(
        Translation3::new(x, y, layout.table.top_z + c.half_size),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
    )
}

/// The reset seed of episode `i` (a splitmix64 step, so neighbouring seeds are unrelated).
pub fn episode_seed(seed: u64, i: usize) -> u64 {
    let mut z = seed.wrapping_add((i as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}
