//! A SAC gradient step of the crate against an independent f64 reference (`common::RefSac`:
//! the same losses written out directly, every gradient by central finite differences,
//! PyTorch's Adam formula, Polyak averaging), on a tiny agent whose batch holds repeated
//! rows and terminal transitions.

mod common;

use agent::{Sac, SacConfig};
use common::*;

const OBS: usize = 3;
const ACT: usize = 2;
const BATCH: usize = 8;

fn config() -> SacConfig {
    SacConfig {
        // >= 16 wide, so the hidden layers run on the AVX-512 kernel where there is one.
        hidden: vec![20, 17],
        batch_size: BATCH,
        buffer_size: 64,
        warmup_steps: 0,
        updates_per_step: 0.0,
        actor_lr: 1e-3,
        critic_lr: 2e-3,
        alpha_lr: 3e-3,
        ..SacConfig::default()
    }
}

/// obs, action, reward, next obs, terminal
type Transition = (Vec<f32>, Vec<f32>, f32, Vec<f32>, bool);

/// An agent holding 12 transitions (every third one terminal), and its checkpoint tensors.
fn agent_with_data(dir: &std::path::Path) -> (Sac, Vec<Transition>) {
    let mut sac = Sac::new(OBS, ACT, config(), 11).unwrap();
    let mut rng = TestRng(5);
    let mut data = Vec::new();
    for i in 0..12 {
        let t = (rng.vec(OBS, 1.5), rng.vec(ACT, 1.0), rng.sym() as f32, rng.vec(OBS, 1.5), i % 3 == 2);
        assert_eq!(sac.observe(&t.0, &t.1, t.2, &t.3, t.4).unwrap(), []);
        data.push(t);
    }
    sac.save(&dir.join("start.safetensors")).unwrap();
    (sac, data)
}

fn reference(sac: &Sac, dir: &std::path::Path) -> RefSac {
    let cfg = sac.config();
    let t = read_tensors(&dir.join("start.safetensors"));
    let [actor, critic, target, la] = flat_params(&t, cfg.hidden.len() + 1, "");
    assert_eq!(critic, target, "targets start as copies of the critics");
    RefSac {
        obs: OBS,
        act: ACT,
        hidden: cfg.hidden.clone(),
        actor: f64s(&actor),
        critic: f64s(&critic),
        target: f64s(&target),
        log_alpha: la[0] as f64,
        opt: [AdamRef::new(actor.len()), AdamRef::new(critic.len()), AdamRef::new(1)],
        lr: [cfg.actor_lr, cfg.critic_lr, cfg.alpha_lr],
        gamma: cfg.gamma,
        tau: cfg.tau,
        target_entropy: -(ACT as f64),
        log_std: (cfg.log_std_min, cfg.log_std_max),
        last_grads: Default::default(),
    }
}

fn batch(data: &[Transition], idx: &[usize]) -> Batch {
    let mut b = Batch { obs: vec![], act: vec![], rew: vec![], next: vec![], not_done: vec![] };
    for &i in idx {
        let (s, a, r, s2, d) = &data[i];
        b.obs.extend(f64s(s));
        b.act.extend(f64s(a));
        b.rew.push(*r as f64);
        b.next.extend(f64s(s2));
        b.not_done.push(if *d { 0.0 } else { 1.0 });
    }
    b
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * (1.0 + b.abs())
}

/// Compares parameters after `steps` Adam steps. Where a gradient component is tiny
/// relative to its tensor's scale (|g| < 1e-3 rms) at some step, Adam's `m / sqrt(v)` is
/// ill-conditioned (f32 rounding of g can flip it), so those may differ by up to the total
/// step length; all others must agree to 5e-7 (f32 rounding of the parameters, ~1e-8, plus
/// Adam's normalised steps agreeing to ~1e-3 of lr).
fn compare(name: &str, ours: &[f32], reference: &[f64], ill: &[bool], max_move: f64) {
    assert_eq!(ours.len(), reference.len(), "{name}: size");
    let mut worst = 0f64;
    for i in 0..ours.len() {
        let d = (ours[i] as f64 - reference[i]).abs();
        let tol = if ill[i] { max_move + 5e-7 } else { 5e-7 };
        assert!(d <= tol, "{name}[{i}]: ours {} reference {} (ill-conditioned: {})", ours[i], reference[i], ill[i]);
        if !ill[i] {
            worst = worst.max(d);
        }
    }
    let n_ill = ill.iter().filter(|&&x| x).count();
    println!("{name}: max deviation {worst:.2e} over {} well-conditioned values ({n_ill} ill)", ours.len() - n_ill);
}

