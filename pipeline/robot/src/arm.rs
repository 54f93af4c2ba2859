//! Kinematics of the Panda-like arm: modified DH forward kinematics, the geometric Jacobian,
//! and the damped-least-squares step that turns an end-effector pose target into joint targets.
//!
//! Everything here is `f64` and pure (no physics), so the controller and the tests share one
//! exact model; the rapier bodies are posed from these frames.

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

use rapier3d::na::{Isometry3, Matrix6, SMatrix, SVector, Translation3, UnitQuaternion, Vector3};

/// Number of arm joints.
pub const DOF: usize = 7;

/// Modified (Craig) DH parameters `(a_{i-1}, d_i, alpha_{i-1})` of joints 1..7 of the Panda.
pub const DH: [(f64, f64, f64); DOF] = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -FRAC_PI_2),
    (0.0, 0.316, FRAC_PI_2),
    (0.0825, 0.0, FRAC_PI_2),
    (-0.0825, 0.384, -FRAC_PI_2),
    (0.0, 0.0, FRAC_PI_2),
    (0.088, 0.0, FRAC_PI_2),
];
/// Joint 7 to the flange along its z axis.
pub const FLANGE_D: f64 = 0.107;
/// The Panda hand is mounted rotated by -45 degrees about the flange axis.
pub const HAND_YAW: f64 = -FRAC_PI_4;
/// Flange to the grip site (the point between the fingertips; Panda's TCP).
pub const TCP_OFFSET: f64 = 0.1034;

/// Joint position limits (rad), Franka's published values.
pub const Q_MIN: [f64; DOF] = [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973];
/// Upper joint position limits (rad).
pub const Q_MAX: [f64; DOF] = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973];
/// Joint velocity limits (rad/s).
pub const QD_MAX: [f64; DOF] = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61];
/// robosuite's initial joint configuration of the Panda: gripper above the table, pointing down.
pub const INIT_Q: [f64; DOF] = [0.0, PI / 16.0, 0.0, -FRAC_PI_2 - PI / 3.0, 0.0, PI - 0.2, FRAC_PI_4];
/// Kept clear of the hard limits so that clamping never parks a joint exactly on one.
pub const LIMIT_MARGIN: f64 = 1e-3;

/// A 6 x 7 Jacobian: rows are (linear; angular) velocity in the world frame.
pub type Jacobian = SMatrix<f64, 6, DOF>;

/// World poses of every frame along the chain for one configuration.
#[derive(Debug, Clone)]
pub struct Frames {
    /// Frame i (0-based) is the frame joint i+1 rotates about (its z axis).
    pub joints: [Isometry3<f64>; DOF],
    /// The flange (joint 7 frame moved by `FLANGE_D`).
    pub flange: Isometry3<f64>,
    /// The grip site: the hand frame (flange rotated by `HAND_YAW`) moved by `TCP_OFFSET`.
    /// Its y axis is the fingers' closing axis, its z axis points out of the hand.
    pub tcp: Isometry3<f64>,
}

/// One modified-DH transform: Rx(alpha) Tx(a) Rz(theta) Tz(d).
pub fn dh_transform(a: f64, d: f64, alpha: f64, theta: f64) -> Isometry3<f64> {
    Isometry3::rotation(Vector3::x() * alpha)
        * Isometry3::translation(a, 0.0, 0.0)
        * Isometry3::rotation(Vector3::z() * theta)
        * Isometry3::translation(0.0, 0.0, d)
}

/// Forward kinematics from the base pose.
pub fn forward(base: &Isometry3<f64>, q: &[f64; DOF]) -> Frames {
    let mut t = *base;
    let mut joints = [Isometry3::identity(); DOF];
    for (i, (&(a, d, alpha), &qi)) in DH.iter().zip(q).enumerate() {
        t *= dh_transform(a, d, alpha, qi);
        joints[i] = t;
    }
    let flange = t * Isometry3::translation(0.0, 0.0, FLANGE_D);
    let tcp = flange * Isometry3::rotation(Vector3::z() * HAND_YAW) * Isometry3::translation(0.0, 0.0, TCP_OFFSET);
    Frames { joints, flange, tcp }
}

