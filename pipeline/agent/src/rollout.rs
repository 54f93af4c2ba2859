//! One SAC training run in the robot environment, with periodic evaluations, logged to MCAP.
//!
//! The run is a function of its configuration, identity and feedback bank alone: training
//! episode `i` resets with `episode_seed(seed, i)`, every evaluation uses the same fixed set
//! of starts (so all conditions and seeds are scored on identical cubes), SAC and the
//! feedback draws have their own seeded generators.

use std::collections::VecDeque;
use std::ops::ControlFlow;
use std::path::Path;

use robot::env::{Env, EnvConfig};
use robot::episode_seed;
use robot::foxglove;
use serde::{Deserialize, Serialize};

use crate::feedback::{FeedbackBank, FeedbackSampler, shaping};
use crate::log::{
    EpisodeMessage, EpisodeScore, EvalMessage, RolloutLog, RunMessage, StageCounts, StepMessage, TrainMessage,
};
pub use crate::resume::Resume;
use crate::resume::{Checkpointer, Position, Restored};
use crate::{AgentError, Sac, SacConfig, UpdateStats};

/// Evaluation starts are drawn from this base seed, the same for every run.
const EVAL_SEED_BASE: u64 = 0x5EED_E7A1;

/// Which part of the environment's 7-D OSC_POSE action the agent controls.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Controller {
    /// All 7 dimensions: position delta, rotation delta, gripper (robosuite's OSC_POSE).
    OscPose,
    /// Position delta and gripper (4-D); the hand keeps its orientation (robosuite's
    /// OSC_POSITION). A smaller action space that short profiles can learn in.
    OscPosition,
}

impl Controller {
    pub fn action_dim(self) -> usize {
        match self {
            Controller::OscPose => 7,
            Controller::OscPosition => 4,
        }
    }

    /// The environment's 7-D action for the agent's action.
    pub fn env_action(self, a: &[f32]) -> [f32; 7] {
        let at = |i: usize| a.get(i).copied().unwrap_or(0.0);
        match self {
            Controller::OscPose => std::array::from_fn(at),
            Controller::OscPosition => [at(0), at(1), at(2), 0.0, 0.0, 0.0, at(3)],
        }
    }
}

/// What a run does, apart from who it is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RolloutConfig {
    /// The environment: task, layout, rewards, success semantics, oracle, arm, horizon
    /// (`[rollout.env]` of a profile; every field of `robot::EnvConfig`).
    pub env: EnvConfig,
    pub controller: Controller,
    /// Environment steps of training.
    pub total_steps: usize,
    /// Evaluate the deterministic policy every this many steps (and at step 0).
    pub eval_every: usize,
    /// Episodes per periodic evaluation.
    pub eval_episodes: usize,
    /// Episodes of the final evaluation (Table I).
    pub final_episodes: usize,
    /// Human feedback on every k-th step of an episode (1: every step).
    pub feedback_interval: usize,
    /// Steps between an action and the arrival of its feedback; the transition enters the
    /// replay buffer when its feedback has arrived (or at the episode's end).
    pub feedback_delay: usize,
    /// Render (Foxglove `/eval/tf`) every k-th step of the first episode of each evaluation;
    /// 0 renders nothing.
    pub render_stride: usize,
    pub sac: SacConfig,
}

impl Default for RolloutConfig {
    fn default() -> Self {
        RolloutConfig {
            env: EnvConfig::default(),
            controller: Controller::OscPose,
            total_steps: 250_000,
            eval_every: 10_000,
            eval_episodes: 5,
            final_episodes: 20,
            feedback_interval: 1,
            feedback_delay: 0,
            render_stride: 5,
            sac: SacConfig::default(),
        }
    }
}

