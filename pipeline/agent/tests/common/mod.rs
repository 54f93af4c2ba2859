//! Independent f64 references for the tests: a plain MLP forward, the squashed Gaussian,
//! central finite differences, a whole SAC update (gradients by finite differences, Adam,
//! Polyak), and readers of the agent's checkpoint.
#![allow(dead_code)]

use std::collections::HashMap;
use std::path::Path;

/// A small seeded generator for test data (splitmix64), independent of the crate's.
pub struct TestRng(pub u64);

impl TestRng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [-1, 1).
    pub fn sym(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }
    pub fn vec(&mut self, n: usize, scale: f64) -> Vec<f32> {
        (0..n).map(|_| (scale * self.sym()) as f32).collect()
    }
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
    /// Approximately standard normal (sum of 12 uniforms minus 6).
    pub fn normal(&mut self) -> f64 {
        (0..12).map(|_| (self.sym() + 1.0) / 2.0).sum::<f64>() - 6.0
    }
}

pub fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

/// Layer outputs of the MLP `sizes` (ReLU on hidden layers) with the crate's parameter
/// layout (per layer: weight [out, in] row-major, then bias).
pub fn mlp_forward(sizes: &[usize], p: &[f64], x: &[f64], rows: usize) -> Vec<Vec<f64>> {
    let mut outs: Vec<Vec<f64>> = Vec::new();
    let mut off = 0;
    for l in 0..sizes.len() - 1 {
        let (fi, fo) = (sizes[l], sizes[l + 1]);
        let input = if l == 0 { x } else { &outs[l - 1][..] };
        let (w, b) = (&p[off..off + fi * fo], &p[off + fi * fo..off + fi * fo + fo]);
        off += fi * fo + fo;
        let mut out = vec![0.0; rows * fo];
        for r in 0..rows {
            for j in 0..fo {
                let mut s = b[j];
                for i in 0..fi {
                    s += w[j * fi + i] * input[r * fi + i];
                }
                out[r * fo + j] = if l + 2 < sizes.len() { s.max(0.0) } else { s };
            }
        }
        outs.push(out);
    }
    outs
}

pub fn mlp_out(sizes: &[usize], p: &[f64], x: &[f64], rows: usize) -> Vec<f64> {
    mlp_forward(sizes, p, x, rows).pop().unwrap()
}

pub fn n_params(sizes: &[usize]) -> usize {
    sizes.windows(2).map(|w| w[0] * w[1] + w[1]).sum()
}

/// Central difference of `f` at `x` along every coordinate.
pub fn fd_grad(x: &[f64], h: f64, mut f: impl FnMut(&[f64]) -> f64) -> Vec<f64> {
    let mut x = x.to_vec();
    (0..x.len())
        .map(|i| {
            let v = x[i];
            x[i] = v + h;
            let up = f(&x);
            x[i] = v - h;
            let down = f(&x);
            x[i] = v;
            (up - down) / (2.0 * h)
        })
        .collect()
}

/// Squashed-Gaussian actions and log-probabilities (SB3's formula) from head rows
/// `[mu | raw log std]`.
/// With `epsilon` SB3's `ln(1 - tanh^2 + 1e-6)`, else the exact `ln(1 - tanh^2)` (in f64,
/// exact wherever tanh does not round to 1).
pub fn squash(
    head: &[f64],
    eps: &[f64],
    rows: usize,
    a: usize,
    lo: f64,
    hi: f64,
    epsilon: bool,
) -> (Vec<f64>, Vec<f64>) {
    let (mut act, mut logp) = (vec![0.0; rows * a], vec![0.0; rows]);
    for r in 0..rows {
        let mut lp = 0.0;
        for j in 0..a {
            let mu = head[r * 2 * a + j];
            let ls = head[r * 2 * a + a + j].clamp(lo, hi);
            let std = ls.exp();
            let u = mu + std * eps[r * a + j];
            let t = u.tanh();
            act[r * a + j] = t;
            let gauss = -((u - mu) * (u - mu)) / (2.0 * std * std) - ls - 0.5 * (2.0 * std::f64::consts::PI).ln();
            lp += gauss - (1.0 - t * t + if epsilon { 1e-6 } else { 0.0 }).ln();
        }
        logp[r] = lp;
    }
    (act, logp)
}

/// The replay rows of one batch.
pub struct Batch {
    pub obs: Vec<f64>,
    pub act: Vec<f64>,
    pub rew: Vec<f64>,
    pub next: Vec<f64>,
    pub not_done: Vec<f64>,
}

pub struct AdamRef {
    pub m: Vec<f64>,
    pub v: Vec<f64>,
    pub t: i32,
}

