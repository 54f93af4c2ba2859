//! The agent's checkpoint: one safetensors file with everything needed to continue
//! bit-identically.
//!
//! Tensor names of the networks are those of stable-baselines3's `SACPolicy.state_dict()`
//! (`actor.latent_pi.0.weight`, `actor.mu.*`, `actor.log_std.*`, `critic.qf0.0.weight`, ...,
//! `critic_target.qf1.4.bias`, shapes `[out, in]`), plus `log_ent_coef` `[1]`; Adam's moments
//! are `adam.exp_avg.<name>` and `adam.exp_avg_sq.<name>`; the replay buffer is
//! `replay.obs` / `replay.next_obs` `[n, O]`, `replay.action` `[n, A]`, `replay.reward` `[n]`
//! (f32) and `replay.terminal` `[n]` (u8). The header's one metadata entry, `sac`, is a JSON
//! object: format and version, dimensions, seed, the config, the counters, Adam's step
//! counts, the ring position and the generator's state (seed, stream, word position).
//! A single entry because safetensors writes a metadata map in hash order; tensors are
//! written sorted by name, so the same agent always gives the same bytes.

use crate::AgentError;
use crate::config::SacConfig;
use crate::feedback::RngState;
use crate::mlp::Mlp;
use crate::params::{Adam, to_vec};
use crate::replay::Replay;
use crate::sac::{Parts, Sac, check_dims, nets};
use rand_chacha::ChaCha8Rng;
use safetensors::tensor::{Dtype, SafeTensors, View};
use serde::{Deserialize, Serialize};
use std::borrow::Cow;
use std::collections::HashMap;
use std::ops::Range;
use std::path::Path;

const FORMAT: &str = "make-paper/sac";
const VERSION: u32 = 1;

/// The header's `sac` metadata entry.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Meta {
    format: String,
    version: u32,
    obs_dim: usize,
    act_dim: usize,
    seed: u64,
    config: SacConfig,
    steps: u64,
    updates: u64,
    replay_pos: usize,
    /// Adam's step counts: actor, critics, log_ent_coef.
    adam_steps: [u64; 3],
    /// The ChaCha8 key (hex), stream and word position (decimal: it is a u128).
    rng_seed: String,
    rng_stream: u64,
    rng_word_pos: String,
}

/// One named slice of a flat parameter vector.
struct Entry {
    name: String,
    shape: Vec<usize>,
    range: Range<usize>,
}

fn entry(name: String, shape: Vec<usize>, start: usize) -> Entry {
    let n: usize = shape.iter().product();
    Entry { name, shape, range: start..start + n }
}

/// SB3's names of the actor's parameters; the last layer's `2A` rows are `mu` then
/// `log_std` (contiguous row blocks of the weight and of the bias).
fn actor_entries(net: &Mlp, act: usize) -> Vec<Entry> {
    let layers = net.layers();
    let last = layers.len() - 1;
    let mut out = Vec::new();
    for (i, l) in layers.iter().enumerate() {
        if i < last {
            out.push(entry(format!("actor.latent_pi.{}.weight", 2 * i), vec![l.fan_out, l.fan_in], l.weight));
            out.push(entry(format!("actor.latent_pi.{}.bias", 2 * i), vec![l.fan_out], l.bias));
        } else {
            out.push(entry("actor.mu.weight".into(), vec![act, l.fan_in], l.weight));
            out.push(entry("actor.log_std.weight".into(), vec![act, l.fan_in], l.weight + act * l.fan_in));
            out.push(entry("actor.mu.bias".into(), vec![act], l.bias));
            out.push(entry("actor.log_std.bias".into(), vec![act], l.bias + act));
        }
    }
    out
}

/// SB3's names of the twin critics' parameters (`qf0` then `qf1`, `nn.Sequential` indices).
fn critic_entries(net: &Mlp, prefix: &str) -> Vec<Entry> {
    let np = net.n_params();
    let mut out = Vec::new();
    for q in 0..2 {
        for (i, l) in net.layers().iter().enumerate() {
            let off = q * np;
            out.push(entry(format!("{prefix}.qf{q}.{}.weight", 2 * i), vec![l.fan_out, l.fan_in], off + l.weight));
            out.push(entry(format!("{prefix}.qf{q}.{}.bias", 2 * i), vec![l.fan_out], off + l.bias));
        }
    }
    out
}

/// A tensor to write, borrowing its data where it can.
struct Raw<'a> {
    dtype: Dtype,
    shape: Vec<usize>,
    data: Cow<'a, [u8]>,
}

impl View for Raw<'_> {
    fn dtype(&self) -> Dtype {
        self.dtype
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Borrowed(&self.data)
    }
    fn data_len(&self) -> usize {
        self.data.len()
    }
}