impl RolloutConfig {
    pub fn validate(&self) -> Result<(), AgentError> {
        let bad = |m: &str| Err(AgentError::Config(format!("rollout: {m}")));
        if self.total_steps == 0 {
            return bad("total_steps must be >= 1");
        }
        if self.eval_every == 0 || self.eval_episodes == 0 || self.final_episodes == 0 {
            return bad("eval_every, eval_episodes and final_episodes must be >= 1");
        }
        if self.feedback_interval == 0 {
            return bad("feedback_interval must be >= 1");
        }
        self.sac.validate()?;
        Env::new(self.env.clone()).map(|_| ()).map_err(|e| AgentError::Config(format!("rollout.env: {e}")))
    }
}

/// Which reward the agent learns from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Condition {
    /// The environment's sparse reward alone.
    Sparse,
    /// Sparse reward plus `alpha * (0.5 - p_t)` from the feedback bank.
    Rlihf { alpha: f64 },
}

/// Who a run is: its condition, the subject whose decoder gives the feedback, its seed.
#[derive(Debug, Clone, PartialEq)]
pub struct RunIdentity {
    pub condition: Condition,
    pub subject: Option<String>,
    pub seed: u64,
}

/// What a finished run reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RolloutSummary {
    pub steps: u64,
    pub updates: u64,
    pub episodes: u64,
    pub final_success_rate: f64,
    pub final_mean_env_return: f64,
    pub evaluations: Vec<(u64, f64)>,
    pub messages: u64,
}

/// A transition waiting for its feedback.
struct Pending {
    obs: Vec<f32>,
    action: Vec<f32>,
    r_env: f32,
    r_hf: f32,
    next_obs: Vec<f32>,
    terminal: bool,
}

/// What a run reports while it trains. The callback's answer: `Break` after
/// [`RunEvent::Progress`] asks the run to stop at the end of the current episode, after a
/// checkpoint (at once when it keeps none); `Break` after [`RunEvent::Checkpointed`] stops it
/// there. Either way it returns [`AgentError::Interrupted`], and running it again with the same
/// [`Resume`] continues from that checkpoint.
#[derive(Debug, Clone, PartialEq)]
pub enum RunEvent {
    Progress {
        timestep: u64,
        total: u64,
    },
    /// Continuing from a checkpoint taken after this step.
    Resumed {
        timestep: u64,
    },
    /// A checkpoint was saved after this step.
    Checkpointed {
        timestep: u64,
    },
    /// A checkpoint was there but could not be used; the run starts over.
    Discarded {
        reason: String,
    },
}

type Feedback = Option<(f64, FeedbackSampler)>;

/// Sums of the gradient steps' statistics over one training episode, for its `/rl/train`
/// message. Empty at every episode's end, so a checkpoint (taken only there) needs none of it.
#[derive(Default)]
struct TrainSums {
    updates: u64,
    actor_loss: f64,
    critic_loss: f64,
    entropy_coef: f64,
    entropy: f64,
    mean_q: f64,
}

impl TrainSums {
    fn add(&mut self, s: &UpdateStats) {
        self.updates += 1;
        self.actor_loss += f64::from(s.actor_loss);
        self.critic_loss += f64::from(s.critic_loss);
        self.entropy_coef += f64::from(s.alpha);
        self.entropy += f64::from(s.entropy);
        self.mean_q += f64::from(s.mean_q);
    }

    /// The episode's message; leaves the sums empty for the next episode.
    fn take(
        &mut self,
        episode: u64,
        timestep: u64,
        total_updates: u64,
        env_return: f64,
        total_return: f64,
    ) -> TrainMessage {
        let s = std::mem::take(self);
        let mean = |sum: f64| (s.updates > 0).then(|| sum / s.updates as f64);
        TrainMessage {
            timestep,
            episode: episode as u32,
            updates: s.updates,
            total_updates,
            actor_loss: mean(s.actor_loss),
            critic_loss: mean(s.critic_loss),
            entropy_coef: mean(s.entropy_coef),
            entropy: mean(s.entropy),
            mean_q: mean(s.mean_q),
            env_return,
            feedback_return: total_return - env_return,
        }
    }
}