/// Geometric Jacobian of the grip site: column i = (z_i x (p - o_i); z_i).
pub fn jacobian(frames: &Frames) -> Jacobian {
    let p = frames.tcp.translation.vector;
    let mut j = Jacobian::zeros();
    for (i, f) in frames.joints.iter().enumerate() {
        let z = f.rotation * Vector3::z();
        let lin = z.cross(&(p - f.translation.vector));
        j.fixed_view_mut::<3, 1>(0, i).copy_from(&lin);
        j.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
    }
    j
}

/// Clamps a configuration into the joint limits (minus `LIMIT_MARGIN`).
pub fn clamp_to_limits(q: &mut [f64; DOF]) {
    for i in 0..DOF {
        q[i] = q[i].clamp(Q_MIN[i] + LIMIT_MARGIN, Q_MAX[i] - LIMIT_MARGIN);
    }
}

/// Settings of the damped-least-squares solver.
#[derive(Debug, Clone, Copy)]
pub struct IkSettings {
    /// Damping lambda of `J^T (J J^T + lambda^2 I)^-1`: keeps steps bounded near singularities.
    pub damping: f64,
    /// Newton iterations per control step (the pose delta is at most 5 cm / 0.5 rad).
    pub iterations: usize,
    /// Gain of the null-space pull towards the rest pose, which keeps the redundant elbow
    /// from drifting into joint limits over long episodes.
    pub null_gain: f64,
}

impl Default for IkSettings {
    fn default() -> Self {
        Self { damping: 0.05, iterations: 3, null_gain: 0.05 }
    }
}

