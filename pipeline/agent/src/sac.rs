//! Soft Actor-Critic as stable-baselines3 2.x implements it (`SAC.train`), one gradient step:
//!
//! 1. sample a batch; actor forward on the observations and the next observations at once
//!    (`2 B` rows), squashed-Gaussian actions and log-probabilities (noise for the
//!    observations first, then for the next observations);
//! 2. entropy coefficient: `alpha = exp(log_alpha)` is read before its own step; the loss
//!    `-(log_alpha (log pi + H)).mean()` gives the gradient `-mean(log pi + H)`, one Adam step;
//! 3. target `y = r + (1 - terminal) gamma (min(Q1', Q2')(s', a') - alpha log pi(a'|s'))` from
//!    the target critics;
//! 4. critic loss `0.5 sum_i mean((Q_i(s, a) - y)^2)`, one Adam step over both critics;
//! 5. actor loss `mean(alpha log pi(a|s) - min_i Q_i(s, a))` with the *updated* critics
//!    (only the action gradient flows back through them; their parameter gradients, which SB3
//!    computes and discards, are skipped), one Adam step;
//! 6. Polyak update of the target critics with `tau`.
//!
//! Determinism: one ChaCha8 generator (stream 0 of the seed) drives exploration, batch
//! indices and noise; the weights come from streams 1 (actor) and 2 (critics). All sums run
//! in a fixed order, so the same seed gives the same bits on the same machine (and the same
//! number of threads does not matter, see [`Sac::set_threads`]).

use crate::AgentError;
use crate::config::SacConfig;
use crate::mlp::{Acts, Mlp, Scratch, Wanted};
use crate::params::{self, Adam, polyak_update, read};
use crate::policy::Squash;
use crate::replay::{Gather, Replay};
use candle_core::Tensor;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

pub(crate) const STREAM_AGENT: u64 = 0;
const STREAM_ACTOR_INIT: u64 = 1;
const STREAM_CRITIC_INIT: u64 = 2;

/// Largest observation or action dimension accepted.
const MAX_DIM: usize = 1 << 16;

/// What one gradient step measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateStats {
    /// `0.5 sum_i mean((Q_i - y)^2)`, before the critic step.
    pub critic_loss: f32,
    /// `mean(alpha log pi - min Q)`, with the updated critics, before the actor step.
    pub actor_loss: f32,
    /// The entropy coefficient used in this step (before its own update).
    pub alpha: f32,
    /// `-mean(log pi)` of the batch's sampled actions.
    pub entropy: f32,
    /// `mean((Q_1 + Q_2) / 2)` of the batch's replayed actions, before the critic step.
    pub mean_q: f32,
}

/// A Soft Actor-Critic agent: networks, optimisers, replay buffer, generator and counters.
pub struct Sac {
    pub(crate) cfg: SacConfig,
    pub(crate) obs_dim: usize,
    pub(crate) act_dim: usize,
    pub(crate) seed: u64,
    pub(crate) actor_net: Mlp,
    /// The shape of one critic; `critic` holds Q1's parameters, then Q2's.
    pub(crate) critic_net: Mlp,
    pub(crate) actor: Tensor,
    pub(crate) critic: Tensor,
    pub(crate) critic_target: Tensor,
    pub(crate) log_alpha: Tensor,
    pub(crate) actor_opt: Adam,
    pub(crate) critic_opt: Adam,
    pub(crate) alpha_opt: Adam,
    pub(crate) replay: Replay,
    pub(crate) rng: ChaCha8Rng,
    pub(crate) steps: u64,
    pub(crate) updates: u64,
    threads: usize,
    /// The pool the updates run in when `threads > 1`.
    pool: Option<Arc<rayon::ThreadPool>>,
    work: Work,
}