/// Trains one run and writes its log to `out` (an MCAP file). With `resume`, it checkpoints
/// into `resume.dir` (see [`crate::resume`]) and, if a checkpoint is there, continues from
/// it; the log is then byte-identical to that of a run without checkpoints.
pub fn run(
    cfg: &RolloutConfig,
    id: &RunIdentity,
    bank: Option<&FeedbackBank>,
    out: &Path,
    resume: Option<&Resume>,
    events: &mut dyn FnMut(RunEvent) -> ControlFlow<()>,
) -> Result<RolloutSummary, AgentError> {
    cfg.validate()?;
    let env_cfg = cfg.env.clone();
    let mut env = Env::new(env_cfg.clone()).map_err(AgentError::from)?;
    let mut eval_env = Env::new(env_cfg.clone()).map_err(AgentError::from)?;
    let fresh = || -> Result<(Sac, Feedback), AgentError> {
        let feedback = match (id.condition, bank) {
            (Condition::Sparse, _) => None,
            (Condition::Rlihf { alpha }, Some(bank)) => Some((alpha, FeedbackSampler::new(bank, id.seed)?)),
            (Condition::Rlihf { .. }, None) => {
                return Err(AgentError::Config("an RLIHF run needs a feedback bank".into()));
            }
        };
        Ok((Sac::new(env.obs_dim(), cfg.controller.action_dim(), cfg.sac.clone(), id.seed)?, feedback))
    };
    let (mut sac, mut feedback) = fresh()?;
    let run_msg = run_message(cfg, id);
    let mut checkpoints = match resume {
        Some(r) => Some(Checkpointer::open(r, run_key(&run_msg, cfg)?)?),
        None => None,
    };
    let mut stop_requested = false;
    let mut at = Position::default();
    if let Some(c) = &checkpoints {
        let restored = c.load().and_then(|r| {
            r.map(|r| restore(r, &mut feedback, (env.obs_dim(), cfg.controller.action_dim()))).transpose()
        });
        match restored {
            Ok(Some((position, agent))) => {
                let _ = events(RunEvent::Resumed { timestep: position.timestep });
                (sac, at) = (agent, position);
            }
            Ok(None) => {}
            Err(reason) => {
                let _ = events(RunEvent::Discarded { reason });
                c.discard()?;
                (sac, feedback) = fresh()?;
            }
        }
    }
    let dt = env_cfg.control_dt;
    let mut log = match &checkpoints {
        Some(c) => RolloutLog::continuing(&c.segment(at.segments), dt, at.sequence)?,
        None => RolloutLog::create(out, dt)?,
    };

    let total = cfg.total_steps as u64;
    let mut evaluations = std::mem::take(&mut at.evaluations);
    let mut evaluate = |sac: &Sac, log: &mut RolloutLog, t: u64, is_final: bool| -> Result<EvalMessage, AgentError> {
        let n = if is_final { cfg.final_episodes } else { cfg.eval_episodes };
        let msg = evaluation(sac, cfg.controller, &mut eval_env, log, cfg.render_stride, t, is_final, n)?;
        log.eval(&msg)?;
        Ok(msg)
    };
    if at.timestep == 0 {
        log.run(&run_msg)?;
        evaluations.push((0, evaluate(&sac, &mut log, 0, false)?.mean_env_return));
    }

    let mut episode = at.episode;
    let mut obs = env.reset(episode_seed(id.seed, episode as usize));
    let mut pending: VecDeque<Pending> = VecDeque::new();
    let (mut env_return, mut total_return) = (0.0f64, 0.0f64);
    let mut train = TrainSums::default();
    let mut final_eval = None;
    for t in at.timestep + 1..=total {
        let agent_action = sac.explore(&obs);
        let action = cfg.controller.env_action(&agent_action);
        let step = env.step(&action);
        let step_in_episode = env.elapsed();
        let p_t = match &mut feedback {
            Some((_, sampler)) if (step_in_episode - 1) % cfg.feedback_interval == 0 => {
                Some(sampler.draw(step.erroneous))
            }
            _ => None,
        };
        let r_hf = match (&feedback, p_t) {
            (Some((alpha, _)), Some(p)) => shaping(*alpha, p),
            _ => 0.0,
        };
        env_return += step.reward as f64;
        total_return += (step.reward + r_hf) as f64;
        log.step(&StepMessage {
            timestep: t,
            episode,
            action,
            r_env: step.reward,
            r_hf,
            reward: step.reward + r_hf,
            p_t,
            erroneous: step.erroneous,
            collision: step.collision_onset,
        })?;
        let ended = step.done || step.truncated;
        pending.push_back(Pending {
            obs: std::mem::take(&mut obs),
            action: agent_action,
            r_env: step.reward,
            r_hf,
            next_obs: step.obs.clone(),
            terminal: step.done,
        });
        let keep = if ended { 0 } else { cfg.feedback_delay };
        while pending.len() > keep {
            let p = pending.pop_front().expect("pending is longer than keep");
            for stats in sac.observe(&p.obs, &p.action, p.r_env + p.r_hf, &p.next_obs, p.terminal)? {
                train.add(&stats);
            }
        }
        obs = step.obs;
        if ended {
            let m = env.episode_metrics();
            log.episode(&EpisodeMessage::new(
                episode as u32,
                t,
                score(&m, env_return),
                stage_counts(&m),
                total_return,
            ))?;
            log.train(&train.take(episode, t, sac.updates(), env_return, total_return))?;
            episode += 1;
            obs = env.reset(episode_seed(id.seed, episode as usize));
            env_return = 0.0;
            total_return = 0.0;
        }
        if t == total {
            let msg = evaluate(&sac, &mut log, t, true)?;
            evaluations.push((t, msg.mean_env_return));
            final_eval = Some(msg);
        } else if t % cfg.eval_every as u64 == 0 {
            evaluations.push((t, evaluate(&sac, &mut log, t, false)?.mean_env_return));
        }
        if (t % 256 == 0 || t == total) && events(RunEvent::Progress { timestep: t, total }).is_break() {
            if checkpoints.is_none() {
                return Err(AgentError::Interrupted { timestep: t });
            }
            stop_requested = true;
        }
        if let Some(c) = checkpoints.as_mut().filter(|c| ended && t < total && (stop_requested || c.due())) {
            let done = at.segments;
            let position = Position {
                timestep: t,
                episode,
                evaluations: evaluations.clone(),
                sequence: log.sequence(),
                segments: done + 1,
            };
            let next = RolloutLog::continuing(&c.segment(done + 1), dt, log.sequence())?;
            std::mem::replace(&mut log, next).finish()?;
            c.save(position, feedback.as_ref().map(|(_, s)| s.state()), &sac)?;
            at.segments = done + 1;
            if events(RunEvent::Checkpointed { timestep: t }).is_break() || stop_requested {
                return Err(AgentError::Interrupted { timestep: t });
            }
        }
    }
    let final_eval = final_eval.expect("the loop ends with the final evaluation");
    let summary = RolloutSummary {
        steps: sac.steps(),
        updates: sac.updates(),
        episodes: episode,
        final_success_rate: final_eval.success_rate,
        final_mean_env_return: final_eval.mean_env_return,
        evaluations,
        messages: log.messages(),
    };
    log.finish()?;
    if let Some(c) = &checkpoints {
        c.assemble_log(at.segments, out, dt)?;
    }
    Ok(summary)
}

