//! Robot: the rapier3d arm-and-obstacles environment of the paper's manipulation task, its
//! metrics, scripted and random policies, and MCAP episode recording with Foxglove channels.
//!
//! # Physics configuration (and why)
//!
//! The arm is a chain of **kinematic** rapier bodies posed by the Panda's forward kinematics
//! at every physics substep (500 Hz: 25 substeps of a 20 Hz control step); the cube is a
//! **dynamic** body, so pushes, falls and resting contacts are simulated by rapier, and the
//! table and obstacles are fixed colliders. Measured on this machine (ANCHORS.md): a dynamic
//! multibody arm costs ~500 control steps/s at 25 substeps with 4 solver iterations and ~1,470
//! with 1 iteration (94 % of it the multibody's mass matrix), a kinematic arm with a dynamic
//! cube 3,650-5,030. The RL runs need >= ~1,000 control steps/s beside the SAC updates, and the
//! OSC-like controller tracks joint targets exactly in robosuite's regime anyway, so the
//! kinematic arm is used. `benches/env_step.rs` (random actions, 25 substeps, 4 solver
//! iterations for the cube) measures 2,300-3,900 control steps/s here on the dev profile with
//! the machine shared (robosuite Lift: 137 env steps/s); recording to MCAP with all channels
//! runs at 1,000-1,700 steps/s.
//! What the kinematic arm loses (being pushed back by obstacles) is restored geometrically:
//! a substep whose pose would penetrate the table or an obstacle is not taken, so obstacles
//! stop the arm and the contact counts as a collision.
//!
//! Grasping uses a documented attach rule (see [`env`]): closing on a cube between the jaws
//! stops the fingers at its faces and the cube then moves rigidly with the hand until the
//! gripper opens.

pub mod arm;
pub mod env;
mod error;
pub mod foxglove;
pub mod layout;
pub mod obs;
pub mod path;
pub mod policy;
pub mod record;
pub mod scene;

pub use env::{ACTION_DIM, Env, EnvConfig, EpisodeMetrics, Step, Task};
pub use error::RobotError;
pub use layout::Layout;