/// Buffers of one gradient step, allocated once (`B` = batch size, `O`, `A` the dims).
struct Work {
    idx: Vec<usize>,
    /// Noise `[2B, A]`: rows of the observations, then of the next observations.
    eps: Vec<f32>,
    /// Observations then next observations, `[2B, O]`.
    actor_in: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    not_done: Vec<f32>,
    actor_acts: Acts,
    /// Sampled actions `[2B, A]` and their log-probabilities `[2B]`.
    pi: Vec<f32>,
    logp: Vec<f32>,
    /// Critic input `[B, O + A]`.
    crit_in: Vec<f32>,
    q_acts: [Acts; 2],
    y: Vec<f32>,
    dq: Vec<f32>,
    scratch: Scratch,
    actor_grad: Vec<f32>,
    critic_grad: Vec<f32>,
    /// `dL/da` of the actor loss, `[B, A]`.
    dact: Vec<f32>,
    /// Which critic gives the minimum of each row (true: Q1).
    pick_q1: Vec<bool>,
    /// The rows of one critic's action gradient, their critic input and their gradient.
    rows: Vec<usize>,
    crit_rows: Vec<f32>,
    dx_rows: Vec<f32>,
    dhead: Vec<f32>,
    /// One-row buffers of exploration.
    obs1: Vec<f32>,
    acts1: Acts,
}

impl Work {
    fn new(actor: &Mlp, critic: &Mlp, b: usize, o: usize, a: usize) -> Work {
        let width = actor.max_width().max(critic.max_width());
        Work {
            idx: vec![0; b],
            eps: vec![0.0; 2 * b * a],
            actor_in: vec![0.0; 2 * b * o],
            action: vec![0.0; b * a],
            reward: vec![0.0; b],
            not_done: vec![0.0; b],
            actor_acts: actor.acts(2 * b),
            pi: vec![0.0; 2 * b * a],
            logp: vec![0.0; 2 * b],
            crit_in: vec![0.0; b * (o + a)],
            q_acts: [critic.acts(b), critic.acts(b)],
            y: vec![0.0; b],
            dq: vec![0.0; b],
            scratch: Mlp::new(width, &[], width).scratch(b),
            actor_grad: vec![0.0; actor.n_params()],
            critic_grad: vec![0.0; 2 * critic.n_params()],
            dact: vec![0.0; b * a],
            pick_q1: vec![false; b],
            rows: Vec::with_capacity(b),
            crit_rows: vec![0.0; b * (o + a)],
            dx_rows: vec![0.0; b * a],
            dhead: vec![0.0; b * 2 * a],
            obs1: vec![0.0; o],
            acts1: actor.acts(1),
        }
    }
}

/// The agent's generator: stream `stream` of the ChaCha8 generator of `seed`.
pub(crate) fn stream_rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(stream);
    r
}

/// Standard normal samples by the Box-Muller transform in f64 (two per pair of uniforms; an
/// odd tail drops its second sample, so no spare is carried between calls).
fn fill_normal(rng: &mut ChaCha8Rng, out: &mut [f32]) {
    for pair in out.chunks_mut(2) {
        let u1 = 1.0 - params::unit_f64(rng); // (0, 1]: the log stays finite
        let u2 = params::unit_f64(rng);
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
        pair[0] = (r * c) as f32;
        if pair.len() > 1 {
            pair[1] = (r * s) as f32;
        }
    }
}

/// The networks and optimisers of a fresh agent or of a checkpoint.
pub(crate) struct Parts {
    pub actor: Vec<f32>,
    pub critic: Vec<f32>,
    pub critic_target: Vec<f32>,
    pub log_alpha: f32,
    pub actor_opt: Adam,
    pub critic_opt: Adam,
    pub alpha_opt: Adam,
}

