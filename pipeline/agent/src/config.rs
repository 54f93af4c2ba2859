//! SAC hyperparameters, with stable-baselines3's defaults.

use crate::AgentError;
use crate::policy::SquashCorrection;
use serde::{Deserialize, Serialize};

/// SAC hyperparameters. Every field has stable-baselines3's default, so a config file only
/// names what it changes (`#[serde(default)]`), and a misspelt key is an error rather than a
/// silently ignored setting (`deny_unknown_fields`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SacConfig {
    /// Hidden layer widths of the actor and of each critic (ReLU MLPs).
    pub hidden: Vec<usize>,
    /// Transitions per gradient step, sampled uniformly with replacement.
    pub batch_size: usize,
    /// Replay capacity; the oldest transition is overwritten when full.
    pub buffer_size: usize,
    /// SB3's `learning_starts`: uniform random actions while fewer transitions than this have
    /// been observed, and no update until more than this have.
    pub warmup_steps: usize,
    /// Gradient steps per environment step after warm-up. Fractional ratios accumulate
    /// deterministically (0.4 gives 2 updates every 5 steps).
    pub updates_per_step: f64,
    /// Discount.
    pub gamma: f64,
    /// Polyak coefficient of the target critics (`target = (1 - tau) target + tau online`).
    pub tau: f64,
    /// Adam step size of the actor.
    pub actor_lr: f64,
    /// Adam step size of the twin critics.
    pub critic_lr: f64,
    /// Adam step size of log alpha.
    pub alpha_lr: f64,
    /// Initial entropy coefficient (SB3's `ent_coef = "auto"` starts at 1).
    pub init_alpha: f64,
    /// Entropy target of the automatic tuning; `None` means `-act_dim` (SB3's default).
    pub target_entropy: Option<f64>,
    /// Lower clamp of the actor's log standard deviation.
    pub log_std_min: f64,
    /// Upper clamp of the actor's log standard deviation.
    pub log_std_max: f64,
    /// How the log-probability's tanh correction is computed: `epsilon` (SB3's) or `exact`.
    pub squash_correction: SquashCorrection,
}

impl Default for SacConfig {
    fn default() -> Self {
        SacConfig {
            hidden: vec![256, 256],
            batch_size: 256,
            buffer_size: 1_000_000,
            warmup_steps: 100,
            updates_per_step: 1.0,
            gamma: 0.99,
            tau: 0.005,
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            alpha_lr: 3e-4,
            init_alpha: 1.0,
            target_entropy: None,
            log_std_min: -20.0,
            log_std_max: 2.0,
            squash_correction: SquashCorrection::Epsilon,
        }
    }
}

/// Largest accepted layer width and batch: far above any sensible SAC, low enough that the
/// buffers' sizes cannot overflow.
const MAX_WIDTH: usize = 1 << 16;

impl SacConfig {
    /// Checks every value; the message names the field, its value and the accepted range.
    pub fn validate(&self) -> Result<(), AgentError> {
        let bad = |m: String| Err(AgentError::Config(m));
        if self.hidden.is_empty() {
            return bad("hidden must list at least one layer width".into());
        }
        if let Some(w) = self.hidden.iter().find(|&&w| w == 0 || w > MAX_WIDTH) {
            return bad(format!("hidden widths must be in 1..={MAX_WIDTH}, got {w}"));
        }
        if self.batch_size == 0 || self.batch_size > MAX_WIDTH {
            return bad(format!("batch_size must be in 1..={MAX_WIDTH}, got {}", self.batch_size));
        }
        if self.buffer_size == 0 {
            return bad("buffer_size must be >= 1".into());
        }
        in_range("updates_per_step", self.updates_per_step, 0.0, 1e6)?;
        in_range("gamma", self.gamma, 0.0, 1.0)?;
        in_range("tau", self.tau, 0.0, 1.0)?;
        in_range("actor_lr", self.actor_lr, 0.0, f64::MAX)?;
        in_range("critic_lr", self.critic_lr, 0.0, f64::MAX)?;
        in_range("alpha_lr", self.alpha_lr, 0.0, f64::MAX)?;
        if !(self.init_alpha > 0.0 && self.init_alpha.is_finite()) {
            return bad(format!("init_alpha must be finite and > 0, got {}", self.init_alpha));
        }
        if let Some(h) = self.target_entropy
            && !h.is_finite()
        {
            return bad(format!("target_entropy must be finite, got {h}"));
        }
        let (lo, hi) = (self.log_std_min, self.log_std_max);
        if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
            return bad(format!("need finite log_std_min <= log_std_max, got {lo} and {hi}"));
        }
        Ok(())
    }
}

fn in_range(name: &str, v: f64, lo: f64, hi: f64) -> Result<(), AgentError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(AgentError::Config(format!("{name} must be in [{lo}, {hi}], got {v}")))
    }
}
