//! One SAC gradient step (actor + twin critics + alpha + Polyak) at SB3's default size:
//! [256, 256] MLPs, batch 256, for Pendulum's shapes (obs 3, act 1) and the robot's
//! (obs 56, act 7); single-threaded, and with the opt-in 2 threads for Pendulum's shapes. stable-baselines3 on PyTorch CPU reaches 63 training
//! steps/s with 1 thread on Pendulum (ANCHORS.md), i.e. ~16 ms per step including the env.
//!
//! After the criterion groups, `bench_training` (env step + update, after warm-up) is timed
//! on Pendulum and on lift-place and printed, unless `SAC_BENCH_TRAINING=0`.

use agent::{Sac, SacConfig, bench_training};
use criterion::{Criterion, Throughput};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn uniform(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| (rng.next_u32() >> 8) as f32 / (1u32 << 23) as f32 - 1.0).collect()
}

/// An agent whose buffer holds 1,000 random transitions; every further `observe` runs
/// exactly one update.
fn filled_agent(obs: usize, act: usize) -> (Sac, ChaCha8Rng) {
    let cfg = SacConfig { warmup_steps: 1000, ..SacConfig::default() };
    let mut sac = Sac::new(obs, act, cfg, 7).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for _ in 0..1000 {
        let (s, a, s2) = (uniform(&mut rng, obs), uniform(&mut rng, act), uniform(&mut rng, obs));
        sac.observe(&s, &a, -1.0, &s2, false).unwrap();
    }
    (sac, rng)
}

fn update(c: &mut Criterion) {
    let mut g = c.benchmark_group("sac_update");
    g.throughput(Throughput::Elements(1));
    g.sample_size(30);
    for (obs, act, threads) in [(3, 1, 1), (56, 7, 1), (3, 1, 2)] {
        let (mut sac, mut rng) = filled_agent(obs, act);
        sac.set_threads(threads).unwrap();
        let (s, a, s2) = (uniform(&mut rng, obs), uniform(&mut rng, act), uniform(&mut rng, obs));
        let name = if threads == 1 { String::new() } else { format!("_threads{threads}") };
        g.bench_function(format!("h256x256_b256_obs{obs}_act{act}{name}"), |b| {
            b.iter(|| sac.observe(&s, &a, -1.0, &s2, false).unwrap().pop().unwrap())
        });
    }
    g.finish();
    // the per-step policy forward (one row) of exploration
    let mut g = c.benchmark_group("sac_explore");
    g.sample_size(30);
    for (obs, act) in [(3, 1), (56, 7)] {
        let (mut sac, mut rng) = filled_agent(obs, act);
        let s = uniform(&mut rng, obs);
        g.bench_function(format!("h256x256_obs{obs}_act{act}"), |b| b.iter(|| sac.explore(&s)));
    }
    g.finish();
}

/// What a rollout checkpoint costs (`agent::resume`): saving an agent whose replay buffer
/// holds the transitions of a quick run (16k) and of a paper run at its end (250k), robot
/// shapes, [256, 256]. A rollout pays this once per checkpoint interval (60 s by default).
fn checkpoint(c: &mut Criterion) {
    let mut g = c.benchmark_group("sac_checkpoint_save");
    g.sample_size(10);
    let dir = tempfile::tempdir().unwrap();
    for n in [16_000usize, 250_000] {
        let cfg = SacConfig { warmup_steps: n + 1, ..SacConfig::default() };
        let mut sac = Sac::new(56, 7, cfg, 7).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for _ in 0..n {
            let (s, a, s2) = (uniform(&mut rng, 56), uniform(&mut rng, 7), uniform(&mut rng, 56));
            sac.observe(&s, &a, 0.0, &s2, false).unwrap();
        }
        let path = dir.path().join(format!("agent-{n}.safetensors"));
        g.throughput(Throughput::Elements(n as u64));
        g.bench_function(format!("buffer{n}_obs56_act7"), |b| b.iter(|| sac.save(&path).unwrap()));
        println!("checkpoint of {n} transitions: {:.1} MB", std::fs::metadata(&path).unwrap().len() as f64 / 1e6);
    }
    g.finish();
}

fn training_report() {
    if std::env::var("SAC_BENCH_TRAINING").as_deref() == Ok("0") {
        return;
    }
    let cfg = SacConfig::default();
    for (env, steps) in [("pendulum", 2000), ("lift-place", 1000)] {
        match bench_training(env, &cfg, steps, 0) {
            Ok(b) => println!(
                "bench_training {}: hidden {:?} batch {}: {} steps in {:.2} s = {:.1} steps/s",
                b.env, b.hidden, b.batch_size, b.steps, b.seconds, b.steps_per_s
            ),
            Err(e) => println!("bench_training {env}: {e}"),
        }
    }
}

fn main() {
    let mut c = Criterion::default().configure_from_args();
    update(&mut c);
    checkpoint(&mut c);
    c.final_summary();
    training_report();
}
