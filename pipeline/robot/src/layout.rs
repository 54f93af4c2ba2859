//! The scene description: table, robot base, cube start area, goal region, obstacles.
//!
//! It lives in `datasets/robot/layout.toml` (embedded as the default) so a profile can swap in
//! another scene without recompiling; every value is validated so a bad file fails at load with
//! the file and the field named, never later inside the simulation.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::RobotError;

/// The default layout file, compiled in so the crate works from any working directory.
pub const DEFAULT_LAYOUT_TOML: &str = include_str!("../../../datasets/robot/layout.toml");

/// The reach task's scene: the cube behind a wall, seen from the hand's start.
pub const REACH_LAYOUT_TOML: &str = include_str!("../../../datasets/robot/reach-over-wall.toml");

/// The lift profile's scene: the cube under the gripper's start, a low wall before the goal.
pub const LIFT_SHORT_LAYOUT_TOML: &str = include_str!("../../../datasets/robot/lift-short.toml");

/// The shipped layouts by the name a profile gives them (`layout = "NAME"`), with their files.
pub const BUILT_IN: &[(&str, &str, &str)] = &[
    ("lift-place", "datasets/robot/layout.toml", DEFAULT_LAYOUT_TOML),
    ("reach-over-wall", "datasets/robot/reach-over-wall.toml", REACH_LAYOUT_TOML),
    ("lift-short", "datasets/robot/lift-short.toml", LIFT_SHORT_LAYOUT_TOML),
];

/// The table: an axis-aligned box centred on the origin in x and y.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Table {
    pub half_x: f64,
    pub half_y: f64,
    pub top_z: f64,
    pub thickness: f64,
}

/// Where the arm's base (joint 1's frame before rotation) stands in the world.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotPlacement {
    pub base: [f64; 3],
}

/// The cube and the area its start pose is drawn from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CubeSpec {
    pub half_size: f64,
    pub density: f64,
    pub friction: f64,
    pub start_center: [f64; 2],
    pub start_half_extent: [f64; 2],
    pub yaw_range: f64,
}

/// The fixed goal region: a box standing on the table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GoalRegion {
    pub center: [f64; 2],
    pub half_extent: [f64; 2],
    pub height: f64,
}

/// A static box obstacle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Obstacle {
    pub name: String,
    pub center: [f64; 3],
    pub half_extent: [f64; 3],
}

/// The whole scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Layout {
    pub table: Table,
    pub robot: RobotPlacement,
    pub cube: CubeSpec,
    pub goal: GoalRegion,
    pub obstacles: Vec<Obstacle>,
}

impl Default for Layout {
    fn default() -> Self {
        Self::default_layout()
    }
}

impl Layout {
    /// The embedded `datasets/robot/layout.toml`.
    pub fn default_layout() -> Layout {
        Self::from_toml_str(DEFAULT_LAYOUT_TOML, "datasets/robot/layout.toml (embedded)")
            .expect("the embedded default layout is valid (tested)")
    }

    /// A shipped layout by name (see [`BUILT_IN`]).
    pub fn built_in(name: &str) -> Option<Layout> {
        let (_, file, text) = BUILT_IN.iter().find(|(n, _, _)| *n == name)?;
        Some(Self::from_toml_str(text, &format!("{file} (embedded)")).expect("the embedded layouts are valid (tested)"))
    }

    /// The shipped layout of a task, whose obstacles stand in the task's way.
    pub fn for_task(task: crate::Task) -> Layout {
        match task {
            crate::Task::Reach => Self::built_in("reach-over-wall").expect("built in"),
            crate::Task::LiftPlace => Self::default_layout(),
        }
    }

    /// Loads and validates a layout file.
    pub fn from_toml_path(p: &Path) -> Result<Layout, RobotError> {
        let text =
            std::fs::read_to_string(p).map_err(|source| RobotError::LayoutRead { path: p.to_path_buf(), source })?;
        Self::from_toml_str(&text, &p.display().to_string())
    }

