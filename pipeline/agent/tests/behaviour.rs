//! What the agent promises outside the arithmetic: the warm-up and the update schedule,
//! actions in [-1, 1], the clamp of the log std, the deterministic policy leaving the
//! generator alone, and errors instead of panics on bad input.

use agent::{AgentError, Sac, SacConfig};

fn small() -> SacConfig {
    SacConfig { hidden: vec![16, 16], batch_size: 8, warmup_steps: 10, ..SacConfig::default() }
}

fn feed(sac: &mut Sac, steps: usize) -> usize {
    let mut ran = 0;
    for i in 0..steps {
        let obs = [(i as f32 * 0.1).sin(), 0.5, -0.2];
        let a = sac.explore(&obs);
        ran += sac.observe(&obs, &a, -1.0, &[0.1, 0.2, 0.3], i % 7 == 0).unwrap().len();
    }
    ran
}

#[test]
fn warm_up_is_uniform_and_has_no_updates() {
    let mut sac = Sac::new(3, 2, SacConfig { warmup_steps: 400, ..small() }, 0).unwrap();
    let mut all = Vec::new();
    for _ in 0..400 {
        let a = sac.explore(&[0.0; 3]);
        all.extend_from_slice(&a);
        assert_eq!(sac.observe(&[0.0; 3], &a, 0.0, &[0.0; 3], false).unwrap(), []);
    }
    assert_eq!(sac.updates(), 0);
    let mean = all.iter().sum::<f32>() / all.len() as f32;
    let var = all.iter().map(|x| (x - mean) * (x - mean)).sum::<f32>() / all.len() as f32;
    assert!(all.iter().all(|x| (-1.0..=1.0).contains(x)));
    assert!(mean.abs() < 0.06 && (var - 1.0 / 3.0).abs() < 0.04, "U(-1, 1): mean {mean}, variance {var}");
}

#[test]
fn update_schedule_follows_the_ratio() {
    // SB3: the first update once more than `learning_starts` transitions are stored
    let mut sac = Sac::new(3, 1, small(), 0).unwrap();
    assert_eq!(feed(&mut sac, 10), 0);
    assert_eq!(feed(&mut sac, 1), 1);
    assert_eq!((sac.steps(), sac.updates()), (11, 1));
    // 0.4 per step: 2 updates every 5 steps, exactly
    let mut sac = Sac::new(3, 1, SacConfig { updates_per_step: 0.4, ..small() }, 0).unwrap();
    feed(&mut sac, 10);
    for k in 1..=4 {
        feed(&mut sac, 5);
        assert_eq!(sac.updates(), 2 * k);
    }
    let mut sac = Sac::new(3, 1, SacConfig { updates_per_step: 3.0, ..small() }, 0).unwrap();
    feed(&mut sac, 12);
    assert_eq!(sac.updates(), 6);
    let mut sac = Sac::new(3, 1, SacConfig { updates_per_step: 0.0, ..small() }, 0).unwrap();
    feed(&mut sac, 30);
    assert_eq!(sac.updates(), 0);
}

#[test]
fn actions_stay_in_the_box() {
    let mut sac = Sac::new(3, 2, small(), 1).unwrap();
    feed(&mut sac, 60);
    for obs in [[0.0f32; 3], [1e4, -1e4, 1e4], [-3e7, 5.0, 1e-30]] {
        for _ in 0..20 {
            let a = sac.explore(&obs);
            assert!(a.iter().all(|v| v.is_finite() && (-1.0..=1.0).contains(v)), "{a:?}");
        }
        let d = sac.act_deterministic(&obs);
        assert!(d.iter().all(|v| v.is_finite() && (-1.0..=1.0).contains(v)), "{d:?}");
    }
}

/// `(atanh(sample) - atanh(tanh(mu))) / std` over many samples of one observation: a
/// standard normal when the log std is the clamp bound `bound`.
fn standardized_noise(cfg: SacConfig, bound: f64) -> (f64, f64) {
    let mut sac = Sac::new(3, 1, SacConfig { warmup_steps: 0, updates_per_step: 0.0, ..cfg }, 5).unwrap();
    let obs = [0.3f32, -0.4, 0.2];
    let mu = (sac.act_deterministic(&obs)[0] as f64).atanh();
    let z: Vec<f64> = (0..4000).map(|_| ((sac.explore(&obs)[0] as f64).atanh() - mu) / bound.exp()).collect();
    let mean = z.iter().sum::<f64>() / z.len() as f64;
    let sd = (z.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / z.len() as f64).sqrt();
    (mean, sd)
}