impl Sac {
    /// A fresh agent: weights from PyTorch's default initialisation on seeded streams,
    /// target critics equal to the critics, `log_alpha = ln(init_alpha)`.
    pub fn new(obs_dim: usize, act_dim: usize, cfg: SacConfig, seed: u64) -> Result<Sac, AgentError> {
        cfg.validate()?;
        check_dims(obs_dim, act_dim)?;
        let (actor_net, critic_net) = nets(&cfg, obs_dim, act_dim);
        let actor = params::init_mlp(&actor_net, &mut stream_rng(seed, STREAM_ACTOR_INIT));
        let mut crng = stream_rng(seed, STREAM_CRITIC_INIT);
        let mut critic = params::init_mlp(&critic_net, &mut crng);
        critic.extend(params::init_mlp(&critic_net, &mut crng));
        let parts = Parts {
            actor_opt: Adam::new(actor.len(), cfg.actor_lr),
            critic_opt: Adam::new(critic.len(), cfg.critic_lr),
            alpha_opt: Adam::new(1, cfg.alpha_lr),
            critic_target: critic.clone(),
            actor,
            critic,
            log_alpha: (cfg.init_alpha as f32).ln(),
        };
        let replay = Replay::new(cfg.buffer_size, obs_dim, act_dim);
        Sac::assemble(cfg, obs_dim, act_dim, seed, parts, replay, stream_rng(seed, STREAM_AGENT), (0, 0))
    }

    #[allow(clippy::too_many_arguments)]
    pub(crate) fn assemble(
        cfg: SacConfig,
        obs_dim: usize,
        act_dim: usize,
        seed: u64,
        parts: Parts,
        replay: Replay,
        rng: ChaCha8Rng,
        (steps, updates): (u64, u64),
    ) -> Result<Sac, AgentError> {
        let (actor_net, critic_net) = nets(&cfg, obs_dim, act_dim);
        let work = Work::new(&actor_net, &critic_net, cfg.batch_size, obs_dim, act_dim);
        Ok(Sac {
            obs_dim,
            act_dim,
            seed,
            actor: params::tensor(parts.actor)?,
            critic: params::tensor(parts.critic)?,
            critic_target: params::tensor(parts.critic_target)?,
            log_alpha: params::tensor(vec![parts.log_alpha])?,
            actor_opt: parts.actor_opt,
            critic_opt: parts.critic_opt,
            alpha_opt: parts.alpha_opt,
            actor_net,
            critic_net,
            replay,
            rng,
            steps,
            updates,
            threads: 1,
            pool: None,
            work,
            cfg,
        })
    }

    /// Exploration action in `[-1, 1]^act_dim`: uniform random during warm-up (fewer than
    /// `warmup_steps` transitions observed), else a sample of the squashed Gaussian. Uses
    /// the agent's own seeded generator. An observation of the wrong length is read
    /// zero-padded or truncated ([`Sac::observe`] then rejects it).
    pub fn explore(&mut self, obs: &[f32]) -> Vec<f32> {
        let a = self.act_dim;
        if self.steps < self.cfg.warmup_steps as u64 {
            return (0..a).map(|_| (2.0 * params::unit_f64(&mut self.rng) - 1.0) as f32).collect();
        }
        let squash = self.squash();
        let w = &mut self.work;
        fill_obs(&mut w.obs1, obs);
        let mut eps = vec![0f32; a];
        fill_normal(&mut self.rng, &mut eps);
        let (mut act, mut logp) = (vec![0f32; a], [0f32]);
        let net = &self.actor_net;
        let ok = read(&self.actor, |p| net.forward(self.threads, p, &w.obs1, 1, &mut w.acts1))
            .and_then(|r| r)
            .and_then(|_| squash.sample(w.acts1.output(), &eps, 1, &mut act, &mut logp));
        // The buffers are ours and sized for one row: the pass cannot fail.
        if ok.is_err() {
            act.fill(0.0);
        }
        act
    }

    /// `tanh(mean)`: the deterministic policy for evaluation. Touches no generator. An
    /// observation of the wrong length is read zero-padded or truncated.
    pub fn act_deterministic(&self, obs: &[f32]) -> Vec<f32> {
        let mut x = vec![0f32; self.obs_dim];
        fill_obs(&mut x, obs);
        let mut acts = self.actor_net.acts(1);
        let mut act = vec![0f32; self.act_dim];
        let net = &self.actor_net;
        let ok = read(&self.actor, |p| net.forward(self.threads, p, &x, 1, &mut acts))
            .and_then(|r| r)
            .and_then(|_| self.squash().mean_action(acts.output(), 1, &mut act));
        if ok.is_err() {
            act.fill(0.0);
        }
        act
    }

