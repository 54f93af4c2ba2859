//! How far each run's training got through the task's chain: grasp the cube, lift it over the
//! obstacles, put it in the goal.
//!
//! A learner that never puts the cube in the goal may still have learned to hold it, or to
//! lift it; its return does not say which link of the chain it stalls at. The environment
//! counts, per training episode, the steps that ended at or beyond each stage (`held_steps`,
//! `lifted_steps`, `success_steps` of `episodes.parquet`; a lifted step counts as held, a step
//! in the goal as both), and this module turns them into shares per run: of the training
//! episodes that reached each stage at least once, and of the training steps spent there,
//! over the whole run and over its last tenth of training episodes, where the policy is
//! closest to what it ended as.

use polars::prelude::DataFrame;

/// The share of a run's training episodes, at its end, that the "last" window covers.
pub const LAST_WINDOW_SHARE: f64 = 0.1;

/// One training episode's length and stage counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct EpisodeStages {
    pub timestep: u64,
    pub length: u32,
    pub held_steps: u32,
    pub lifted_steps: u32,
    pub success_steps: u32,
}

/// Sums over a window of training episodes: how many episodes and steps, and, per stage (indexed
/// by [`TaskStage::index`]), how many of them reached it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StageTally {
    pub episodes: u64,
    pub steps: u64,
    /// Episodes with at least one step at or beyond the stage.
    pub reached_episodes: [u64; 3],
    /// Steps that ended at or beyond the stage.
    pub steps_at: [u64; 3],
}

/// A stage of the chain, for reading a [`StageTally`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TaskStage {
    Held,
    Lifted,
    Goal,
}

impl TaskStage {
    pub const ALL: [TaskStage; 3] = [TaskStage::Held, TaskStage::Lifted, TaskStage::Goal];

    /// The stage's place in the chain, and in a [`StageTally`]'s arrays.
    pub fn index(self) -> usize {
        self as usize
    }
}

impl EpisodeStages {
    /// The episode's steps that ended at or beyond `stage`.
    fn steps_at(&self, stage: TaskStage) -> u32 {
        match stage {
            TaskStage::Held => self.held_steps,
            TaskStage::Lifted => self.lifted_steps,
            TaskStage::Goal => self.success_steps,
        }
    }
}

impl StageTally {
    /// The sums over `episodes`.
    pub fn of(episodes: &[EpisodeStages]) -> StageTally {
        let mut t = StageTally::default();
        for e in episodes {
            t.episodes += 1;
            t.steps += u64::from(e.length);
            for stage in TaskStage::ALL {
                let at = e.steps_at(stage);
                t.reached_episodes[stage.index()] += u64::from(at > 0);
                t.steps_at[stage.index()] += u64::from(at);
            }
        }
        t
    }

    /// Share of the episodes with at least one step at or beyond `stage`; `None` without
    /// episodes.
    pub fn episode_share(&self, stage: TaskStage) -> Option<f64> {
        share(self.reached_episodes[stage.index()], self.episodes)
    }

    /// Share of the steps that ended at or beyond `stage`; `None` without steps.
    pub fn step_share(&self, stage: TaskStage) -> Option<f64> {
        share(self.steps_at[stage.index()], self.steps)
    }
}

fn share(part: u64, whole: u64) -> Option<f64> {
    (whole > 0).then(|| part as f64 / whole as f64)
}

/// One run's progress through the task, over all its training episodes and over the last
/// [`LAST_WINDOW_SHARE`] of them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TaskProgress {
    pub whole: StageTally,
    pub last: StageTally,
}

impl TaskProgress {
    /// From a run's training episodes in training order. The last window is the last
    /// `ceil(n / 10)` episodes, so a run with any episode has at least one there.
    pub fn new(episodes: &[EpisodeStages]) -> TaskProgress {
        let n = episodes.len();
        let last = (n as f64 * LAST_WINDOW_SHARE).ceil() as usize;
        TaskProgress { whole: StageTally::of(episodes), last: StageTally::of(&episodes[n - last.min(n)..]) }
    }

    /// Whether the run's task has stages to report: some training step held the cube (the
    /// reach task never does).
    pub fn has_stages(&self) -> bool {
        self.whole.steps_at[TaskStage::Held.index()] > 0
    }
}

/// The training episodes of an `episodes` table in training order (by timestep).
pub fn episode_stages(episodes: &DataFrame) -> polars::error::PolarsResult<Vec<EpisodeStages>> {
    let u32s = |name: &str| -> polars::error::PolarsResult<Vec<u32>> {
        Ok(episodes.column(name)?.u32()?.iter().map(|v| v.unwrap_or(0)).collect())
    };
    let timestep: Vec<u64> = episodes.column("timestep")?.u64()?.iter().map(|v| v.unwrap_or(0)).collect();
    let (length, held, lifted, success) =
        (u32s("length")?, u32s("held_steps")?, u32s("lifted_steps")?, u32s("success_steps")?);
    let mut rows: Vec<EpisodeStages> = (0..timestep.len())
        .map(|i| EpisodeStages {
            timestep: timestep[i],
            length: length[i],
            held_steps: held[i],
            lifted_steps: lifted[i],
            success_steps: success[i],
        })
        .collect();
    rows.sort_by_key(|r| r.timestep);
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ep(timestep: u64, held: u32, lifted: u32, success: u32) -> EpisodeStages {
        EpisodeStages { timestep, length: 100, held_steps: held, lifted_steps: lifted, success_steps: success }
    }

    #[test]
    fn shares_count_episodes_that_reached_a_stage_and_steps_spent_at_or_beyond_it() {
        let eps = [ep(100, 0, 0, 0), ep(200, 90, 0, 0), ep(300, 40, 20, 5), ep(400, 0, 0, 0)];
        let t = StageTally::of(&eps);
        assert_eq!(t.episode_share(TaskStage::Held), Some(0.5));
        assert_eq!(t.episode_share(TaskStage::Lifted), Some(0.25));
        assert_eq!(t.episode_share(TaskStage::Goal), Some(0.25));
        assert_eq!(t.step_share(TaskStage::Held), Some(130.0 / 400.0));
        assert_eq!(t.step_share(TaskStage::Lifted), Some(20.0 / 400.0));
        assert_eq!(t.step_share(TaskStage::Goal), Some(5.0 / 400.0));
    }

    #[test]
    fn the_last_window_is_the_last_tenth_of_episodes_rounded_up() {
        let mut eps: Vec<EpisodeStages> = (1..=11).map(|i| ep(i * 100, 0, 0, 0)).collect();
        eps[9] = ep(1000, 10, 0, 0);
        eps[10] = ep(1100, 10, 10, 0);
        let p = TaskProgress::new(&eps);
        assert_eq!((p.last.episodes, p.last.reached_episodes), (2, [2, 1, 0]));
        assert_eq!(p.whole.episodes, 11);
        assert_eq!(TaskProgress::new(&eps[..3]).last.episodes, 1);
    }

    #[test]
    fn a_run_without_episodes_has_no_shares_and_no_stages() {
        let p = TaskProgress::new(&[]);
        assert_eq!(p, TaskProgress::default());
        assert!(!p.has_stages());
        assert_eq!((p.whole.episode_share(TaskStage::Held), p.last.step_share(TaskStage::Goal)), (None, None));
    }
}