/// Little-endian bytes of `v` (borrowed on little-endian machines).
fn f32_bytes(v: &[f32]) -> Cow<'_, [u8]> {
    if cfg!(target_endian = "little") {
        // SAFETY: initialised f32 memory is valid as bytes, and u8 has alignment 1.
        Cow::Borrowed(unsafe { std::slice::from_raw_parts(v.as_ptr().cast::<u8>(), std::mem::size_of_val(v)) })
    } else {
        Cow::Owned(v.iter().flat_map(|x| x.to_le_bytes()).collect())
    }
}

fn f32_raw(shape: Vec<usize>, v: &[f32]) -> Raw<'_> {
    Raw { dtype: Dtype::F32, shape, data: f32_bytes(v) }
}

type Named<'a> = Vec<(String, Raw<'a>)>;

/// Adds a flat vector's named slices, optionally with a prefix (Adam's moments).
fn push_entries<'a>(out: &mut Named<'a>, entries: &[Entry], prefix: &str, flat: &'a [f32]) {
    for e in entries {
        out.push((format!("{prefix}{}", e.name), f32_raw(e.shape.clone(), &flat[e.range.clone()])));
    }
}

fn push_adam<'a>(out: &mut Named<'a>, entries: &[Entry], opt: &'a Adam) {
    push_entries(out, entries, "adam.exp_avg.", &opt.m);
    push_entries(out, entries, "adam.exp_avg_sq.", &opt.v);
}

impl Sac {
    fn meta(&self) -> Meta {
        let rng = RngState::of(&self.rng);
        Meta {
            format: FORMAT.into(),
            version: VERSION,
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            seed: self.seed,
            config: self.cfg.clone(),
            steps: self.steps,
            updates: self.updates,
            replay_pos: self.replay.pos,
            adam_steps: [self.actor_opt.t, self.critic_opt.t, self.alpha_opt.t],
            rng_seed: rng.seed,
            rng_stream: rng.stream,
            rng_word_pos: rng.word_pos,
        }
    }

    /// Everything needed to continue bit-identically: networks, target networks, optimiser
    /// moments and step counts, log alpha, replay buffer contents and position, generator
    /// state, counters. One safetensors file (metadata in its header), written to a
    /// temporary file beside `path` and renamed over it.
    pub fn save(&self, path: &Path) -> Result<(), AgentError> {
        let ck = |reason: String| AgentError::Checkpoint { path: path.to_path_buf(), reason };
        let meta = serde_json::to_string(&self.meta()).map_err(|e| ck(e.to_string()))?;
        let (actor, critic, target) = (to_vec(&self.actor)?, to_vec(&self.critic)?, to_vec(&self.critic_target)?);
        let log_alpha = to_vec(&self.log_alpha)?;
        let (ae, ce, te) = (
            actor_entries(&self.actor_net, self.act_dim),
            critic_entries(&self.critic_net, "critic"),
            critic_entries(&self.critic_net, "critic_target"),
        );
        let mut t: Named<'_> = Vec::new();
        push_entries(&mut t, &ae, "", &actor);
        push_entries(&mut t, &ce, "", &critic);
        push_entries(&mut t, &te, "", &target);
        push_adam(&mut t, &ae, &self.actor_opt);
        push_adam(&mut t, &ce, &self.critic_opt);
        let la = [entry("log_ent_coef".into(), vec![1], 0)];
        push_entries(&mut t, &la, "", &log_alpha);
        push_adam(&mut t, &la, &self.alpha_opt);
        self.push_replay(&mut t);
        let info = HashMap::from([("sac".to_string(), meta)]);
        safetensors::serialize_to_file(t, Some(info), path).map_err(|e| match e {
            safetensors::SafeTensorError::IoError(source) => AgentError::Io { path: path.to_path_buf(), source },
            e => ck(e.to_string()),
        })
    }

    fn push_replay<'a>(&'a self, t: &mut Named<'a>) {
        let r = &self.replay;
        let (n, o, a) = (r.len(), self.obs_dim, self.act_dim);
        t.push(("replay.obs".into(), f32_raw(vec![n, o], &r.obs)));
        t.push(("replay.next_obs".into(), f32_raw(vec![n, o], &r.next_obs)));
        t.push(("replay.action".into(), f32_raw(vec![n, a], &r.action)));
        t.push(("replay.reward".into(), f32_raw(vec![n], &r.reward)));
        let terminal = Raw { dtype: Dtype::U8, shape: vec![n], data: Cow::Borrowed(&r.terminal) };
        t.push(("replay.terminal".into(), terminal));
    }

    /// Restores an agent saved by [`Sac::save`]; it continues exactly as the saved one would
    /// have (same actions, updates and bytes).
    pub fn load(path: &Path) -> Result<Sac, AgentError> {
        let bytes = std::fs::read(path).map_err(|source| AgentError::Io { path: path.to_path_buf(), source })?;
        let ck = |reason: String| AgentError::Checkpoint { path: path.to_path_buf(), reason };
        from_bytes(&bytes).map_err(ck)
    }
}