    /// Stores the transition (`terminal = true` only for a real termination, not a
    /// time-limit truncation) and runs the updates that are due; returns the statistics of
    /// every update run, in order (none in the warm-up; more than one when
    /// `updates_per_step` > 1).
    pub fn observe(
        &mut self,
        obs: &[f32],
        action: &[f32],
        reward: f32,
        next_obs: &[f32],
        terminal: bool,
    ) -> Result<Vec<UpdateStats>, AgentError> {
        self.check_transition(obs, action, reward, next_obs)?;
        self.replay.push(obs, action, reward, next_obs, terminal);
        self.steps += 1;
        let due = self.updates_due();
        let mut ran = Vec::new();
        let pool = self.pool.clone();
        while self.updates < due {
            ran.push(match &pool {
                Some(p) => p.install(|| self.update())?,
                None => self.update()?,
            });
        }
        Ok(ran)
    }

    /// Updates scheduled after `steps` transitions: none up to `warmup_steps`, then
    /// `floor(k * updates_per_step)` after `k` more (SB3 trains once `num_timesteps >
    /// learning_starts`). The 1e-9 absorbs the rounding of products like 0.29 * 100.
    fn updates_due(&self) -> u64 {
        let k = self.steps.saturating_sub(self.cfg.warmup_steps as u64);
        (k as f64 * self.cfg.updates_per_step + 1e-9).floor() as u64
    }

    fn check_transition(&self, obs: &[f32], action: &[f32], reward: f32, next_obs: &[f32]) -> Result<(), AgentError> {
        let (o, a) = (self.obs_dim, self.act_dim);
        if obs.len() != o || next_obs.len() != o || action.len() != a {
            return Err(AgentError::Input(format!(
                "transition: need obs and next_obs of {o} values and an action of {a}, got {}, {} and {}",
                obs.len(),
                next_obs.len(),
                action.len()
            )));
        }
        let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
        if !(finite(obs) && finite(next_obs) && finite(action) && reward.is_finite()) {
            return Err(AgentError::Input("transition has a non-finite value".into()));
        }
        Ok(())
    }