impl AdamRef {
    pub fn new(n: usize) -> Self {
        AdamRef { m: vec![0.0; n], v: vec![0.0; n], t: 0 }
    }
    /// torch.optim.Adam's step (betas 0.9, 0.999, eps 1e-8).
    pub fn step(&mut self, p: &mut [f64], g: &[f64], lr: f64) {
        self.t += 1;
        let (b1, b2) = (0.9f64, 0.999f64);
        let bc1 = 1.0 - b1.powi(self.t);
        let bc2 = 1.0 - b2.powi(self.t);
        for i in 0..p.len() {
            self.m[i] = b1 * self.m[i] + (1.0 - b1) * g[i];
            self.v[i] = b2 * self.v[i] + (1.0 - b2) * g[i] * g[i];
            let denom = self.v[i].sqrt() / bc2.sqrt() + 1e-8;
            p[i] -= lr / bc1 * self.m[i] / denom;
        }
    }
}

/// SAC in f64 with every gradient by central finite differences of the loss it belongs to.
pub struct RefSac {
    pub obs: usize,
    pub act: usize,
    pub hidden: Vec<usize>,
    pub actor: Vec<f64>,
    pub critic: Vec<f64>,
    pub target: Vec<f64>,
    pub log_alpha: f64,
    pub opt: [AdamRef; 3],
    pub lr: [f64; 3],
    pub gamma: f64,
    pub tau: f64,
    pub target_entropy: f64,
    pub log_std: (f64, f64),
    /// The gradients of the last update (actor, critic, log alpha).
    pub last_grads: [Vec<f64>; 3],
}

pub struct RefStats {
    pub critic_loss: f64,
    pub actor_loss: f64,
    pub alpha: f64,
    pub entropy: f64,
    pub mean_q: f64,
}

impl RefSac {
    pub fn actor_sizes(&self) -> Vec<usize> {
        [vec![self.obs], self.hidden.clone(), vec![2 * self.act]].concat()
    }
    pub fn critic_sizes(&self) -> Vec<usize> {
        [vec![self.obs + self.act], self.hidden.clone(), vec![1]].concat()
    }

    fn q(&self, critic: &[f64], q: usize, s: &[f64], a: &[f64], rows: usize) -> Vec<f64> {
        let sz = self.critic_sizes();
        let np = n_params(&sz);
        let mut x = Vec::with_capacity(rows * (self.obs + self.act));
        for r in 0..rows {
            x.extend_from_slice(&s[r * self.obs..(r + 1) * self.obs]);
            x.extend_from_slice(&a[r * self.act..(r + 1) * self.act]);
        }
        mlp_out(&sz, &critic[q * np..(q + 1) * np], &x, rows)
    }

    fn policy(&self, actor: &[f64], s: &[f64], eps: &[f64], rows: usize) -> (Vec<f64>, Vec<f64>) {
        let head = mlp_out(&self.actor_sizes(), actor, s, rows);
        squash(&head, eps, rows, self.act, self.log_std.0, self.log_std.1, true)
    }

    /// One update on `batch` with noise `eps` (`[2B, A]`: observations' rows first).
    pub fn update(&mut self, batch: &Batch, eps: &[f64]) -> RefStats {
        let b = batch.rew.len();
        let (e_obs, e_next) = eps.split_at(b * self.act);
        let (_, logp) = self.policy(&self.actor, &batch.obs, e_obs, b);
        let alpha = self.log_alpha.exp();
        let mean_lp = logp.iter().sum::<f64>() / b as f64;
        let g_alpha = vec![-(mean_lp + self.target_entropy)];
        let mut la = [self.log_alpha];
        self.opt[2].step(&mut la, &g_alpha, self.lr[2]);
        self.log_alpha = la[0];
        // targets
        let (a_next, lp_next) = self.policy(&self.actor, &batch.next, e_next, b);
        let (t1, t2) =
            (self.q(&self.target, 0, &batch.next, &a_next, b), self.q(&self.target, 1, &batch.next, &a_next, b));
        let y: Vec<f64> = (0..b)
            .map(|r| batch.rew[r] + batch.not_done[r] * self.gamma * (t1[r].min(t2[r]) - alpha * lp_next[r]))
            .collect();
        let critic_loss = |c: &[f64]| {
            let (q1, q2) = (self.q(c, 0, &batch.obs, &batch.act, b), self.q(c, 1, &batch.obs, &batch.act, b));
            let mse = |q: &[f64]| q.iter().zip(&y).map(|(q, y)| (q - y) * (q - y)).sum::<f64>() / b as f64;
            0.5 * (mse(&q1) + mse(&q2))
        };
        let c_loss = critic_loss(&self.critic);
        let q_of = |q| self.q(&self.critic, q, &batch.obs, &batch.act, b).iter().sum::<f64>();
        let mean_q = (q_of(0) + q_of(1)) / (2 * b) as f64;
        let g_critic = fd_grad(&self.critic, 1e-6, critic_loss);
        let mut critic = self.critic.clone();
        self.opt[1].step(&mut critic, &g_critic, self.lr[1]);
        self.critic = critic;
        // actor through the updated critics
        let actor_loss = |p: &[f64]| {
            let (a_pi, lp) = self.policy(p, &batch.obs, e_obs, b);
            let (q1, q2) =
                (self.q(&self.critic, 0, &batch.obs, &a_pi, b), self.q(&self.critic, 1, &batch.obs, &a_pi, b));
            (0..b).map(|r| alpha * lp[r] - q1[r].min(q2[r])).sum::<f64>() / b as f64
        };
        let a_loss = actor_loss(&self.actor);
        let g_actor = fd_grad(&self.actor, 1e-6, actor_loss);
        let mut actor = self.actor.clone();
        self.opt[0].step(&mut actor, &g_actor, self.lr[0]);
        self.actor = actor;
        for (t, c) in self.target.iter_mut().zip(&self.critic) {
            *t = (1.0 - self.tau) * *t + self.tau * c;
        }
        self.last_grads = [g_actor, g_critic, g_alpha];
        RefStats { critic_loss: c_loss, actor_loss: a_loss, alpha, entropy: -mean_lp, mean_q }
    }
}

