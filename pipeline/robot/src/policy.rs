//! Policies that drive the environment without learning: uniform random actions (the
//! exploration baseline) and a scripted controller that solves the tasks most of the time
//! (a smoke test of the controller, the grasp rule and the success checks, and demo data).

use std::str::FromStr;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::na::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::env::Task;
use crate::layout::Layout;
use crate::{RobotError, obs};

/// Which built-in policy to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PolicyKind {
    Random,
    /// Solves the task along an obstacle-aware route (over the obstacles).
    Scripted,
    /// Heads straight from where it is to the target (the cube, then the goal), ignoring the
    /// obstacles: the controller the obstacles are there to defeat.
    Straight,
}

impl FromStr for PolicyKind {
    type Err = RobotError;
    fn from_str(s: &str) -> Result<Self, RobotError> {
        match s {
            "random" => Ok(PolicyKind::Random),
            "scripted" => Ok(PolicyKind::Scripted),
            "straight" => Ok(PolicyKind::Straight),
            other => Err(RobotError::UnknownPolicy(other.to_string())),
        }
    }
}

/// Uniform actions in [-1, 1]^7 from a seeded generator.
pub fn random(seed: u64) -> impl FnMut(&[f32]) -> [f32; 7] {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    move |_obs: &[f32]| std::array::from_fn(|_| rng.random_range(-1.0f32..=1.0))
}

/// A policy: observation in, action out.
pub type BoxedPolicy = Box<dyn FnMut(&[f32]) -> [f32; 7]>;

/// A boxed policy of either kind.
pub fn make(kind: PolicyKind, task: Task, layout: &Layout, seed: u64) -> BoxedPolicy {
    match kind {
        PolicyKind::Random => Box::new(random(seed)),
        PolicyKind::Scripted => Box::new(scripted(task, layout)),
        PolicyKind::Straight => Box::new(straight(task)),
    }
}

/// Reads the named slice of an observation as f64.
fn get<const N: usize>(o: &[f32], name: &str) -> [f64; N] {
    let r = obs::slice(name).expect("known slice");
    std::array::from_fn(|i| o[r.start + i] as f64)
}

fn vec3(a: [f64; 3]) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

/// Action that moves the grip site towards `target` (straight, at most 5 cm per step),
/// turns the hand to point down with the fingers facing the cube's sides, and sets the
/// gripper command.
fn servo(o: &[f32], target: Vector3<f64>, gripper: f32) -> [f32; 7] {
    let eef = vec3(get::<3>(o, "eef_pos"));
    let v = (target - eef) / 0.05;
    let m = v.amax().max(1.0);
    let v = v / m;
    let r = orientation_error(o) / 0.5;
    let r = r / r.amax().max(1.0);
    [v.x as f32, v.y as f32, v.z as f32, r.x as f32, r.y as f32, r.z as f32, gripper]
}

/// Rotation (scaled axis, world frame) from the hand's orientation to the grasp
/// orientation: tool axis down, closing axis along one of the cube's horizontal face
/// normals, the one nearer the world x axis (so the 20 cm long hand lies across the robot's
/// reach and stays clear of the obstacle wall beside the cube), the nearer of its two signs.
fn orientation_error(o: &[f32]) -> Vector3<f64> {
    use std::f64::consts::FRAC_PI_2;
    let q = get::<4>(o, "eef_quat");
    let cur = UnitQuaternion::from_quaternion(rapier3d::na::Quaternion::new(q[3], q[0], q[1], q[2]));
    let c = get::<4>(o, "cube_quat");
    let cube = UnitQuaternion::from_quaternion(rapier3d::na::Quaternion::new(c[3], c[0], c[1], c[2]));
    let cx = cube * Vector3::x();
    let yaw = cx.y.atan2(cx.x);
    let yaw = yaw - (yaw / FRAC_PI_2).round() * FRAC_PI_2; // in [-45, 45] degrees
    let mut best: Option<(Vector3<f64>, f64)> = None;
    for k in 0..4 {
        // Closing axis y at this yaw; x = y cross z with the tool axis z pointing down.
        let a = yaw + k as f64 * FRAC_PI_2;
        let y = Vector3::new(a.cos(), a.sin(), 0.0);
        if y.x.abs() < std::f64::consts::FRAC_1_SQRT_2 - 1e-9 {
            continue;
        }
        let z = Vector3::new(0.0, 0.0, -1.0);
        let m = rapier3d::na::Matrix3::from_columns(&[y.cross(&z), y, z]);
        let err = (UnitQuaternion::from_matrix(&m) * cur.inverse()).scaled_axis();
        if best.is_none_or(|(_, n)| err.norm() < n) {
            best = Some((err, err.norm()));
        }
    }
    best.map(|b| b.0).unwrap_or_else(Vector3::zeros)
}

