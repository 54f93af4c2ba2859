//! Gymnasium's `Pendulum-v1`, exactly, as the quick learning check of the agent, and the
//! training loop that runs SAC on it.
//!
//! Dynamics (gymnasium 1.x `PendulumEnv`, state in f64 as numpy keeps it): g = 10, m = l = 1,
//! dt = 0.05, torque clipped to +-2, `thdot += (3 g / (2 l) sin th + 3 / (m l^2) u) dt`,
//! clipped to +-8, then `th += thdot dt`. Reward `-(angle_normalize(th)^2 + 0.1 thdot^2 +
//! 0.001 u^2)` from the state before the step. Observation `[cos th, sin th, thdot]` (f32).
//! Reset: `th ~ U(-pi, pi)`, `thdot ~ U(-1, 1)` from a ChaCha8 generator of the seed.
//! `TimeLimit` truncates after 200 steps; the pendulum never terminates.

use crate::{AgentError, Sac, SacConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;

const G: f64 = 10.0;
const M: f64 = 1.0;
const L: f64 = 1.0;
const DT: f64 = 0.05;
const MAX_SPEED: f64 = 8.0;
const MAX_TORQUE: f64 = 2.0;
/// Gymnasium's `max_episode_steps` for Pendulum-v1.
pub const HORIZON: usize = 200;

/// The pendulum's state and step count.
#[derive(Debug, Clone, PartialEq)]
pub struct Pendulum {
    th: f64,
    thdot: f64,
    t: usize,
}

impl Default for Pendulum {
    fn default() -> Self {
        Pendulum::new()
    }
}

/// `((x + pi) mod 2 pi) - pi` with Python's floored modulo.
fn angle_normalize(x: f64) -> f64 {
    (x + PI).rem_euclid(2.0 * PI) - PI
}

impl Pendulum {
    /// A pendulum hanging at rest; call [`Pendulum::reset`] to start an episode.
    pub fn new() -> Self {
        Pendulum { th: 0.0, thdot: 0.0, t: 0 }
    }

    /// Starts an episode from a state drawn with `seed`.
    pub fn reset(&mut self, seed: u64) -> [f32; 3] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        self.th = PI * (2.0 * crate::params::unit_f64(&mut rng) - 1.0);
        self.thdot = 2.0 * crate::params::unit_f64(&mut rng) - 1.0;
        self.t = 0;
        self.obs()
    }

    fn obs(&self) -> [f32; 3] {
        [self.th.cos() as f32, self.th.sin() as f32, self.thdot as f32]
    }

    /// One step with the agent's action in [-1, 1], scaled by 2 to a torque (NaN reads as
    /// 0). Returns the observation, the reward, and whether the time limit was reached.
    pub fn step(&mut self, action: f32) -> ([f32; 3], f32, bool) {
        let a = if action.is_nan() { 0.0 } else { action as f64 };
        let u = (a * MAX_TORQUE).clamp(-MAX_TORQUE, MAX_TORQUE);
        let cost = angle_normalize(self.th).powi(2) + 0.1 * self.thdot.powi(2) + 0.001 * u * u;
        let acc = 3.0 * G / (2.0 * L) * self.th.sin() + 3.0 / (M * L * L) * u;
        self.thdot = (self.thdot + acc * DT).clamp(-MAX_SPEED, MAX_SPEED);
        self.th += self.thdot * DT;
        self.t += 1;
        (self.obs(), -cost as f32, self.t >= HORIZON)
    }
}

/// Seeds of training and evaluation episodes: distinct 64-bit mixes of the run seed.
fn episode_seed(seed: u64, kind: u64, i: u64) -> u64 {
    let mut z = seed ^ kind.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ i.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Mean return of `episodes` deterministic episodes (the same start states at every
/// evaluation, so the curve's noise is the policy's, not the draw's).
pub fn evaluate_pendulum(sac: &Sac, seed: u64, episodes: usize) -> f64 {
    let mut env = Pendulum::new();
    let mut total = 0.0;
    for e in 0..episodes {
        let mut obs = env.reset(episode_seed(seed, 2, e as u64));
        loop {
            let a = sac.act_deterministic(&obs);
            let (next, r, truncated) = env.step(a[0]);
            total += r as f64;
            obs = next;
            if truncated {
                break;
            }
        }
    }
    total / episodes.max(1) as f64
}

/// Trains SAC on Pendulum for `steps`, evaluating `eval_episodes` deterministic episodes
/// every `eval_every` steps; returns (timestep, mean eval return) rows.
pub fn train_pendulum(
    cfg: &SacConfig,
    seed: u64,
    steps: usize,
    eval_every: usize,
    eval_episodes: usize,
) -> Result<Vec<(u64, f64)>, AgentError> {
    if eval_every == 0 || eval_episodes == 0 {
        return Err(AgentError::Config("eval_every and eval_episodes must be >= 1".into()));
    }
    let mut sac = Sac::new(3, 1, cfg.clone(), seed)?;
    let mut env = Pendulum::new();
    let mut episode = 0;
    let mut obs = env.reset(episode_seed(seed, 1, episode));
    let mut rows = Vec::new();
    for t in 1..=steps {
        let a = sac.explore(&obs);
        let (next, r, truncated) = env.step(a[0]);
        sac.observe(&obs, &a, r, &next, false)?;
        obs = next;
        if truncated {
            episode += 1;
            obs = env.reset(episode_seed(seed, 1, episode));
        }
        if t % eval_every == 0 {
            rows.push((t as u64, evaluate_pendulum(&sac, seed, eval_episodes)));
        }
    }
    Ok(rows)
}