    /// Parses and validates layout TOML; `origin` names the source in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Layout, RobotError> {
        let layout: Layout = toml::from_str(text)
            .map_err(|e| RobotError::LayoutParse { origin: origin.to_string(), message: e.to_string() })?;
        layout.validate().map_err(|message| RobotError::LayoutInvalid { origin: origin.to_string(), message })?;
        Ok(layout)
    }

    /// The tallest obstacle top, which the carry height of the scripted policy clears.
    pub fn obstacle_top(&self) -> f64 {
        self.obstacles.iter().map(|o| o.center[2] + o.half_extent[2]).fold(self.table.top_z, f64::max)
    }

    /// The goal point: the region's centre at the height of a cube resting on the table.
    pub fn goal_point(&self) -> [f64; 3] {
        let g = &self.goal;
        [g.center[0], g.center[1], self.table.top_z + self.cube.half_size]
    }

    /// Whether a cube centre lies in the goal region.
    pub fn in_goal(&self, p: [f64; 3]) -> bool {
        self.over_goal([p[0], p[1]]) && p[2] >= self.table.top_z && p[2] <= self.table.top_z + self.goal.height
    }

    /// Whether a horizontal position lies within the goal region's footprint, at any height.
    pub fn over_goal(&self, p: [f64; 2]) -> bool {
        let g = &self.goal;
        (p[0] - g.center[0]).abs() <= g.half_extent[0] && (p[1] - g.center[1]).abs() <= g.half_extent[1]
    }

    /// How far a cube centre at horizontal position `p` has come from the cube's start centre
    /// toward the goal centre: 1 at the goal, 0 at the start distance or beyond.
    pub fn carry_progress(&self, p: [f64; 2]) -> f64 {
        let (g, s) = (self.goal.center, self.cube.start_center);
        let start = (s[0] - g[0]).hypot(s[1] - g[1]);
        let d = (p[0] - g[0]).hypot(p[1] - g[1]);
        if start > 0.0 { (1.0 - d / start).max(0.0) } else { 0.0 }
    }

    /// Checks the scene is physically sensible; the message names the offending key.
    pub fn validate(&self) -> Result<(), String> {
        let t = &self.table;
        positive("table.half_x", t.half_x)?;
        positive("table.half_y", t.half_y)?;
        positive("table.thickness", t.thickness)?;
        finite("table.top_z", t.top_z)?;
        for (i, v) in self.robot.base.iter().enumerate() {
            finite(&format!("robot.base[{i}]"), *v)?;
        }
        self.validate_cube()?;
        self.validate_goal()?;
        self.validate_obstacles()
    }

    fn validate_cube(&self) -> Result<(), String> {
        let c = &self.cube;
        positive("cube.half_size", c.half_size)?;
        positive("cube.density", c.density)?;
        nonnegative("cube.friction", c.friction)?;
        nonnegative("cube.yaw_range", c.yaw_range)?;
        for i in 0..2 {
            nonnegative(&format!("cube.start_half_extent[{i}]"), c.start_half_extent[i])?;
            finite(&format!("cube.start_center[{i}]"), c.start_center[i])?;
        }
        let half = [self.table.half_x, self.table.half_y];
        for (i, h) in half.iter().enumerate() {
            if c.start_center[i].abs() + c.start_half_extent[i] + c.half_size > *h {
                return Err(format!("cube start area leaves the table along axis {i}"));
            }
        }
        Ok(())
    }

    fn validate_goal(&self) -> Result<(), String> {
        let g = &self.goal;
        positive("goal.height", g.height)?;
        for i in 0..2 {
            positive(&format!("goal.half_extent[{i}]"), g.half_extent[i])?;
            finite(&format!("goal.center[{i}]"), g.center[i])?;
        }
        if g.height < self.cube.half_size {
            return Err("goal.height must be at least cube.half_size (a resting cube is inside)".into());
        }
        Ok(())
    }

    fn validate_obstacles(&self) -> Result<(), String> {
        if self.obstacles.len() < 3 {
            return Err(format!("expected at least 3 [[obstacles]], found {}", self.obstacles.len()));
        }
        for (k, o) in self.obstacles.iter().enumerate() {
            for i in 0..3 {
                finite(&format!("obstacles[{k}].center[{i}]"), o.center[i])?;
                positive(&format!("obstacles[{k}].half_extent[{i}]"), o.half_extent[i])?;
            }
        }
        Ok(())
    }
}

fn finite(name: &str, v: f64) -> Result<(), String> {
    if v.is_finite() { Ok(()) } else { Err(format!("{name} must be finite, got {v}")) }
}

fn positive(name: &str, v: f64) -> Result<(), String> {
    if v.is_finite() && v > 0.0 { Ok(()) } else { Err(format!("{name} must be > 0, got {v}")) }
}

fn nonnegative(name: &str, v: f64) -> Result<(), String> {
    if v.is_finite() && v >= 0.0 { Ok(()) } else { Err(format!("{name} must be >= 0, got {v}")) }
}
