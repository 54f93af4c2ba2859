//! The kinematic arm: each substep sets the joint angles along the ramp to the goal, and a
//! substep that would make the arm penetrate the table or an obstacle is not taken
//! (obstacles are rigid for the arm). A grasped cube moves rigidly with the hand.

use rapier3d::na::{Isometry3, Point3, Vector3};

use super::{ArmModel, Env};
use crate::arm::{self, DOF};
use crate::scene::{FINGER_MAX, Pair, RobotPose};

pub(super) struct Kinematic;

impl ArmModel for Kinematic {
    fn reset(&self, _env: &mut Env) {}

    fn actuate(&self, env: &mut Env, q_goal: &[f64; DOF], g: f64) -> Vec<Pair> {
        let o_goal = finger_goal(env, g);
        let blocked = simulate(env, q_goal, o_goal);
        maybe_attach(env, g);
        blocked
    }

    fn held_pose(&self, env: &Env, pose: &RobotPose) -> Option<Isometry3<f64>> {
        held_pose(env, pose)
    }
}

fn held_pose(env: &Env, pose: &RobotPose) -> Option<Isometry3<f64>> {
    env.grasp.map(|(g, _)| pose.frames.tcp * g)
}

/// The finger opening this step aims for: the command maps [-1, 1] to [open, closed],
/// limited by the finger speed and stopped by a cube between the jaws. Opening wider
/// than the holding width releases a held cube.
fn finger_goal(env: &mut Env, g: f64) -> f64 {
    let wanted = FINGER_MAX * 0.5 * (1.0 - g);
    let step = env.cfg.finger_speed * env.cfg.control_dt;
    let mut goal = wanted.clamp(env.opening - step, env.opening + step);
    if let Some((_, hold)) = env.grasp {
        if wanted > hold + 0.002 {
            env.grasp = None;
            env.scene.set_cube_held(false);
        } else {
            return hold;
        }
    }
    if let Some(contact) = jaw_contact(env) {
        goal = goal.max(contact);
    }
    goal
}

/// The opening at which the fingers touch a cube lying between the jaws, if one does.
/// The cube is between the jaws when its centre is within 1.5 cm of the pads' mid-plane,
/// within 1 cm of the jaw centre along the closing axis, and overlaps the pads' length
/// by at least 1 cm.
fn jaw_contact(env: &Env) -> Option<f64> {
    let tcp = arm::forward(&env.scene.base, &env.q).tcp;
    let cube = env.scene.cube_pose();
    let c = tcp.inverse_transform_point(&Point3::from(cube.translation.vector));
    if c.x.abs() > 0.015 || c.y.abs() > 0.01 || c.z < -0.055 || c.z > 0.02 {
        return None;
    }
    let axis = cube.rotation.inverse() * (tcp.rotation * Vector3::y());
    let extent = env.cfg.layout.cube.half_size * (axis.x.abs() + axis.y.abs() + axis.z.abs());
    let contact = extent + c.y.abs();
    (env.opening >= contact - 1e-3).then_some(contact)
}

/// The attach rule: a closing command with both fingers on the cube (the opening stopped
/// at the jaw contact) grasps it; from then on the cube moves rigidly with the hand.
fn maybe_attach(env: &mut Env, g: f64) {
    if env.grasp.is_some() || g <= 0.0 {
        return;
    }
    let Some(contact) = jaw_contact(env) else { return };
    let wanted = FINGER_MAX * 0.5 * (1.0 - g);
    if wanted < contact && env.opening <= contact + 1e-9 {
        let tcp = arm::forward(&env.scene.base, &env.q).tcp;
        env.grasp = Some((tcp.inverse() * env.scene.cube_pose(), env.opening));
        env.scene.set_cube_held(true);
    }
}

/// Runs the substeps towards the goal configuration; a substep whose pose would
/// penetrate the table or an obstacle is not taken and the arm stays where it was
/// (obstacles are rigid for the arm). Returns the pairs that blocked it.
fn simulate(env: &mut Env, q_goal: &[f64; DOF], o_goal: f64) -> Vec<Pair> {
    let (q0, o0) = (env.q, env.opening);
    env.q_prev = q0;
    env.opening_prev = o0;
    let start = env.robot_pose();
    let already = env.scene.touching(&start, held_pose(env, &start).as_ref(), 0.0);
    let n = env.cfg.substeps;
    let mut blocked: Vec<Pair> = Vec::new();
    let mut pose = start;
    for s in 1..=n {
        if blocked.is_empty() {
            let f = s as f64 / n as f64;
            let q: [f64; DOF] = std::array::from_fn(|i| q0[i] + f * (q_goal[i] - q0[i]));
            let o = o0 + f * (o_goal - o0);
            let cand = RobotPose::new(&env.scene.base, &q, o);
            let held = held_pose(env, &cand);
            let hits: Vec<Pair> =
                env.scene.touching(&cand, held.as_ref(), 0.0).into_iter().filter(|p| !already.contains(p)).collect();
            if hits.is_empty() {
                env.q = q;
                env.opening = o;
                pose = cand;
            } else {
                blocked = hits;
            }
        }
        env.scene.set_robot_targets(&pose);
        if let Some(h) = held_pose(env, &pose) {
            env.scene.set_cube_target(&h);
        }
        env.scene.step();
    }
    blocked
}
