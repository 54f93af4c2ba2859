//! The observation vector, as a documented list of named slices (robosuite's Lift layout
//! plus the goal, the cube-to-goal vector and the grasp flag). The obstacles are fixed by the
//! layout and therefore not observed.
//!
//! | slice | len | content |
//! |---|---|---|
//! | `joint_pos` | 7 | joint angles (rad) |
//! | `joint_cos` | 7 | cos of the joint angles |
//! | `joint_sin` | 7 | sin of the joint angles |
//! | `joint_vel` | 7 | joint velocities over the last control step (rad/s) |
//! | `eef_pos` | 3 | grip site position, world (m) |
//! | `eef_quat` | 4 | grip site orientation, quaternion (x, y, z, w) |
//! | `gripper_qpos` | 2 | finger positions (+opening, -opening) (m) |
//! | `gripper_qvel` | 2 | finger velocities (m/s) |
//! | `cube_pos` | 3 | cube centre, world (m) |
//! | `cube_quat` | 4 | cube orientation (x, y, z, w) |
//! | `goal_pos` | 3 | goal point: the goal region's centre at resting-cube height (m) |
//! | `gripper_to_cube` | 3 | cube_pos - eef_pos (m) |
//! | `cube_to_goal` | 3 | goal_pos - cube_pos (m) |
//! | `grasped` | 1 | 1 while the gripper holds the cube, else 0 |

use std::ops::Range;

use rapier3d::na::{Isometry3, Vector3};

use crate::arm::DOF;

/// The named slices in order, with their lengths.
pub const OBS_SLICES: &[(&str, usize)] = &[
    ("joint_pos", 7),
    ("joint_cos", 7),
    ("joint_sin", 7),
    ("joint_vel", 7),
    ("eef_pos", 3),
    ("eef_quat", 4),
    ("gripper_qpos", 2),
    ("gripper_qvel", 2),
    ("cube_pos", 3),
    ("cube_quat", 4),
    ("goal_pos", 3),
    ("gripper_to_cube", 3),
    ("cube_to_goal", 3),
    ("grasped", 1),
];

/// Length of the observation vector.
pub const OBS_DIM: usize = 56;

/// The index range of a named slice.
pub fn slice(name: &str) -> Option<Range<usize>> {
    let mut start = 0;
    for &(n, len) in OBS_SLICES {
        if n == name {
            return Some(start..start + len);
        }
        start += len;
    }
    None
}

/// What an observation is built from.
pub struct State<'a> {
    pub q: &'a [f64; DOF],
    pub q_prev: &'a [f64; DOF],
    pub dt: f64,
    pub tcp: &'a Isometry3<f64>,
    pub opening: f64,
    pub opening_prev: f64,
    pub cube: &'a Isometry3<f64>,
    pub goal: Vector3<f64>,
    pub grasped: bool,
}

fn quat(iso: &Isometry3<f64>) -> [f64; 4] {
    let c = iso.rotation.quaternion().coords;
    [c.x, c.y, c.z, c.w]
}

/// Builds the vector in the order of [`OBS_SLICES`].
pub fn build(s: &State) -> Vec<f32> {
    let mut o: Vec<f64> = Vec::with_capacity(OBS_DIM);
    o.extend_from_slice(s.q);
    o.extend(s.q.iter().map(|q| q.cos()));
    o.extend(s.q.iter().map(|q| q.sin()));
    o.extend(s.q.iter().zip(s.q_prev).map(|(q, p)| (q - p) / s.dt));
    let eef = s.tcp.translation.vector;
    o.extend_from_slice(eef.as_slice());
    o.extend_from_slice(&quat(s.tcp));
    o.extend_from_slice(&[s.opening, -s.opening]);
    let ov = (s.opening - s.opening_prev) / s.dt;
    o.extend_from_slice(&[ov, -ov]);
    let cube = s.cube.translation.vector;
    o.extend_from_slice(cube.as_slice());
    o.extend_from_slice(&quat(s.cube));
    o.extend_from_slice(s.goal.as_slice());
    o.extend_from_slice((cube - eef).as_slice());
    o.extend_from_slice((s.goal - cube).as_slice());
    o.push(if s.grasped { 1.0 } else { 0.0 });
    debug_assert_eq!(o.len(), OBS_DIM);
    o.into_iter().map(|v| v as f32).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slices_tile_the_vector() {
        let total: usize = OBS_SLICES.iter().map(|s| s.1).sum();
        assert_eq!(total, OBS_DIM);
        assert_eq!(slice("joint_pos"), Some(0..7));
        assert_eq!(slice("grasped"), Some(55..56));
        assert_eq!(slice("cube_pos"), Some(39..42));
        assert_eq!(slice("nope"), None);
    }
}
