//! The error oracle: the stand-in for a person watching the robot, who sees an action as
//! erroneous or correct. Its verdict decides which class of EEG epoch the feedback draws.
//!
//! An observer judges progress along the route the task needs, not the straight line to
//! the target: the reference is the obstacle-aware remaining path of [`crate::path`], the
//! same one path efficiency uses. A step is erroneous when it
//! - starts a collision (robot, or what it holds, against an obstacle or the table);
//! - makes less progress than `min_alignment` times the distance the grip site moved, less
//!   `tolerance`: losing more than `tolerance` of progress is always an error, and a long
//!   move must mostly follow the route (a hand heading straight into a post still shortens
//!   the over-the-top path a little, so "does not lose progress" alone would call it correct
//!   until it touches);
//! - with `idle_is_error`, does nothing at all (no grip-site motion, no turn of the hand, no
//!   finger motion) while the task is not in its success state.

use serde::{Deserialize, Serialize};

/// How the oracle judges a step; every field has a default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OracleConfig {
    /// Progress a step may lose, or fall short of `min_alignment` times its motion, before
    /// it is an error (m).
    pub tolerance: f64,
    /// A step must shorten the remaining path by this fraction of the distance the grip
    /// site moved, less `tolerance` (0: losing no more than `tolerance` will do; 1: only the
    /// shortest route).
    pub min_alignment: f64,
    /// Grip-site motion below this counts as standing still (m).
    pub idle_distance: f64,
    /// Hand rotation below this counts as standing still (rad).
    pub idle_rotation: f64,
    /// Finger motion below this counts as standing still (m).
    pub idle_fingers: f64,
    /// Standing still outside the success state is an error (an observer waiting for the
    /// robot to get on with the task); `false` calls it correct.
    pub idle_is_error: bool,
}

impl Default for OracleConfig {
    fn default() -> Self {
        OracleConfig {
            tolerance: 0.005,
            min_alignment: 0.3,
            idle_distance: 0.002,
            idle_rotation: 0.02,
            idle_fingers: 0.001,
            idle_is_error: true,
        }
    }
}

/// What the oracle sees of one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observed {
    pub collision_onset: bool,
    /// Remaining path after the step minus before it (m; positive: farther to go).
    pub path_delta: f64,
    /// Distance the grip site moved (m).
    pub moved: f64,
    /// Angle the hand turned (rad).
    pub rotated: f64,
    /// Change of the finger opening (m, absolute).
    pub fingers: f64,
    /// The task is in its success state at the end of the step.
    pub success: bool,
}

impl OracleConfig {
    /// Checks every value; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        for (name, v) in [
            ("oracle.tolerance", self.tolerance),
            ("oracle.idle_distance", self.idle_distance),
            ("oracle.idle_rotation", self.idle_rotation),
            ("oracle.idle_fingers", self.idle_fingers),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be finite and >= 0, got {v}"));
            }
        }
        if !(0.0..=1.0).contains(&self.min_alignment) {
            return Err(format!("oracle.min_alignment must be in [0, 1], got {}", self.min_alignment));
        }
        Ok(())
    }

    /// Whether an observer would call the step erroneous.
    pub fn is_erroneous(&self, s: &Observed) -> bool {
        if s.collision_onset || -s.path_delta < self.min_alignment * s.moved - self.tolerance {
            return true;
        }
        if s.moved > self.idle_distance {
            return false;
        }
        let idle = s.rotated <= self.idle_rotation && s.fingers <= self.idle_fingers;
        idle && !s.success && self.idle_is_error
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(path_delta: f64, moved: f64) -> Observed {
        Observed { collision_onset: false, path_delta, moved, rotated: 0.0, fingers: 0.0, success: false }
    }

    #[test]
    fn moving_along_the_route_is_correct_and_across_it_is_not() {
        let o = OracleConfig::default();
        assert!(!o.is_erroneous(&step(-0.04, 0.05)), "80 % of the motion is progress");
        assert!(o.is_erroneous(&step(-0.005, 0.05)), "10 % of a long motion is progress");
        assert!(!o.is_erroneous(&step(-0.001, 0.01)), "a short move within the tolerance");
        assert!(o.is_erroneous(&step(0.01, 0.05)), "losing progress");
        assert!(o.is_erroneous(&step(0.006, 0.0)), "losing progress without moving (the cube was pushed away)");
    }

    #[test]
    fn standing_still_is_an_error_only_when_the_setting_says_so_and_not_at_the_goal() {
        let o = OracleConfig::default();
        assert!(o.is_erroneous(&step(0.0, 0.0)));
        assert!(!o.is_erroneous(&Observed { success: true, ..step(0.0, 0.0) }));
        assert!(!o.is_erroneous(&Observed { fingers: 0.01, ..step(0.0, 0.0) }), "closing the gripper is an action");
        let lenient = OracleConfig { idle_is_error: false, ..o };
        assert!(!lenient.is_erroneous(&step(0.0, 0.0)));
    }

    #[test]
    fn a_collision_onset_is_always_an_error() {
        let o = OracleConfig { idle_is_error: false, ..OracleConfig::default() };
        assert!(o.is_erroneous(&Observed { collision_onset: true, ..step(-0.05, 0.05) }));
    }

    #[test]
    fn out_of_range_settings_name_their_field() {
        let bad = OracleConfig { min_alignment: 1.5, ..OracleConfig::default() };
        assert!(bad.validate().unwrap_err().contains("oracle.min_alignment"));
        let bad = OracleConfig { tolerance: f64::NAN, ..OracleConfig::default() };
        assert!(bad.validate().unwrap_err().contains("oracle.tolerance"));
    }
}