/// All f32 tensors of a safetensors file by name, with their shapes.
pub fn read_tensors(path: &Path) -> HashMap<String, (Vec<usize>, Vec<f32>)> {
    let bytes = std::fs::read(path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    st.tensors()
        .into_iter()
        .filter(|(_, t)| t.dtype() == safetensors::Dtype::F32)
        .map(|(name, t)| {
            let v = t.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
            (name, (t.shape().to_vec(), v))
        })
        .collect()
}

/// The flat parameter vectors (actor, critic, critic target, log alpha) of a checkpoint, in
/// the crate's layout, from SB3's tensor names.
pub fn flat_params(t: &HashMap<String, (Vec<usize>, Vec<f32>)>, layers: usize, prefix: &str) -> [Vec<f32>; 4] {
    let get = |n: String| t.get(&format!("{prefix}{n}")).unwrap_or_else(|| panic!("missing {prefix}{n}")).1.clone();
    let mut actor = Vec::new();
    for i in 0..layers - 1 {
        actor.extend(get(format!("actor.latent_pi.{}.weight", 2 * i)));
        actor.extend(get(format!("actor.latent_pi.{}.bias", 2 * i)));
    }
    for n in ["actor.mu.weight", "actor.log_std.weight", "actor.mu.bias", "actor.log_std.bias"] {
        actor.extend(get(n.into()));
    }
    let critic = |p: &str| {
        let mut c = Vec::new();
        for q in 0..2 {
            for i in 0..layers {
                c.extend(get(format!("{p}.qf{q}.{}.weight", 2 * i)));
                c.extend(get(format!("{p}.qf{q}.{}.bias", 2 * i)));
            }
        }
        c
    };
    let (c, ct) = (critic("critic"), if prefix.is_empty() { critic("critic_target") } else { Vec::new() });
    [actor, c, ct, get("log_ent_coef".into())]
}

/// The f64 backward of `mlp_forward` for the loss `sum(out * dout)`: parameter gradients
/// and the input gradient.
pub fn mlp_backward(sizes: &[usize], p: &[f64], x: &[f64], rows: usize, dout: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let outs = mlp_forward(sizes, p, x, rows);
    let mut offs = vec![0];
    for w in sizes.windows(2) {
        offs.push(offs.last().unwrap() + w[0] * w[1] + w[1]);
    }
    let mut grads = vec![0.0; n_params(sizes)];
    let mut g = dout.to_vec();
    for l in (0..sizes.len() - 1).rev() {
        let (fi, fo, off) = (sizes[l], sizes[l + 1], offs[l]);
        let input = if l == 0 { x } else { &outs[l - 1][..] };
        let mut gin = vec![0.0; rows * fi];
        for r in 0..rows {
            for j in 0..fo {
                let gj = g[r * fo + j];
                grads[off + fi * fo + j] += gj;
                for i in 0..fi {
                    grads[off + j * fi + i] += gj * input[r * fi + i];
                    gin[r * fi + i] += gj * p[off + j * fi + i];
                }
            }
        }
        if l > 0 {
            for (gv, &h) in gin.iter_mut().zip(input) {
                if h <= 0.0 {
                    *gv = 0.0;
                }
            }
        }
        g = gin;
    }
    (grads, g)
}
