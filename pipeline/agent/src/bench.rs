//! Training throughput: environment steps plus their SAC updates per second.

use crate::pendulum::Pendulum;
use crate::{AgentError, Sac, SacConfig};
use std::time::Instant;

/// One measurement of [`bench_training`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SacBench {
    pub env: String,
    pub hidden: Vec<usize>,
    pub batch_size: usize,
    pub steps: usize,
    pub seconds: f64,
    pub steps_per_s: f64,
}

/// An environment behind one interface: reset to an observation, step an action.
trait BenchEnv {
    fn reset(&mut self, seed: u64) -> Vec<f32>;
    /// Observation, reward, terminal, episode over.
    fn step(&mut self, action: &[f32]) -> (Vec<f32>, f32, bool, bool);
}

impl BenchEnv for Pendulum {
    fn reset(&mut self, seed: u64) -> Vec<f32> {
        Pendulum::reset(self, seed).to_vec()
    }
    fn step(&mut self, action: &[f32]) -> (Vec<f32>, f32, bool, bool) {
        let (obs, r, truncated) = Pendulum::step(self, action.first().copied().unwrap_or(0.0));
        (obs.to_vec(), r, false, truncated)
    }
}

impl BenchEnv for robot::Env {
    fn reset(&mut self, seed: u64) -> Vec<f32> {
        robot::Env::reset(self, seed)
    }
    fn step(&mut self, action: &[f32]) -> (Vec<f32>, f32, bool, bool) {
        let a: [f32; 7] = std::array::from_fn(|i| action.get(i).copied().unwrap_or(0.0));
        let s = robot::Env::step(self, &a);
        (s.obs, s.reward, s.done, s.done || s.truncated)
    }
}

/// Time `steps` training steps (one env step + `cfg.updates_per_step` updates each) after
/// warm-up, on Pendulum (`"pendulum"`) or on the robot's lift-place task (`"lift-place"`).
/// The warm-up (`cfg.warmup_steps` steps, untimed) fills the buffer so that every timed step
/// runs its updates.
pub fn bench_training(env: &str, cfg: &SacConfig, steps: usize, seed: u64) -> Result<SacBench, AgentError> {
    let (mut e, obs_dim, act_dim): (Box<dyn BenchEnv>, usize, usize) = match env {
        "pendulum" => (Box::new(Pendulum::new()), 3, 1),
        "lift-place" => {
            let cfg = robot::EnvConfig::for_task(robot::Task::LiftPlace);
            (Box::new(robot::Env::new(cfg)?), robot::obs::OBS_DIM, robot::ACTION_DIM)
        }
        other => return Err(AgentError::UnknownEnv(other.to_string())),
    };
    let mut sac = Sac::new(obs_dim, act_dim, cfg.clone(), seed)?;
    let mut episode = 0u64;
    let mut obs = e.reset(seed);
    let mut run = |sac: &mut Sac, n: usize| -> Result<(), AgentError> {
        for _ in 0..n {
            let a = sac.explore(&obs);
            let (next, r, terminal, over) = e.step(&a);
            sac.observe(&obs, &a, r, &next, terminal)?;
            obs = if over {
                episode += 1;
                e.reset(seed.wrapping_add(episode))
            } else {
                next
            };
        }
        Ok(())
    };
    run(&mut sac, cfg.warmup_steps)?;
    let start = Instant::now();
    run(&mut sac, steps)?;
    let seconds = start.elapsed().as_secs_f64();
    Ok(SacBench {
        env: env.to_string(),
        hidden: cfg.hidden.clone(),
        batch_size: cfg.batch_size,
        steps,
        seconds,
        steps_per_s: steps as f64 / seconds.max(1e-12),
    })
}