/// The run's identity and configuration as one string: a checkpoint belongs to exactly this.
fn run_key(run: &RunMessage, cfg: &RolloutConfig) -> Result<String, AgentError> {
    serde_json::to_string(&(run, cfg)).map_err(|e| AgentError::Config(format!("rollout configuration: {e}")))
}

/// The agent and sampler of a checkpoint, checked against this run.
fn restore(r: Restored, feedback: &mut Feedback, dims: (usize, usize)) -> Result<(Position, Sac), String> {
    if r.agent.dims() != dims {
        return Err(format!("the saved agent has dimensions {:?}, this run {dims:?}", r.agent.dims()));
    }
    match (feedback, &r.sampler) {
        (Some((_, sampler)), Some(state)) => sampler.restore(state)?,
        (None, None) => {}
        _ => return Err("the saved feedback state does not match the condition".into()),
    }
    Ok((r.position, r.agent))
}

fn run_message(cfg: &RolloutConfig, id: &RunIdentity) -> RunMessage {
    let (condition, alpha) = match id.condition {
        Condition::Sparse => (rollout_log::Condition::Sparse, 0.0),
        Condition::Rlihf { alpha } => (rollout_log::Condition::Rlihf, alpha),
    };
    RunMessage {
        condition,
        alpha,
        subject: id.subject.clone(),
        seed: id.seed,
        task: cfg.env.task.name().to_string(),
        total_steps: cfg.total_steps as u64,
        eval_every: cfg.eval_every as u64,
        eval_episodes: cfg.eval_episodes as u64,
        horizon: cfg.env.horizon as u64,
        feedback_interval: cfg.feedback_interval as u64,
        feedback_delay: cfg.feedback_delay as u64,
    }
}

