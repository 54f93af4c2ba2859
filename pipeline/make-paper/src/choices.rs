//! The fixed choices of command-line options, so that `--help` lists them and clap refuses
//! anything else (exit 2) before the robot crate's own parsing (`FromStr`) turns them into types.

/// `robot::Task`.
pub const TASKS: [&str; 2] = ["lift-place", "reach"];
/// `robot::ArmKind`.
pub const ARMS: [&str; 2] = ["kinematic", "dynamic"];
/// `robot::policy::PolicyKind`.
pub const POLICIES: [&str; 3] = ["scripted", "straight", "random"];