fn from_bytes(bytes: &[u8]) -> Result<Sac, String> {
    let st = SafeTensors::deserialize(bytes).map_err(|e| format!("not a safetensors file: {e}"))?;
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| e.to_string())?;
    let json = header.metadata().as_ref().and_then(|m| m.get("sac")).ok_or("no `sac` metadata entry")?;
    let m: Meta = serde_json::from_str(json).map_err(|e| format!("bad `sac` metadata: {e}"))?;
    if m.format != FORMAT || m.version != VERSION {
        return Err(format!("format {} version {}, expected {FORMAT} version {VERSION}", m.format, m.version));
    }
    m.config.validate().map_err(|e| e.to_string())?;
    check_dims(m.obs_dim, m.act_dim).map_err(|e| e.to_string())?;
    let (actor_net, critic_net) = nets(&m.config, m.obs_dim, m.act_dim);
    let ae = actor_entries(&actor_net, m.act_dim);
    let (ce, te) = (critic_entries(&critic_net, "critic"), critic_entries(&critic_net, "critic_target"));
    let la = [entry("log_ent_coef".into(), vec![1], 0)];
    let (na, nc) = (actor_net.n_params(), 2 * critic_net.n_params());
    let adam = |e: &[Entry], n: usize, lr: f64, t: u64| -> Result<Adam, String> {
        let m = gather(&st, e, "adam.exp_avg.", n)?;
        let v = gather(&st, e, "adam.exp_avg_sq.", n)?;
        Ok(Adam { lr, t, m, v })
    };
    let cfg = &m.config;
    let parts = Parts {
        actor: gather(&st, &ae, "", na)?,
        critic: gather(&st, &ce, "", nc)?,
        critic_target: gather(&st, &te, "", nc)?,
        log_alpha: gather(&st, &la, "", 1)?[0],
        actor_opt: adam(&ae, na, cfg.actor_lr, m.adam_steps[0])?,
        critic_opt: adam(&ce, nc, cfg.critic_lr, m.adam_steps[1])?,
        alpha_opt: adam(&la, 1, cfg.alpha_lr, m.adam_steps[2])?,
    };
    let replay = read_replay(&st, &m)?;
    let rng = restore_rng(&m)?;
    Sac::assemble(m.config.clone(), m.obs_dim, m.act_dim, m.seed, parts, replay, rng, (m.steps, m.updates))
        .map_err(|e| e.to_string())
}

/// A tensor's data as `T` values, checking dtype and shape.
fn tensor_data<T>(
    st: &SafeTensors<'_>,
    name: &str,
    dtype: Dtype,
    shape: &[usize],
    conv: impl Fn(&[u8]) -> T,
) -> Result<Vec<T>, String> {
    let t = st.tensor(name).map_err(|_| format!("missing tensor {name}"))?;
    if t.dtype() != dtype || t.shape() != shape {
        return Err(format!("tensor {name}: {:?} {:?}, expected {dtype:?} {shape:?}", t.dtype(), t.shape()));
    }
    let size = dtype.bitsize() / 8;
    Ok(t.data().chunks_exact(size).map(conv).collect())
}

fn f32_data(st: &SafeTensors<'_>, name: &str, shape: &[usize]) -> Result<Vec<f32>, String> {
    tensor_data(st, name, Dtype::F32, shape, |b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
}

/// Rebuilds a flat vector of `n` values from its named slices.
fn gather(st: &SafeTensors<'_>, entries: &[Entry], prefix: &str, n: usize) -> Result<Vec<f32>, String> {
    let mut flat = vec![0f32; n];
    for e in entries {
        let v = f32_data(st, &format!("{prefix}{}", e.name), &e.shape)?;
        flat[e.range.clone()].copy_from_slice(&v);
    }
    Ok(flat)
}

fn read_replay(st: &SafeTensors<'_>, m: &Meta) -> Result<Replay, String> {
    let (o, a, cap) = (m.obs_dim, m.act_dim, m.config.buffer_size);
    let reward_info = st.tensor("replay.reward").map_err(|_| "missing tensor replay.reward")?;
    let n = reward_info.shape().first().copied().unwrap_or(0);
    let mut r = Replay::new(cap, o, a);
    r.obs = f32_data(st, "replay.obs", &[n, o])?;
    r.next_obs = f32_data(st, "replay.next_obs", &[n, o])?;
    r.action = f32_data(st, "replay.action", &[n, a])?;
    r.reward = f32_data(st, "replay.reward", &[n])?;
    r.terminal = tensor_data(st, "replay.terminal", Dtype::U8, &[n], |b| b[0])?;
    r.pos = m.replay_pos;
    let pos_ok = if n < cap { r.pos == n } else { r.pos < cap };
    if n > cap || !pos_ok || (m.steps as u128) < n as u128 {
        return Err(format!("replay buffer of {n} transitions at position {} does not fit capacity {cap}", r.pos));
    }
    Ok(r)
}

fn restore_rng(m: &Meta) -> Result<ChaCha8Rng, String> {
    RngState { seed: m.rng_seed.clone(), stream: m.rng_stream, word_pos: m.rng_word_pos.clone() }.generator()
}