fn score(m: &robot::env::EpisodeMetrics, env_return: f64) -> EpisodeScore {
    EpisodeScore {
        success: m.success,
        path_efficiency: m.path_efficiency,
        collisions: m.collisions,
        length: m.length as u32,
        env_return,
    }
}

/// How many of the episode's steps ended at or beyond each stage of the task (the counts fit
/// `u32` because an episode is at most `horizon` steps; a larger count saturates).
fn stage_counts(m: &robot::env::EpisodeMetrics) -> StageCounts {
    let count = |n: usize| u32::try_from(n).unwrap_or(u32::MAX);
    StageCounts {
        held_steps: count(m.held_steps),
        lifted_steps: count(m.lifted_steps),
        success_steps: count(m.success_steps),
    }
}

/// `n` episodes of the deterministic policy from the fixed evaluation starts; the first is
/// rendered to the Foxglove channels when `render_stride` > 0.
#[allow(clippy::too_many_arguments)]
fn evaluation(
    sac: &Sac,
    controller: Controller,
    env: &mut Env,
    log: &mut RolloutLog,
    render_stride: usize,
    t: u64,
    is_final: bool,
    n: usize,
) -> Result<EvalMessage, AgentError> {
    let mut episodes = Vec::with_capacity(n);
    let t0 = log.time_of(t);
    let dt_ns = log.time_of(1);
    for k in 0..n {
        let render = render_stride > 0 && k == 0;
        let mut obs = env.reset(episode_seed(EVAL_SEED_BASE, k));
        if render {
            log.scene(t0, &foxglove::scene_update(t0, &env.config().layout, env.scene()))?;
            log.frame(t0, &foxglove::frame_transforms(t0, &env.robot_pose(), &env.cube_pose()))?;
        }
        let mut env_return = 0.0;
        loop {
            let step = env.step(&controller.env_action(&sac.act_deterministic(&obs)));
            env_return += step.reward as f64;
            let i = env.elapsed();
            if render && (i.is_multiple_of(render_stride) || step.done || step.truncated) {
                let ti = t0 + i as u64 * dt_ns;
                log.frame(ti, &foxglove::frame_transforms(ti, &env.robot_pose(), &env.cube_pose()))?;
            }
            if step.done || step.truncated {
                break;
            }
            obs = step.obs;
        }
        episodes.push(score(&env.episode_metrics(), env_return));
    }
    Ok(EvalMessage::new(t, is_final, episodes))
}
