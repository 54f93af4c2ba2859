//! `rollout[...]`: one SAC training run in the robot environment, logged to MCAP. The sparse
//! condition reads no decoder, so its key holds no subject: one run per seed, shared by every
//! subject's comparison. An RLIHF run reads its subject's feedback bank (`decoder` input).

use std::ops::ControlFlow;
use std::time::Duration;

use agent::rollout::RunEvent;
use engine::{CodeVersion, RunContext, Stage, StageFailure};
use serde::{Deserialize, Serialize};

use super::fail;

const EXPLICIT_VERSION: u32 = 1;
pub const NAME: &str = "rollout";
pub const DECODER_ROLE: &str = "decoder";
pub const LOG_FILE: &str = "rollout.mcap";
pub const SUMMARY_FILE: &str = "summary.json";
/// Seconds between a run's checkpoints (default 60; 0: at every episode's end). Where they go
/// and that they never change a result: `agent::resume`.
pub const CHECKPOINT_ENV: &str = "MAKE_PAPER_CHECKPOINT_SECS";

fn checkpoint_interval() -> Result<Duration, StageFailure> {
    let Ok(text) = std::env::var(CHECKPOINT_ENV) else { return Ok(Duration::from_secs(60)) };
    match text.trim().parse::<f64>() {
        Ok(secs) if secs.is_finite() && secs >= 0.0 => Ok(Duration::from_secs_f64(secs)),
        _ => Err(format!("{CHECKPOINT_ENV}={text:?}: expected a number of seconds >= 0").into()),
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RolloutInstance {
    /// `None`: the sparse condition; `Some(alpha)`: RLIHF with that weight.
    pub alpha: Option<f64>,
    /// The subject whose decoder gives the feedback (RLIHF only).
    pub subject: Option<String>,
    pub seed: u64,
    pub rollout: agent::rollout::RolloutConfig,
}

impl RolloutInstance {
    /// `sparse/seed1`, `a0.3/s02/seed1`: the instance label.
    pub fn label(&self) -> String {
        match (&self.alpha, &self.subject) {
            (Some(a), Some(s)) => format!("a{a}/{s}/seed{}", self.seed),
            _ => format!("sparse/seed{}", self.seed),
        }
    }
}

pub struct Rollout;

impl Stage for Rollout {
    fn name(&self) -> &str {
        NAME
    }

    fn code_version(&self) -> CodeVersion {
        super::versions::ROLLOUT.code_version(EXPLICIT_VERSION).with_platform(super::simd_platform())
    }

    fn run(&self, ctx: &RunContext) -> Result<(), StageFailure> {
        let p: RolloutInstance = ctx.params()?;
        let (condition, bank) = match p.alpha {
            None => (agent::rollout::Condition::Sparse, None),
            Some(alpha) => {
                let path = ctx.input(DECODER_ROLE)?.file(decoder::BANK_FILE);
                let bank = decoder::read_bank(&path).map_err(|e| fail(path.display(), e))?;
                let bank =
                    agent::feedback::FeedbackBank { subject: bank.subject, label: bank.label, p_error: bank.p_error };
                (agent::rollout::Condition::Rlihf { alpha }, Some(bank))
            }
        };
        let id = agent::rollout::RunIdentity { condition, subject: p.subject.clone(), seed: p.seed };
        ctx.log(format!(
            "{}: {} steps of {} (horizon {})",
            p.label(),
            p.rollout.total_steps,
            p.rollout.env.task,
            p.rollout.env.horizon
        ));
        let out = ctx.out_dir().join(LOG_FILE);
        let every = checkpoint_interval()?;
        let resume = ctx.resume_dir().map(|dir| agent::rollout::Resume { dir: dir.to_path_buf(), every });
        let mut events = |event| {
            match event {
                RunEvent::Progress { timestep, total } => {
                    ctx.progress(timestep, total);
                    if ctx.stop_requested() {
                        return ControlFlow::Break(());
                    }
                }
                RunEvent::Resumed { timestep } => ctx.log(format!("resumed from the checkpoint after step {timestep}")),
                RunEvent::Checkpointed { timestep } => ctx.log(format!("checkpoint after step {timestep}")),
                RunEvent::Discarded { reason } => ctx.log(format!("checkpoint not used, starting over: {reason}")),
            }
            ControlFlow::Continue(())
        };
        let summary = agent::rollout::run(&p.rollout, &id, bank.as_ref(), &out, resume.as_ref(), &mut events)
            .map_err(|e| fail(format!("rollout[{}]", p.label()), e))?;
        for (t, r) in &summary.evaluations {
            ctx.log(format!("eval at {t:>7}: mean env return {r:.3}"));
        }
        ctx.log(format!(
            "final: success {:.2}, mean env return {:.3}; {} episodes, {} updates, {} messages",
            summary.final_success_rate,
            summary.final_mean_env_return,
            summary.episodes,
            summary.updates,
            summary.messages
        ));
        let json = serde_json::to_vec_pretty(&summary).map_err(|e| fail(SUMMARY_FILE, e))?;
        std::fs::write(ctx.out_dir().join(SUMMARY_FILE), json).map_err(|e| fail(SUMMARY_FILE, e))?;
        Ok(())
    }
}
