//! How far uniform random actions get through the lift-and-place chain: what SAC's first
//! episodes see before it has any reward to follow. A sparse learner needs at least some
//! of its early episodes to reach the success state; this counts, per episode, whether the
//! hand came within 3 cm of the cube, grasped it, lifted it above the obstacles, held it
//! over the goal area, and succeeded; and whether the cube was knocked off the table (the
//! scene has no floor) and the largest observation value seen.
//!
//! `cargo run -p robot --example explore -- [layout.toml|name] [episodes] [horizon] [position|pose]`
use rand::{RngExt, SeedableRng};
use robot::{Env, EnvConfig, Layout, Stage, Task};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let arg = |i: usize, default: &str| args.get(i).cloned().unwrap_or_else(|| default.to_string());
    let layout_arg = arg(0, "lift-place");
    let layout = match Layout::built_in(&layout_arg) {
        Some(l) => l,
        None => Layout::from_toml_path(std::path::Path::new(&layout_arg))?,
    };
    let episodes: u64 = arg(1, "200").parse()?;
    let horizon: usize = arg(2, "200").parse()?;
    let pose = arg(3, "position") == "pose";
    let top = layout.obstacle_top();
    let cfg = EnvConfig { task: Task::LiftPlace, horizon, layout: layout.clone(), ..EnvConfig::default() };
    let mut env = Env::new(cfg)?;
    env.reset(0);
    let start = env.robot_pose().frames.tcp.translation.vector;
    println!("grip site at the start: ({:.3}, {:.3}, {:.3})", start.x, start.y, start.z);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let (mut near, mut grasped, mut lifted, mut over_goal, mut success, mut collisions) = (0, 0, 0, 0, 0, 0u64);
    let (mut off_table, mut largest_obs) = (0u64, 0f32);
    for ep in 0..episodes {
        env.reset(ep);
        let (mut n, mut g, mut l, mut o, mut s, mut f) = (false, false, false, false, false, false);
        for _ in 0..horizon {
            let mut a = [0f32; 7];
            for v in a.iter_mut() {
                *v = rng.random_range(-1.0..=1.0);
            }
            if !pose {
                a[3] = 0.0;
                a[4] = 0.0;
                a[5] = 0.0;
            }
            let step = env.step(&a);
            let cube = env.cube_pose().translation.vector;
            let tcp = env.robot_pose().frames.tcp.translation.vector;
            n |= (cube - tcp).norm() < 0.03;
            g |= step.grasped;
            l |= step.stage == Stage::Lifted;
            let goal = &layout.goal;
            o |= (cube.x - goal.center[0]).abs() < goal.half_extent[0]
                && (cube.y - goal.center[1]).abs() < goal.half_extent[1];
            s |= step.success;
            f |= cube.z < layout.table.top_z - 0.05;
            largest_obs = step.obs.iter().fold(largest_obs, |m, v| m.max(v.abs()));
            collisions += step.collisions as u64;
            if step.done {
                break;
            }
        }
        near += n as u64;
        grasped += g as u64;
        lifted += l as u64;
        over_goal += o as u64;
        success += s as u64;
        off_table += f as u64;
    }
    let pct = |k: u64| 100.0 * k as f64 / episodes as f64;
    println!(
        "{layout_arg}: {episodes} episodes of {horizon} steps, {} control; obstacles' top {top:.3} m",
        if pose { "pose" } else { "position" }
    );
    println!(
        "hand within 3 cm of the cube {:.1} %, grasped {:.1} %, lifted over the obstacles {:.1} %, cube over the goal area {:.1} %, success {:.1} %; {:.1} collisions per episode",
        pct(near),
        pct(grasped),
        pct(lifted),
        pct(over_goal),
        pct(success),
        collisions as f64 / episodes as f64
    );
    println!("cube below the table top in {:.1} % of episodes; largest |observation| {largest_obs:.2}", pct(off_table));
    Ok(())
}
