//! Every instruction-set path this CPU supports (`simd::force`, what `MAKE_PAPER_SIMD`
//! selects), on the same SAC training run of Pendulum.
//!
//! - The baseline and AVX2 paths differ only in the element-wise kernels (bias + ReLU, Adam,
//!   Polyak, ...), which use IEEE-exact operations in a fixed order: the same bits, every
//!   update statistic, every action, the saved agent.
//! - The AVX-512 path also replaces `gemm` by this crate's own product, which sums in another
//!   order: its results agree to float rounding, not bit for bit (the product itself is
//!   compared with `gemm` in `kernels::paths`), so the first update's statistics are compared
//!   with a tolerance, and training then drifts apart as any two summation orders do.
//!
//! One test in its own binary, since the level is process-wide.

use agent::{Pendulum, Sac, SacConfig, UpdateStats};
use simd::Level;

struct Run {
    stats: Vec<UpdateStats>,
    actions: Vec<u32>,
    saved: Vec<u8>,
}

fn train(dir: &std::path::Path, level: Level) -> Run {
    simd::force(level).unwrap();
    let cfg = SacConfig { hidden: vec![32, 32], batch_size: 32, warmup_steps: 64, ..SacConfig::default() };
    let mut sac = Sac::new(3, 1, cfg, 5).unwrap();
    let mut env = Pendulum::new();
    let mut obs = env.reset(1);
    let (mut stats, mut actions) = (Vec::new(), Vec::new());
    for _ in 0..160 {
        let a = sac.explore(&obs);
        actions.push(a[0].to_bits());
        let (next, r, truncated) = env.step(a[0]);
        stats.extend(sac.observe(&obs, &a, r, &next, false).unwrap());
        obs = if truncated { env.reset(2) } else { next };
    }
    let path = dir.join(format!("{}.safetensors", level.name()));
    sac.save(&path).unwrap();
    Run { stats, actions, saved: std::fs::read(&path).unwrap() }
}

fn bits(s: &UpdateStats) -> [u32; 5] {
    [s.critic_loss, s.actor_loss, s.alpha, s.entropy, s.mean_q].map(f32::to_bits)
}

#[test]
fn baseline_and_avx2_give_the_same_bits_and_avx512_agrees_to_rounding() {
    let dir = tempfile::tempdir().unwrap();
    let runs: Vec<(Level, Run)> = simd::supported().map(|level| (level, train(dir.path(), level))).collect();
    eprintln!("paths compared: {:?}", runs.iter().map(|(l, _)| l.name()).collect::<Vec<_>>());
    let exact: Vec<&(Level, Run)> = runs.iter().filter(|(l, _)| *l <= Level::Avx2).collect();
    let (first, reference) = exact[0];
    assert_eq!(reference.stats.len(), 160 - 64);
    for (level, run) in &exact[1..] {
        let (a, b) =
            (reference.stats.iter().map(bits).collect::<Vec<_>>(), run.stats.iter().map(bits).collect::<Vec<_>>());
        assert_eq!(a, b, "update statistics differ between {} and {}", first.name(), level.name());
        assert_eq!(reference.actions, run.actions, "actions differ between {} and {}", first.name(), level.name());
        assert!(reference.saved == run.saved, "saved agents differ between {} and {}", first.name(), level.name());
    }
    if let Some((_, wide)) = runs.iter().find(|(l, _)| *l == Level::Avx512) {
        let (x, y) = (&wide.stats[0], &reference.stats[0]);
        let close = |a: f32, b: f32| (a - b).abs() <= 1e-5 * (1.0 + a.abs().max(b.abs()));
        for (a, b) in bits(x).iter().zip(bits(y)) {
            assert!(close(f32::from_bits(*a), f32::from_bits(b)), "first update: AVX-512 {x:?} vs {y:?}");
        }
        // The forced level took effect: over the run, the other product's rounding shows.
        let all = |r: &Run| r.stats.iter().map(bits).collect::<Vec<_>>();
        assert_ne!(all(wide), all(reference), "AVX-512 gave the bits of the other paths: was it run?");
        // Warm-up actions come from the generator alone, so they are the same bits.
        assert_eq!(wide.actions[..64], reference.actions[..64]);
    }
}