/// The scripted policy for a task in a layout (it reads only the observation, plus the
/// obstacles of the layout for its route).
pub fn scripted(task: Task, layout: &Layout) -> impl FnMut(&[f32]) -> [f32; 7] + use<> {
    let plan = CarryPlan {
        carry_z: layout.obstacle_top() + CARRY_CLEARANCE,
        place_z: layout.table.top_z + layout.cube.half_size + 0.005,
        obstacles: layout.obstacles.iter().map(|o| Footprint::of(o, [CARRY_CLEARANCE; 3])).collect(),
    };
    let walls: Vec<Footprint> =
        layout.obstacles.iter().map(|o| Footprint::of(o, [SIDE_CLEARANCE, SIDE_CLEARANCE, TOP_CLEARANCE])).collect();
    let clear_z = layout.obstacle_top() + 2.5 * TOP_CLEARANCE;
    let mut placing = false;
    move |o: &[f32]| match task {
        Task::Reach => reach_over(o, &walls, clear_z),
        Task::LiftPlace => lift_place_action(o, &plan, &mut placing),
    }
}

/// The straight-line policy: reach heads for the cube centre; lift-place grasps as the
/// scripted policy does (the approach from the start is free), then carries the cube straight
/// to the goal point at the height it was grasped.
pub fn straight(task: Task) -> impl FnMut(&[f32]) -> [f32; 7] + use<> {
    move |o: &[f32]| {
        let eef = vec3(get::<3>(o, "eef_pos"));
        let cube = vec3(get::<3>(o, "cube_pos"));
        match task {
            Task::Reach => servo(o, cube, -1.0),
            Task::LiftPlace if get::<1>(o, "grasped")[0] > 0.5 => {
                let goal = vec3(get::<3>(o, "goal_pos"));
                servo(o, goal + (eef - cube), 1.0)
            }
            Task::LiftPlace => approach(o, eef, cube),
        }
    }
}

/// How far the grip site keeps from an obstacle on its way over (m): sideways, the hand's
/// half-length (the hand may lie at 45 degrees to the wall); above, a margin.
const SIDE_CLEARANCE: f64 = 0.1;
const TOP_CLEARANCE: f64 = 0.02;

/// How far the held cube's centre keeps from an obstacle (m): the environment's default
/// `path_clearance`, so the carry follows the reference route.
const CARRY_CLEARANCE: f64 = 0.05;

/// An obstacle grown by the clearances.
struct Footprint {
    min: [f64; 3],
    max: [f64; 3],
}

impl Footprint {
    fn of(o: &crate::layout::Obstacle, grow: [f64; 3]) -> Footprint {
        Footprint {
            min: std::array::from_fn(|i| o.center[i] - o.half_extent[i] - grow[i]),
            max: std::array::from_fn(|i| o.center[i] + o.half_extent[i] + grow[i]),
        }
    }