#[test]
fn three_updates_match_the_f64_reference() {
    let dir = tempfile::tempdir().unwrap();
    let (mut sac, data) = agent_with_data(dir.path());
    let mut r = reference(&sac, dir.path());
    let mut rng = TestRng(77);
    let (na, nc) = (r.actor.len(), r.critic.len());
    let (mut ill_a, mut ill_c) = (vec![false; na], vec![false; nc]);
    let flag = |ill: &mut [bool], g: &[f64]| {
        let rms = (g.iter().map(|x| x * x).sum::<f64>() / g.len() as f64).sqrt();
        for (f, x) in ill.iter_mut().zip(g) {
            // exact zeros (dead ReLU units) are exact in both and stay strict
            *f |= *x != 0.0 && x.abs() < 1e-3 * rms;
        }
    };
    for step in 0..3 {
        // repeated rows on purpose: sampling is with replacement
        let idx: Vec<usize> = (0..BATCH).map(|i| if i == 3 { 0 } else { rng.below(data.len()) }).collect();
        let eps: Vec<f32> = (0..2 * BATCH * ACT).map(|_| rng.normal() as f32).collect();
        let ours = sac.update_with(&idx, &eps).unwrap();
        let theirs = r.update(&batch(&data, &idx), &f64s(&eps));
        flag(&mut ill_a, &r.last_grads[0]);
        flag(&mut ill_c, &r.last_grads[1]);
        println!("step {step}: ours {ours:?}");
        assert!(
            close(ours.critic_loss as f64, theirs.critic_loss, 1e-4),
            "critic loss {} vs {}",
            ours.critic_loss,
            theirs.critic_loss
        );
        assert!(
            close(ours.actor_loss as f64, theirs.actor_loss, 1e-4),
            "actor loss {} vs {}",
            ours.actor_loss,
            theirs.actor_loss
        );
        assert!(close(ours.alpha as f64, theirs.alpha, 1e-6), "alpha {} vs {}", ours.alpha, theirs.alpha);
        assert!(close(ours.entropy as f64, theirs.entropy, 1e-4), "entropy {} vs {}", ours.entropy, theirs.entropy);
        assert!(close(ours.mean_q as f64, theirs.mean_q, 1e-4), "mean Q {} vs {}", ours.mean_q, theirs.mean_q);
    }
    assert_eq!(sac.updates(), 3);
    sac.save(&dir.path().join("end.safetensors")).unwrap();
    let t = read_tensors(&dir.path().join("end.safetensors"));
    let [actor, critic, target, la] = flat_params(&t, 3, "");
    compare("actor", &actor, &r.actor, &ill_a, 3.0 * r.lr[0]);
    compare("critic", &critic, &r.critic, &ill_c, 3.0 * r.lr[1]);
    // The target moves by tau times the critic's moves: tighter than the critics themselves.
    compare("critic_target", &target, &r.target, &ill_c, 3.0 * r.lr[1]);
    assert!((la[0] as f64 - r.log_alpha).abs() < 1e-6, "log alpha {} vs {}", la[0], r.log_alpha);
    // Adam's state is in the checkpoint too: the first moments match the reference's.
    let [m_actor, ..] = flat_params(&t, 3, "adam.exp_avg.");
    let scale = r.opt[0].m.iter().fold(0f64, |a, x| a.max(x.abs()));
    for (i, (&ours, &theirs)) in m_actor.iter().zip(&r.opt[0].m).enumerate() {
        assert!((ours as f64 - theirs).abs() <= 1e-4 * scale, "exp_avg[{i}]: {ours} vs {theirs}");
    }
}

#[test]
fn target_critics_move_by_tau() {
    let dir = tempfile::tempdir().unwrap();
    let (mut sac, _) = agent_with_data(dir.path());
    let tau = sac.config().tau as f32;
    let eps = vec![0.3f32; 2 * BATCH * ACT];
    sac.update_with(&[0, 1, 2, 3, 4, 5, 6, 7], &eps).unwrap();
    sac.save(&dir.path().join("a.safetensors")).unwrap();
    sac.update_with(&[7, 6, 5, 4, 3, 2, 1, 0], &eps).unwrap();
    sac.save(&dir.path().join("b.safetensors")).unwrap();
    let [_, _, target_a, _] = flat_params(&read_tensors(&dir.path().join("a.safetensors")), 3, "");
    let [_, critic_b, target_b, _] = flat_params(&read_tensors(&dir.path().join("b.safetensors")), 3, "");
    let mut moved = 0;
    for i in 0..target_a.len() {
        // SB3's polyak_update: target.mul_(1 - tau); target.add_(online, alpha=tau), in f32
        let expect = target_a[i] * (1.0 - tau) + tau * critic_b[i];
        assert_eq!(target_b[i].to_bits(), expect.to_bits(), "target[{i}]");
        moved += (target_b[i] != target_a[i]) as usize;
    }
    assert!(moved > target_a.len() / 2, "the targets moved ({moved} of {})", target_a.len());
}

#[test]
fn update_hook_rejects_bad_batches() {
    let dir = tempfile::tempdir().unwrap();
    let (mut sac, _) = agent_with_data(dir.path());
    let eps = vec![0.0f32; 2 * BATCH * ACT];
    assert!(sac.update_with(&[0; BATCH - 1], &eps).is_err());
    assert!(sac.update_with(&[12; BATCH], &eps).is_err(), "index past the buffer");
    assert!(sac.update_with(&[0; BATCH], &eps[1..]).is_err());
    let mut nan = eps.clone();
    nan[3] = f32::NAN;
    assert!(sac.update_with(&[0; BATCH], &nan).is_err());
    assert_eq!(sac.updates(), 0);
}
