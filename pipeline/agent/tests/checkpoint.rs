//! Determinism and checkpoints: the same seed gives the same bits; saving, loading and
//! continuing is indistinguishable from never stopping.

mod common;

use agent::{Pendulum, Sac, SacConfig, UpdateStats};

/// A small, fast agent whose ring buffer wraps and whose update ratio is fractional, so the
/// checkpoint has to carry the ring position and the schedule.
fn config() -> SacConfig {
    SacConfig {
        hidden: vec![32, 24],
        batch_size: 16,
        buffer_size: 100,
        warmup_steps: 40,
        updates_per_step: 0.4,
        ..SacConfig::default()
    }
}

/// What a run produced: every action and every update's statistics (as bits).
#[derive(Debug, PartialEq)]
struct Trace {
    actions: Vec<u32>,
    stats: Vec<[u32; 5]>,
}

fn bits(s: UpdateStats) -> [u32; 5] {
    [s.critic_loss.to_bits(), s.actor_loss.to_bits(), s.alpha.to_bits(), s.entropy.to_bits(), s.mean_q.to_bits()]
}

/// Runs `steps` Pendulum steps, resetting at the time limit; `state` carries the
/// environment and its observation across calls.
fn run(sac: &mut Sac, state: &mut (Pendulum, [f32; 3], u64), steps: usize, trace: &mut Trace) {
    for _ in 0..steps {
        let (env, obs, episode) = state;
        let a = sac.explore(&obs[..]);
        let det = sac.act_deterministic(&obs[..]);
        let (next, r, truncated) = env.step(a[0]);
        for s in sac.observe(&obs[..], &a, r, &next, false).unwrap() {
            trace.stats.push(bits(s));
        }
        trace.actions.push(a[0].to_bits());
        trace.actions.push(det[0].to_bits());
        *obs = next;
        if truncated {
            *episode += 1;
            *obs = env.reset(*episode);
        }
    }
}

fn start(seed: u64) -> (Sac, (Pendulum, [f32; 3], u64), Trace) {
    let mut env = Pendulum::new();
    let obs = env.reset(0);
    (Sac::new(3, 1, config(), seed).unwrap(), (env, obs, 0), Trace { actions: vec![], stats: vec![] })
}

#[test]
fn same_seed_same_bits_other_seed_differs() {
    let dir = tempfile::tempdir().unwrap();
    let mut traces = Vec::new();
    for (i, seed) in [3u64, 3, 4].into_iter().enumerate() {
        let (mut sac, mut state, mut trace) = start(seed);
        run(&mut sac, &mut state, 250, &mut trace);
        sac.save(&dir.path().join(format!("{i}.safetensors"))).unwrap();
        assert_eq!(sac.updates(), 84, "0.4 updates per step over 210 steps after warm-up");
        traces.push(trace);
    }
    let bytes: Vec<Vec<u8>> =
        (0..3).map(|i| std::fs::read(dir.path().join(format!("{i}.safetensors"))).unwrap()).collect();
    assert_eq!(traces[0], traces[1], "same seed, same actions and losses");
    assert_eq!(bytes[0], bytes[1], "same seed, same checkpoint bytes");
    assert_ne!(traces[0].actions, traces[2].actions, "another seed explores differently");
    assert_ne!(traces[0].stats, traces[2].stats);
    assert_ne!(bytes[0], bytes[2]);
}

#[test]
fn save_load_continue_equals_uninterrupted() {
    let dir = tempfile::tempdir().unwrap();
    let (n, m) = (130, 90); // the buffer (100) has wrapped by the save
    let (mut a, mut state_a, mut trace_a) = start(9);
    run(&mut a, &mut state_a, n + m, &mut trace_a);

    let (mut b, mut state_b, mut trace_b) = start(9);
    run(&mut b, &mut state_b, n, &mut trace_b);
    let path = dir.path().join("mid.safetensors");
    b.save(&path).unwrap();
    drop(b);
    let mut c = Sac::load(&path).unwrap();
    assert_eq!((c.steps(), c.config()), (n as u64, &config()));
    run(&mut c, &mut state_b, m, &mut trace_b);

    assert_eq!(trace_a, trace_b, "actions and losses after the reload");
    let (pa, pc) = (dir.path().join("a.safetensors"), dir.path().join("c.safetensors"));
    a.save(&pa).unwrap();
    c.save(&pc).unwrap();
    assert_eq!(std::fs::read(pa).unwrap(), std::fs::read(pc).unwrap(), "identical final state, byte for byte");
}

#[test]
fn fresh_agent_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let sac = Sac::new(56, 7, SacConfig { hidden: vec![16], ..SacConfig::default() }, 1).unwrap();
    let (p1, p2) = (dir.path().join("1.safetensors"), dir.path().join("2.safetensors"));
    sac.save(&p1).unwrap();
    let back = Sac::load(&p1).unwrap();
    back.save(&p2).unwrap();
    assert_eq!(std::fs::read(&p1).unwrap(), std::fs::read(&p2).unwrap());
    let obs = vec![0.1f32; 56];
    assert_eq!(sac.act_deterministic(&obs), back.act_deterministic(&obs));
    // SB3's state_dict names are there
    let t = common::read_tensors(&p1);
    for name in [
        "actor.latent_pi.0.weight",
        "actor.mu.weight",
        "actor.log_std.bias",
        "critic.qf1.2.weight",
        "critic_target.qf0.0.bias",
        "log_ent_coef",
    ] {
        assert!(t.contains_key(name), "{name}");
    }
    assert_eq!(t["actor.mu.weight"].0, vec![7, 16]);
    assert_eq!(t["critic.qf0.0.weight"].0, vec![16, 63]);
}

#[test]
fn bad_checkpoints_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.safetensors");
    assert!(matches!(Sac::load(&missing), Err(agent::AgentError::Io { .. })));
    let garbage = dir.path().join("garbage.safetensors");
    std::fs::write(&garbage, b"not a checkpoint at all").unwrap();
    assert!(matches!(Sac::load(&garbage), Err(agent::AgentError::Checkpoint { .. })));
    // a valid safetensors file that is not ours
    let other = dir.path().join("other.safetensors");
    let data = vec![0u8; 8];
    let view = safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![2], &data).unwrap();
    safetensors::serialize_to_file([("x", view)], None, &other).unwrap();
    assert!(matches!(Sac::load(&other), Err(agent::AgentError::Checkpoint { .. })));
    // a truncated checkpoint
    let sac = Sac::new(3, 1, config(), 0).unwrap();
    let good = dir.path().join("good.safetensors");
    sac.save(&good).unwrap();
    let bytes = std::fs::read(&good).unwrap();
    let cut = dir.path().join("cut.safetensors");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    assert!(matches!(Sac::load(&cut), Err(agent::AgentError::Checkpoint { .. })));
    // saving into a directory that does not exist
    assert!(sac.save(&dir.path().join("no/such/dir/x.safetensors")).is_err());
}