    /// Whether the straight segment from `a` to `b` enters the grown box (sampled every
    /// few millimetres, fine enough for boxes of centimetres).
    fn crossed_by(&self, a: Vector3<f64>, b: Vector3<f64>) -> bool {
        (0..=100).any(|i| {
            let p = a + (b - a) * (i as f64 / 100.0);
            (0..3).all(|k| p[k] >= self.min[k] && p[k] <= self.max[k])
        })
    }
}

/// Reach along the route over the obstacles: while an obstacle lies between the hand and the
/// cube, first rise to the clearance height, then move over at that height; once past, the
/// nearly straight approach of [`reach_action`].
fn reach_over(o: &[f32], walls: &[Footprint], clear_z: f64) -> [f32; 7] {
    let cube = vec3(get::<3>(o, "cube_pos"));
    let eef = vec3(get::<3>(o, "eef_pos"));
    if !walls.iter().any(|w| w.crossed_by(eef, cube)) {
        return reach_action(o);
    }
    if eef.z < clear_z - 0.01 {
        return servo(o, Vector3::new(eef.x, eef.y, clear_z), -1.0);
    }
    servo(o, Vector3::new(cube.x, cube.y, clear_z), -1.0)
}

/// Nearly straight to the cube with open fingers, turning the hand on the way: aim 3 cm
/// above the cube until over it, so the fingertips come down around it, not onto it.
fn reach_action(o: &[f32]) -> [f32; 7] {
    let cube = vec3(get::<3>(o, "cube_pos"));
    let eef = vec3(get::<3>(o, "eef_pos"));
    let over = (cube.xy() - eef.xy()).norm() < 0.01;
    let target = if over { cube } else { cube + Vector3::new(0.0, 0.0, 0.03) };
    servo(o, target, -1.0)
}

/// Lift to the carry height, carry towards the goal until the straight line down to it is
/// clear of the obstacles, then along that line into the goal (the route the reference path
/// takes). Once descending it keeps descending: the dynamic arm's lag sways the cube, and
/// turning back up at every sway is what a clumsy operator does.
fn lift_place_action(o: &[f32], plan: &CarryPlan, placing: &mut bool) -> [f32; 7] {
    let eef = vec3(get::<3>(o, "eef_pos"));
    let cube = vec3(get::<3>(o, "cube_pos"));
    let goal = vec3(get::<3>(o, "goal_pos"));
    let grasped = get::<1>(o, "grasped")[0] > 0.5;
    if !grasped {
        *placing = false;
        return approach(o, eef, cube);
    }
    let place = Vector3::new(goal.x, goal.y, plan.place_z);
    *placing = *placing || !plan.obstacles.iter().any(|w| w.crossed_by(cube, place));
    let xy_err = (goal.xy() - cube.xy()).norm();
    let cube_target = if *placing {
        place
    } else if cube.z < plan.carry_z - 0.01 && xy_err > 0.05 {
        Vector3::new(cube.x, cube.y, plan.carry_z) // lift clear of the obstacles first
    } else {
        Vector3::new(goal.x, goal.y, plan.carry_z)
    };
    // Move the grip site so that the cube, not the hand, follows the plan.
    servo(o, cube_target + (eef - cube), 1.0)
}

/// What the scripted carry needs of the layout.
struct CarryPlan {
    carry_z: f64,
    place_z: f64,
    /// The obstacles grown by the held cube's clearance.
    obstacles: Vec<Footprint>,
}

/// Above the cube, then down around it with open fingers, then close.
fn approach(o: &[f32], eef: Vector3<f64>, cube: Vector3<f64>) -> [f32; 7] {
    let hover = cube.z + 0.1;
    let xy_err = (cube.xy() - eef.xy()).norm();
    let aligned = orientation_error(o).norm() < 0.05;
    if xy_err > 0.008 || !aligned {
        let z = if xy_err > 0.03 { hover.max(eef.z) } else { eef.z };
        return servo(o, Vector3::new(cube.x, cube.y, z), -1.0);
    }
    if (eef.z - cube.z).abs() > 0.004 {
        return servo(o, cube, -1.0);
    }
    servo(o, cube, 1.0)
}