#[test]
fn log_std_is_clamped() {
    // a freshly initialised actor's raw log std is within about +-1 of zero: a bound of
    // -3 from below or from above (min = max) and an upper bound of -2 are both binding
    let cases = [(-3.0, -3.0, -3.0), (-20.0, -2.0, -2.0), (-2.5, -2.5, -2.5)];
    for (lo, hi, bound) in cases {
        let (mean, sd) = standardized_noise(SacConfig { log_std_min: lo, log_std_max: hi, ..small() }, bound);
        assert!(mean.abs() < 0.08 && (sd - 1.0).abs() < 0.06, "clamp [{lo}, {hi}]: noise mean {mean}, sd {sd}");
    }
    // and a lower bound of 0.7 lifts it (std 2): |u| > 1.47, i.e. |a| > 0.9, for about
    // 46 % of the samples (with the raw std of about 1 it would be about 14 %)
    let cfg = SacConfig { log_std_min: 0.7, log_std_max: 2.0, warmup_steps: 0, updates_per_step: 0.0, ..small() };
    let mut sac = Sac::new(3, 1, cfg, 5).unwrap();
    let wide = (0..4000).filter(|_| sac.explore(&[0.3, -0.4, 0.2])[0].abs() > 0.9).count() as f64 / 4000.0;
    assert!((0.36..0.56).contains(&wide), "lifted std: {wide} of the samples beyond 0.9");
}

#[test]
fn deterministic_policy_leaves_the_generator_alone() {
    let mut a = Sac::new(3, 1, small(), 2).unwrap();
    let mut b = Sac::new(3, 1, small(), 2).unwrap();
    feed(&mut a, 20);
    feed(&mut b, 20);
    for i in 0..50 {
        let obs = [i as f32 * 0.01, 0.0, 1.0];
        let d1 = b.act_deterministic(&obs);
        let d2 = b.act_deterministic(&obs);
        assert_eq!(d1, d2);
        assert_eq!(a.explore(&obs), b.explore(&obs));
    }
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let mut sac = Sac::new(3, 2, small(), 0).unwrap();
    let bad = |r: Result<Vec<agent::UpdateStats>, AgentError>| matches!(r, Err(AgentError::Input(_)));
    assert!(bad(sac.observe(&[0.0; 2], &[0.0; 2], 0.0, &[0.0; 3], false)));
    assert!(bad(sac.observe(&[0.0; 3], &[0.0; 3], 0.0, &[0.0; 3], false)));
    assert!(bad(sac.observe(&[0.0; 3], &[0.0; 2], 0.0, &[0.0; 4], false)));
    assert!(bad(sac.observe(&[f32::NAN, 0.0, 0.0], &[0.0; 2], 0.0, &[0.0; 3], false)));
    assert!(bad(sac.observe(&[0.0; 3], &[0.0; 2], f32::INFINITY, &[0.0; 3], false)));
    assert_eq!(sac.steps(), 0, "rejected transitions are not stored");
    // wrong-length observations are read zero-padded (no error channel there)
    assert_eq!(sac.explore(&[0.0; 10]).len(), 2);
    assert_eq!(sac.act_deterministic(&[]).len(), 2);
    assert!(matches!(Sac::new(0, 1, small(), 0), Err(AgentError::Config(_))));
    assert!(matches!(Sac::new(3, 0, small(), 0), Err(AgentError::Config(_))));
    let cfg = SacConfig { batch_size: 0, ..small() };
    assert!(matches!(Sac::new(3, 1, cfg, 0), Err(AgentError::Config(_))));
}

#[test]
fn threads_do_not_change_the_bits() {
    // batch and widths of 64: the products run on the parallel kernel path
    let cfg = SacConfig { hidden: vec![64, 64], batch_size: 64, ..small() };
    let mut a = Sac::new(3, 1, cfg.clone(), 4).unwrap();
    let mut b = Sac::new(3, 1, cfg, 4).unwrap();
    b.set_threads(2).unwrap();
    for i in 0..40 {
        let obs = [i as f32 * 0.05, 0.1, -0.1];
        let (xa, xb) = (a.explore(&obs), b.explore(&obs));
        assert_eq!(xa, xb);
        let (sa, sb) =
            (a.observe(&obs, &xa, -0.5, &obs, false).unwrap(), b.observe(&obs, &xb, -0.5, &obs, false).unwrap());
        assert_eq!(sa, sb);
    }
}
