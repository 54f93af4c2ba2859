//! Pendulum-v1 as gymnasium defines it, and the slow learning check (`--ignored`): SAC with
//! stable-baselines3's default hyperparameters must bring the mean evaluation return above
//! -250 within 15,000 steps (SB3 reaches about -150 to -200 there).

use agent::{Pendulum, SacConfig, train_pendulum};
use std::f64::consts::PI;

#[test]
fn reset_draws_the_gymnasium_ranges() {
    let mut env = Pendulum::new();
    let (mut lo, mut hi) = (f32::MAX, f32::MIN);
    for seed in 0..500 {
        let o = env.reset(seed);
        assert!(((o[0] * o[0] + o[1] * o[1]) - 1.0).abs() < 1e-5);
        assert!((-1.0..=1.0).contains(&o[2]));
        lo = lo.min(o[2]);
        hi = hi.max(o[2]);
    }
    assert!(lo < -0.95 && hi > 0.95);
    assert_eq!(env.reset(7), Pendulum::new().reset(7), "the seed alone decides the start");
}

#[test]
fn step_follows_the_equations() {
    let mut env = Pendulum::new();
    let o = env.reset(3);
    let (th, thdot) = ((o[1] as f64).atan2(o[0] as f64), o[2] as f64);
    let (obs, r, truncated) = env.step(0.25);
    let u = 0.5; // 0.25 of the max torque 2
    let norm = ((th + PI).rem_euclid(2.0 * PI)) - PI;
    let cost = norm * norm + 0.1 * thdot * thdot + 0.001 * u * u;
    let new_thdot = (thdot + (3.0 * 10.0 / 2.0 * th.sin() + 3.0 * u) * 0.05).clamp(-8.0, 8.0);
    let new_th = th + new_thdot * 0.05;
    assert!((r as f64 + cost).abs() < 1e-5, "reward {r} vs {}", -cost);
    assert!((obs[0] as f64 - new_th.cos()).abs() < 1e-5 && (obs[1] as f64 - new_th.sin()).abs() < 1e-5);
    assert!((obs[2] as f64 - new_thdot).abs() < 1e-5);
    assert!(!truncated);
    // the torque is clipped: an action of 5 acts as 1 (torque 2); NaN as 0
    let mut a = Pendulum::new();
    let mut b = Pendulum::new();
    a.reset(1);
    b.reset(1);
    assert_eq!(a.step(5.0), b.step(1.0));
    let (_, r_nan, _) = a.step(f32::NAN);
    assert!(r_nan.is_finite());
}

#[test]
fn episodes_truncate_at_200_steps() {
    let mut env = Pendulum::new();
    env.reset(0);
    for t in 1..=200 {
        let (o, r, truncated) = env.step(1.0);
        assert_eq!(truncated, t == 200);
        assert!(r <= 0.0 && r as f64 >= -(PI * PI + 0.1 * 64.0 + 0.001 * 4.0) - 1e-4);
        assert!(o[2].abs() <= 8.0);
    }
}

#[test]
fn training_rejects_a_zero_evaluation_period() {
    assert!(train_pendulum(&SacConfig::default(), 0, 10, 0, 1).is_err());
}

#[test]
#[ignore = "slow: ~15,000 SAC steps for each of 3 seeds"]
fn sac_learns_pendulum_with_sb3_defaults() {
    let cfg = SacConfig::default();
    let start = std::time::Instant::now();
    let mut finals = Vec::new();
    for seed in 0..3 {
        let t = std::time::Instant::now();
        let curve = train_pendulum(&cfg, seed, 15_000, 1_000, 10).unwrap();
        let row: Vec<String> = curve.iter().map(|(s, r)| format!("{}k:{r:.0}", s / 1000)).collect();
        println!("seed {seed} ({:.0} s): {}", t.elapsed().as_secs_f64(), row.join(" "));
        let best = curve.iter().map(|r| r.1).fold(f64::MIN, f64::max);
        assert!(best > -250.0, "seed {seed} never above -250: {curve:?}");
        finals.push(curve.last().unwrap().1);
    }
    let mean = finals.iter().sum::<f64>() / 3.0;
    println!("final mean eval return {mean:.1}; wall time {:.0} s", start.elapsed().as_secs_f64());
    assert!(mean > -250.0, "mean final return {mean}");
}
