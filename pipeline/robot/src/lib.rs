//! Robot: the rapier3d arm-and-obstacles environment of the paper's manipulation task, its
//! metrics, scripted and random policies, and MCAP episode recording with Foxglove channels.
//!
//! # Physics configuration (and why)
//!
//! Two arm models behind the same [`Env`] API, chosen by [`EnvConfig::arm`] (`arm =
//! "kinematic" | "dynamic"`, kinematic by default); both run 500 Hz physics (25 substeps of a
//! 20 Hz control step), the cube is a **dynamic** body and the table and obstacles fixed
//! colliders in both.
//!
//! **Kinematic** (the default): the arm is a chain of kinematic rapier bodies posed by the
//! Panda's forward kinematics at every substep; rapier simulates the cube (pushes, falls,
//! resting contacts). A substep whose pose would penetrate the table or an obstacle is not
//! taken, so obstacles stop the arm and the contact counts as a collision. Grasping uses a
//! documented attach rule (see [`env`]): closing on a cube between the jaws stops the fingers
//! at its faces and the cube then moves rigidly with the hand until the gripper opens.
//!
//! **Dynamic**: a rapier multibody (see [`scene`]): seven revolute joints with position
//! motors (target position and velocity ramped over the control step from the OSC-like
//! controller's joint goal; acceleration-based, 20 Hz natural frequency, damping ratio 1,
//! Panda's torque limits, Panda's joint limits), Panda's link masses with gravity
//! compensated (off for the links), fingers as bodies on prismatic joints with motors
//! (10 Hz, 20 N), contacts with the table, obstacles and cube resolved by rapier. Grasp: the
//! attach rule applied when both finger pads touch the cube (within 1.5 mm) under a closing
//! command; the cube is then welded to the hand (a fixed multibody joint) until the gripper
//! opens. Solver: 1 solver iteration, 2 PGS sweeps, 1 stabilisation sweep, CCD off, no
//! contact skin (`examples/arm_sweep.rs` measured the alternatives; each extra solver
//! iteration is one more internal substep rebuilding the multibody's mass matrix).
//!
//! Measured on this machine (2 shared cores, random actions, per CPU second of the process):
//! kinematic ~3,700-4,000 control steps/s, dynamic ~1,550-1,650 (robosuite Lift: 137 env
//! steps/s). The dynamic arm's cost is the multibody's mass matrix, rebuilt and factorised
//! at every 500 Hz substep (~45 % of the time). `enhanced-determinism` holds for both: same
//! seed and actions give bit-identical trajectories.

pub mod arm;
pub mod env;
mod error;
pub mod foxglove;
pub mod layout;
pub mod obs;
pub mod oracle;
pub mod path;
pub mod policy;
pub mod record;
pub mod scene;

pub use env::{ACTION_DIM, Env, EnvConfig, EpisodeMetrics, Stage, Step, Task, episode_seed};
pub use error::RobotError;
pub use layout::Layout;
pub use oracle::OracleConfig;
pub use scene::{ArmKind, DynamicsConfig};
