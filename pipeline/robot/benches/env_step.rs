//! Control steps per second with random actions (robosuite Lift on MuJoCo here: 137 env
//! steps/s). Each iteration is one control step: 25 physics substeps at 500 Hz plus the
//! controller, contact bookkeeping and the observation; episodes reset at the horizon.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use robot::{ArmKind, Env, EnvConfig, Task, policy};

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("env_step");
    g.throughput(Throughput::Elements(1));
    for (task, arm) in
        [Task::LiftPlace, Task::Reach].into_iter().flat_map(|t| [(t, ArmKind::Kinematic), (t, ArmKind::Dynamic)])
    {
        let mut env = Env::new(EnvConfig { arm, ..EnvConfig::for_task(task) }).unwrap();
        let mut pi = policy::random(1);
        let mut obs = env.reset(0);
        let mut episode = 0;
        g.bench_function(format!("random/{task}/{arm}"), |b| {
            b.iter(|| {
                let s = env.step(&pi(&obs));
                obs = if s.done || s.truncated {
                    episode += 1;
                    env.reset(episode)
                } else {
                    s.obs
                };
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
