//! Steps/s with random actions and the scripted success rate for one environment config,
//! given as JSON overrides of `EnvConfig` (how the dynamic arm's solver settings were chosen):
//! `cargo run -p robot --release --example arm_sweep -- '{"arm": "dynamic", "dynamics": {"solver_iterations": 2}}' [steps] [episodes]`

use std::time::Instant;

/// CPU time of this process (ns), from /proc/self/schedstat: robust to a loaded machine.
fn cpu_ns() -> u64 {
    std::fs::read_to_string("/proc/self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|v| v.parse().ok()))
        .unwrap_or(0)
}

use robot::{Env, EnvConfig, Task, policy};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let overrides = args.first().cloned().unwrap_or_else(|| "{}".to_string());
    let steps: usize = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(5_000);
    let episodes: u64 = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(20);
    for task in [Task::LiftPlace, Task::Reach] {
        let mut cfg: EnvConfig = serde_json::from_str(&overrides)?;
        cfg.task = task;
        let mut env = Env::new(cfg.clone())?;
        let mut pi = policy::random(0);
        let mut obs = env.reset(0);
        let mut n = 1;
        let clock = Instant::now();
        let cpu = cpu_ns();
        for _ in 0..steps {
            let s = env.step(&pi(&obs));
            obs = if s.done || s.truncated {
                n += 1;
                env.reset(n)
            } else {
                s.obs
            };
        }
        let rate = steps as f64 / clock.elapsed().as_secs_f64();
        let cpu_rate = steps as f64 / ((cpu_ns() - cpu) as f64 * 1e-9);
        let (mut wins, mut len, mut coll) = (0, 0, 0);
        for seed in 0..episodes {
            let mut o = env.reset(1000 + seed);
            let mut pi = policy::scripted(task, &cfg.layout);
            loop {
                let s = env.step(&pi(&o));
                o = s.obs;
                if s.done || s.truncated {
                    break;
                }
            }
            let m = env.episode_metrics();
            wins += m.success as usize;
            len += m.length;
            coll += m.collisions;
        }
        println!(
            "{task:<10} {:>7.0} steps/s random ({cpu_rate:.0} per CPU second) | scripted {wins}/{episodes} mean length {:.1} collisions {coll}",
            rate,
            len as f64 / episodes as f64
        );
    }
    Ok(())
}