    /// Transitions observed.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Gradient steps taken.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    pub fn config(&self) -> &SacConfig {
        &self.cfg
    }

    /// Observation and action dimensions.
    pub fn dims(&self) -> (usize, usize) {
        (self.obs_dim, self.act_dim)
    }

    /// Opt-in multi-threading of the updates' matrix products on a pool of `threads`
    /// threads; 0 or 1 is single-threaded (the default: the pipeline runs two rollouts on
    /// two cores). Threads split the outputs, never a sum, so the bits do not depend on
    /// it. Not part of the checkpoint.
    pub fn set_threads(&mut self, threads: usize) -> Result<(), AgentError> {
        self.threads = threads.max(1);
        self.pool = if self.threads > 1 {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(self.threads).build();
            Some(Arc::new(pool.map_err(|e| AgentError::Config(format!("cannot start {threads} threads: {e}")))?))
        } else {
            None
        };
        Ok(())
    }

    fn squash(&self) -> Squash {
        Squash {
            act_dim: self.act_dim,
            log_std_min: self.cfg.log_std_min as f32,
            log_std_max: self.cfg.log_std_max as f32,
            correction: self.cfg.squash_correction,
        }
    }

    fn target_entropy(&self) -> f32 {
        self.cfg.target_entropy.unwrap_or(-(self.act_dim as f64)) as f32
    }

    /// One gradient step on a batch drawn from the buffer with the agent's generator.
    fn update(&mut self) -> Result<UpdateStats, AgentError> {
        let n = self.replay.len();
        if n == 0 {
            return Err(AgentError::Input("update: the replay buffer is empty".into()));
        }
        for i in self.work.idx.iter_mut() {
            *i = self.rng.random_range(0..n);
        }
        fill_normal(&mut self.rng, &mut self.work.eps);
        self.update_inner()
    }

    /// One gradient step on replay rows `indices` (`batch_size` of them) with the given
    /// policy noise (`2 batch_size act_dim` standard normal values: the observations' rows,
    /// then the next observations'). For tests that recompute a step independently; counts
    /// in [`Sac::updates`].
    #[doc(hidden)]
    pub fn update_with(&mut self, indices: &[usize], noise: &[f32]) -> Result<UpdateStats, AgentError> {
        let (b, a, n) = (self.cfg.batch_size, self.act_dim, self.replay.len());
        if indices.len() != b || noise.len() != 2 * b * a {
            return Err(AgentError::Input(format!("update_with: need {b} indices and {} noise values", 2 * b * a)));
        }
        if indices.iter().any(|&i| i >= n) || noise.iter().any(|v| !v.is_finite()) {
            return Err(AgentError::Input(format!("update_with: indices must be < {n}, noise finite")));
        }
        self.work.idx.copy_from_slice(indices);
        self.work.eps.copy_from_slice(noise);
        self.update_inner()
    }

    fn update_inner(&mut self) -> Result<UpdateStats, AgentError> {
        self.gather_batch();
        let alpha = self.policy_forward()?;
        let entropy = self.alpha_step()?;
        self.targets(alpha)?;
        let (critic_loss, mean_q) = self.critic_step()?;
        let actor_loss = self.actor_step(alpha)?;
        polyak_update(&self.critic_target, &self.critic, self.cfg.tau)?;
        self.updates += 1;
        Ok(UpdateStats { critic_loss, actor_loss, alpha, entropy, mean_q })
    }

    fn gather_batch(&mut self) {
        let w = &mut self.work;
        let half = w.idx.len() * self.obs_dim;
        let (obs, next_obs) = w.actor_in.split_at_mut(half);
        let out = Gather { obs, next_obs, action: &mut w.action, reward: &mut w.reward, not_done: &mut w.not_done };
        self.replay.gather(&w.idx, out);
    }

    /// Actor forward on the `2B` rows, sampled actions and log-probabilities; returns alpha.
    fn policy_forward(&mut self) -> Result<f32, AgentError> {
        let squash = self.squash();
        let (w, net, par) = (&mut self.work, &self.actor_net, self.threads);
        let rows = 2 * w.idx.len();
        read(&self.actor, |p| net.forward(par, p, &w.actor_in, rows, &mut w.actor_acts))??;
        squash.sample(w.actor_acts.output(), &w.eps, rows, &mut w.pi, &mut w.logp)?;
        read(&self.log_alpha, |v| v[0].exp())
    }

    /// The entropy coefficient's step; returns the batch entropy `-mean(log pi)`.
    fn alpha_step(&mut self) -> Result<f32, AgentError> {
        let b = self.work.idx.len();
        let h = self.target_entropy() as f64;
        let lp = &self.work.logp[..b];
        let mean_lp = lp.iter().map(|&v| v as f64).sum::<f64>() / b as f64;
        let grad = [-(mean_lp + h) as f32];
        self.alpha_opt.step(&self.log_alpha, &grad)?;
        Ok(-mean_lp as f32)
    }

    /// Writes the critic input `[obs | action]` rows from `obs` rows and `action` rows.
    fn fill_critic_input(crit_in: &mut [f32], obs: &[f32], action: &[f32], o: usize, a: usize) {
        for ((row, s), u) in crit_in.chunks_exact_mut(o + a).zip(obs.chunks_exact(o)).zip(action.chunks_exact(a)) {
            row[..o].copy_from_slice(s);
            row[o..].copy_from_slice(u);
        }
    }

    /// Forward of both critics of `params` (Q1 then Q2) on `work.crit_in`.
    fn critics_forward(&mut self, target: bool) -> Result<(), AgentError> {
        let (w, net, par) = (&mut self.work, &self.critic_net, self.threads);
        let (b, np) = (w.idx.len(), net.n_params());
        let t = if target { &self.critic_target } else { &self.critic };
        read(t, |p| -> Result<(), AgentError> {
            for (q, acts) in w.q_acts.iter_mut().enumerate() {
                net.forward(par, &p[q * np..(q + 1) * np], &w.crit_in, b, acts)?;
            }
            Ok(())
        })?
    }

    /// The bootstrapped targets `y` from the target critics at the next observations.
    fn targets(&mut self, alpha: f32) -> Result<(), AgentError> {
        let (b, o, a) = (self.work.idx.len(), self.obs_dim, self.act_dim);
        let w = &mut self.work;
        Self::fill_critic_input(&mut w.crit_in, &w.actor_in[b * o..], &w.pi[b * a..], o, a);
        self.critics_forward(true)?;
        let w = &mut self.work;
        let gamma = self.cfg.gamma as f32;
        let (q1, q2) = (w.q_acts[0].output(), w.q_acts[1].output());
        for r in 0..b {
            let next_q = q1[r].min(q2[r]) - alpha * w.logp[b + r];
            w.y[r] = w.reward[r] + w.not_done[r] * gamma * next_q;
        }
        Ok(())
    }

    /// The critics' loss, gradient and Adam step; returns the loss and the mean Q.
    fn critic_step(&mut self) -> Result<(f32, f32), AgentError> {
        let (b, o, a) = (self.work.idx.len(), self.obs_dim, self.act_dim);
        let w = &mut self.work;
        Self::fill_critic_input(&mut w.crit_in, &w.actor_in[..b * o], &w.action, o, a);
        self.critics_forward(false)?;
        let (w, net, par) = (&mut self.work, &self.critic_net, self.threads);
        let np = net.n_params();
        let (mut loss, mut q_sum) = (0f64, 0f64);
        read(&self.critic, |p| -> Result<(), AgentError> {
            for q in 0..2 {
                let out = w.q_acts[q].output();
                q_sum += out[..b].iter().map(|&v| v as f64).sum::<f64>();
                let mut sq = 0f64;
                for ((dq, &q), &y) in w.dq.iter_mut().zip(&out[..b]).zip(&w.y) {
                    let d = q - y;
                    sq += (d as f64) * (d as f64);
                    *dq = d / b as f32;
                }
                loss += 0.5 * sq / b as f64;
                let want = Wanted { grads: Some(&mut w.critic_grad[q * np..(q + 1) * np]), dx: None };
                let pq = &p[q * np..(q + 1) * np];
                net.backward(par, pq, &w.crit_in, b, &w.q_acts[q], &w.dq, &mut w.scratch, want)?;
            }
            Ok(())
        })??;
        self.critic_opt.step(&self.critic, &self.work.critic_grad)?;
        Ok((loss as f32, (q_sum / (2 * b) as f64) as f32))
    }

    /// The actor's loss through the updated critics, its gradient and Adam step.
    fn actor_step(&mut self, alpha: f32) -> Result<f32, AgentError> {
        let (b, o, a) = (self.work.idx.len(), self.obs_dim, self.act_dim);
        let w = &mut self.work;
        Self::fill_critic_input(&mut w.crit_in, &w.actor_in[..b * o], &w.pi[..b * a], o, a);
        self.critics_forward(false)?;
        let loss = self.action_gradient(alpha)?;
        let squash = self.squash();
        let (w, net, par) = (&mut self.work, &self.actor_net, self.threads);
        squash.backward(w.actor_acts.output(), &w.eps, &w.pi, b, &w.dact, alpha / b as f32, &mut w.dhead)?;
        read(&self.actor, |p| {
            let want = Wanted { grads: Some(&mut w.actor_grad), dx: None };
            net.backward(par, p, &w.actor_in, b, &w.actor_acts, &w.dhead, &mut w.scratch, want)
        })??;
        self.actor_opt.step(&self.actor, &self.work.actor_grad)?;
        Ok(loss)
    }

    /// `dL/da` of the actor loss into `work.dact`; returns the loss. Each row's gradient
    /// flows through the critic that gives its minimum (ties: Q1, as `torch.min`'s first
    /// index), so each critic's backward runs on its own rows only (compacted), half the
    /// work of backpropagating zeros through both.
    fn action_gradient(&mut self, alpha: f32) -> Result<f32, AgentError> {
        let (b, o, a) = (self.work.idx.len(), self.obs_dim, self.act_dim);
        let (w, net, par) = (&mut self.work, &self.critic_net, self.threads);
        let np = net.n_params();
        let (q1, q2) = (w.q_acts[0].output(), w.q_acts[1].output());
        let loss = (0..b).map(|r| (alpha * w.logp[r] - q1[r].min(q2[r])) as f64).sum::<f64>() / b as f64;
        for (r, pick) in w.pick_q1.iter_mut().enumerate() {
            *pick = q1[r] <= q2[r];
        }
        w.dq.fill(-1.0 / b as f32);
        read(&self.critic, |p| -> Result<(), AgentError> {
            for q in 0..2 {
                w.rows.clear();
                w.rows.extend((0..b).filter(|&r| w.pick_q1[r] == (q == 0)));
                let c = w.rows.len();
                if c == 0 {
                    continue;
                }
                for (i, &r) in w.rows.iter().enumerate() {
                    w.crit_rows[i * (o + a)..(i + 1) * (o + a)]
                        .copy_from_slice(&w.crit_in[r * (o + a)..(r + 1) * (o + a)]);
                }
                w.q_acts[q].compact_rows(&w.rows);
                let want = Wanted { grads: None, dx: Some((&mut w.dx_rows[..], o..o + a)) };
                let pq = &p[q * np..(q + 1) * np];
                net.backward(par, pq, &w.crit_rows, c, &w.q_acts[q], &w.dq, &mut w.scratch, want)?;
                for (i, &r) in w.rows.iter().enumerate() {
                    w.dact[r * a..(r + 1) * a].copy_from_slice(&w.dx_rows[i * a..(i + 1) * a]);
                }
            }
            Ok(())
        })??;
        Ok(loss as f32)
    }
}