/// Pose error (position; rotation as a scaled axis) of `current` towards `target`.
pub fn pose_error(target: &Isometry3<f64>, current: &Isometry3<f64>) -> SVector<f64, 6> {
    let dp = target.translation.vector - current.translation.vector;
    let dr = (target.rotation * current.rotation.inverse()).scaled_axis();
    SVector::<f64, 6>::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

/// Joint configuration that moves the grip site towards `target`, from `q`, within the limits.
pub fn solve_ik(
    base: &Isometry3<f64>,
    q: &[f64; DOF],
    target: &Isometry3<f64>,
    rest: &[f64; DOF],
    s: &IkSettings,
) -> [f64; DOF] {
    let mut qn = *q;
    for _ in 0..s.iterations {
        let frames = forward(base, &qn);
        let e = pose_error(target, &frames.tcp);
        let j = jacobian(&frames);
        let a: Matrix6<f64> = j * j.transpose() + Matrix6::identity() * (s.damping * s.damping);
        let Some(chol) = a.cholesky() else { break };
        let pinv = j.transpose() * chol.inverse();
        let mut dq = pinv * e;
        let null = SMatrix::<f64, DOF, DOF>::identity() - pinv * j;
        let pull = SVector::<f64, DOF>::from_fn(|i, _| s.null_gain * (rest[i] - qn[i]));
        dq += null * pull;
        for i in 0..DOF {
            qn[i] += dq[i];
        }
        clamp_to_limits(&mut qn);
    }
    qn
}

/// Scales a joint step so that no joint exceeds its velocity limit over `dt`.
pub fn limit_velocity(q: &[f64; DOF], target: &[f64; DOF], dt: f64) -> [f64; DOF] {
    let mut scale: f64 = 1.0;
    for i in 0..DOF {
        let step = (target[i] - q[i]).abs();
        let max = QD_MAX[i] * dt;
        if step > max {
            scale = scale.min(max / step);
        }
    }
    std::array::from_fn(|i| q[i] + (target[i] - q[i]) * scale)
}

/// Converts an f64 isometry to rapier's f32 pose.
pub fn to_pose(iso: &Isometry3<f64>) -> rapier3d::math::Pose {
    use rapier3d::math::{Rotation, Vector};
    let t = iso.translation.vector;
    let q = iso.rotation.quaternion().coords; // (i, j, k, w)
    rapier3d::math::Pose::from_parts(
        Vector::new(t.x as f32, t.y as f32, t.z as f32),
        Rotation::from_xyzw(q.x as f32, q.y as f32, q.z as f32, q.w as f32).normalize(),
    )
}

/// Converts rapier's f32 pose to an f64 isometry.
pub fn from_pose(p: &rapier3d::math::Pose) -> Isometry3<f64> {
    let t = p.translation;
    let r = p.rotation;
    Isometry3::from_parts(
        Translation3::new(t.x as f64, t.y as f64, t.z as f64),
        UnitQuaternion::from_quaternion(rapier3d::na::Quaternion::new(r.w as f64, r.x as f64, r.y as f64, r.z as f64)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Vector3<f64>, b: [f64; 3], tol: f64) -> bool {
        (a - Vector3::from(b)).norm() < tol
    }

    /// At q = 0 the Panda's flange is at (a4 + a5 + a7, 0, d1 + d3 + d5 - d_flange) =
    /// (0.088, 0, 0.926), pointing straight down; the grip site 0.1034 m below it.
    #[test]
    fn fk_zero_pose_matches_hand_computation() {
        let f = forward(&Isometry3::identity(), &[0.0; DOF]);
        assert!(close(f.flange.translation.vector, [0.088, 0.0, 0.926], 1e-9));
        assert!(close(f.tcp.translation.vector, [0.088, 0.0, 0.926 - 0.1034], 1e-9));
        let z = f.tcp.rotation * Vector3::z();
        assert!((z - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-9);
    }

    /// q4 = -pi/2 alone turns everything after joint 4 (axis -y through (0.0825, 0, 0.649))
    /// by +90 degrees about +y: the offset (0.0055, 0, 0.277) to the flange becomes
    /// (0.277, 0, -0.0055), so the flange is at (0.3595, 0, 0.6435).
    #[test]
    fn fk_elbow_pose_matches_hand_computation() {
        let mut q = [0.0; DOF];
        q[3] = -FRAC_PI_2;
        let f = forward(&Isometry3::identity(), &q);
        assert!(close(f.flange.translation.vector, [0.3595, 0.0, 0.6435], 1e-9));
        assert!(close(f.joints[3].rotation * Vector3::z(), [0.0, -1.0, 0.0], 1e-9));
    }

    /// robosuite's initial pose: joints 1, 3, 5 at zero keep the arm in the x-z plane, so the
    /// flange follows from a planar chain of the DH offsets turned by the pitches of joints
    /// 2, 4 and 6 (axes +y, -y, -y), computed here without the DH code.
    #[test]
    fn fk_initial_pose_planar_chain() {
        let f = forward(&Isometry3::identity(), &INIT_Q);
        // Planar chain in x-z with pitch angles about +y: joint 2 tilts by q2, joint 4
        // (axis -y) by -q4, joint 6 (axis -y after the wrist) by -q6.
        let (q2, q4, q6) = (INIT_Q[1], INIT_Q[3], INIT_Q[5]);
        let rot = |v: [f64; 2], th: f64| [v[0] * th.cos() + v[1] * th.sin(), -v[0] * th.sin() + v[1] * th.cos()];
        let add = |a: [f64; 2], b: [f64; 2]| [a[0] + b[0], a[1] + b[1]];
        let shoulder = [0.0, 0.333];
        let p4 = add(shoulder, rot([0.0825, 0.316], q2));
        let p6 = add(p4, rot([-0.0825, 0.384], q2 - q4));
        let flange = add(p6, rot([0.088, -0.107], q2 - q4 - q6));
        assert!(
            close(f.flange.translation.vector, [flange[0], 0.0, flange[1]], 1e-9),
            "{}",
            f.flange.translation.vector
        );
        assert!(close(f.joints[5].translation.vector, [p6[0], 0.0, p6[1]], 1e-9));
        // robosuite's pose holds the gripper 11.3 degrees off vertical (pitch q2 - q4 - q6).
        let z = f.tcp.rotation * Vector3::z();
        assert!(z.z < -0.97, "tool axis {z}");
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let base = Isometry3::identity();
        let f0 = forward(&base, &INIT_Q);
        let j = jacobian(&f0);
        for i in 0..DOF {
            let mut q = INIT_Q;
            q[i] += 1e-6;
            let f1 = forward(&base, &q);
            let d = (f1.tcp.translation.vector - f0.tcp.translation.vector) / 1e-6;
            assert!((d - j.fixed_view::<3, 1>(0, i)).norm() < 1e-5, "column {i}");
        }
    }

    #[test]
    fn ik_reaches_a_nearby_target() {
        let base = Isometry3::identity();
        let f0 = forward(&base, &INIT_Q);
        let target = Isometry3::from_parts(
            Translation3::from(f0.tcp.translation.vector + Vector3::new(0.03, -0.02, -0.04)),
            f0.tcp.rotation,
        );
        let q = solve_ik(&base, &INIT_Q, &target, &INIT_Q, &IkSettings::default());
        let f1 = forward(&base, &q);
        assert!(pose_error(&target, &f1.tcp).norm() < 2e-3);
    }
}
