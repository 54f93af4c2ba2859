//! The dynamic arm: a rapier multibody whose joint and finger motors track ramps to the goal
//! over the control step, with bounded forces; what the arm touches pushes back. A grasped
//! cube is welded to the hand until the gripper opens.

use rapier3d::na::Isometry3;

use super::{ArmModel, Env};
use crate::arm::DOF;
use crate::scene::{FINGER_MAX, Pair, RobotPose};

pub(super) struct Dynamic;

impl ArmModel for Dynamic {
    fn reset(&self, env: &mut Env) {
        read_state(env);
        env.q_prev = env.q;
        env.opening_prev = env.opening;
    }

    fn actuate(&self, env: &mut Env, q_goal: &[f64; DOF], g: f64) -> Vec<Pair> {
        let o_goal = finger_goal(env, g);
        simulate(env, q_goal, o_goal);
        maybe_attach(env, g);
        Vec::new()
    }

    fn held_pose(&self, env: &Env, _pose: &RobotPose) -> Option<Isometry3<f64>> {
        env.grasp.map(|_| env.scene.cube_pose())
    }
}

/// The dynamic arm's joint angles and mean finger opening, read from the multibody.
fn read_state(env: &mut Env) {
    let (q, o) = env.scene.joint_state();
    env.q = q;
    env.opening = 0.5 * (o[0] + o[1]);
}

/// The dynamic arm's finger target: the command maps [-1, 1] to [open, closed], limited
/// by the finger speed; the fingers stop where they meet the cube (the motors' force is
/// bounded). While held, the target is the holding width; opening wider than it by more
/// than 2 mm releases the cube.
fn finger_goal(env: &mut Env, g: f64) -> f64 {
    let wanted = FINGER_MAX * 0.5 * (1.0 - g);
    let step = env.cfg.finger_speed * env.cfg.control_dt;
    if let Some((_, hold)) = env.grasp {
        if wanted > hold + 0.002 {
            env.grasp = None;
            env.scene.release_cube();
            env.opening_cmd = hold;
        } else {
            return hold;
        }
    }
    wanted.clamp(env.opening_cmd - step, env.opening_cmd + step)
}

/// The attach rule of the dynamic arm: a closing command with both finger pads within
/// 1.5 mm of the cube grasps it; the cube is then welded to the hand until the gripper
/// opens.
fn maybe_attach(env: &mut Env, g: f64) {
    if env.grasp.is_some() || g <= 0.0 {
        return;
    }
    let pose = env.robot_pose();
    let touch = |f| env.scene.finger_cube_distance(&pose, f) < 1.5e-3;
    if touch(0) && touch(1) {
        env.grasp = Some((pose.frames.tcp.inverse() * env.scene.cube_pose(), env.opening));
        env.scene.weld_cube();
    }
}

/// Runs the substeps of the dynamic arm: the joint motors' targets ramp from the
/// measured configuration to the goal over the control step (with the ramp's velocity
/// as their velocity target), the fingers' from their last target to `o_goal`.
fn simulate(env: &mut Env, q_goal: &[f64; DOF], o_goal: f64) {
    let (q0, o0) = (env.q, env.opening_cmd);
    env.q_prev = env.q;
    env.opening_prev = env.opening;
    let n = env.cfg.substeps;
    let dt = env.cfg.control_dt;
    let qd: [f64; DOF] = std::array::from_fn(|i| (q_goal[i] - q0[i]) / dt);
    let od = (o_goal - o0) / dt;
    for s in 1..=n {
        let f = s as f64 / n as f64;
        let q: [f64; DOF] = std::array::from_fn(|i| q0[i] + f * (q_goal[i] - q0[i]));
        env.scene.set_motor_targets(&q, &qd, o0 + f * (o_goal - o0), od);
        env.scene.step();
    }
    env.opening_cmd = o_goal;
    read_state(env);
}