impl std::fmt::Debug for Sac {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Sac")
            .field("obs_dim", &self.obs_dim)
            .field("act_dim", &self.act_dim)
            .field("seed", &self.seed)
            .field("steps", &self.steps)
            .field("updates", &self.updates)
            .field("replay_len", &self.replay.len())
            .field("config", &self.cfg)
            .finish_non_exhaustive()
    }
}

/// Copies `obs` into `dst`, zero-padding or truncating.
fn fill_obs(dst: &mut [f32], obs: &[f32]) {
    let n = dst.len().min(obs.len());
    dst[..n].copy_from_slice(&obs[..n]);
    dst[n..].fill(0.0);
}

pub(crate) fn check_dims(obs_dim: usize, act_dim: usize) -> Result<(), AgentError> {
    if obs_dim == 0 || act_dim == 0 || obs_dim > MAX_DIM || act_dim > MAX_DIM {
        return Err(AgentError::Config(format!(
            "observation and action dimensions must be in 1..={MAX_DIM}, got {obs_dim} and {act_dim}"
        )));
    }
    Ok(())
}

/// The actor (`O -> hidden -> 2A`: mean and log std) and one critic (`O + A -> hidden -> 1`).
pub(crate) fn nets(cfg: &SacConfig, obs_dim: usize, act_dim: usize) -> (Mlp, Mlp) {
    (Mlp::new(obs_dim, &cfg.hidden, 2 * act_dim), Mlp::new(obs_dim + act_dim, &cfg.hidden, 1))
}
