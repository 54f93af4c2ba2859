//! What `make-paper sim record` does, without the CLI:
//! `cargo run -p robot --example record -- lift-place 20 scripted run.mcap`
//! prints each episode's metrics and then the summary as JSON.

use robot::policy::PolicyKind;
use robot::record::{RecordOptions, record};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let arg = |i: usize, default: &str| args.get(i).cloned().unwrap_or_else(|| default.to_string());
    let task = arg(0, "lift-place").parse()?;
    let episodes = arg(1, "10").parse()?;
    let policy: PolicyKind = arg(2, "scripted").parse()?;
    let out = arg(3, "run.mcap");
    let opts = RecordOptions::new(task, episodes, policy, 0, out);
    let start = std::time::Instant::now();
    let summary = record(&opts, &mut |n| eprint!("\repisode {n}/{episodes}"))?;
    eprintln!();
    for e in &summary.per_episode {
        let m = &e.metrics;
        println!(
            "episode {:>3}  success {:<5}  path efficiency {:.3}  collisions {:>3}  length {:>3}",
            e.episode, m.success, m.path_efficiency, m.collisions, m.length
        );
    }
    let secs = start.elapsed().as_secs_f64();
    eprintln!("{} steps in {secs:.2} s ({:.0} steps/s incl. MCAP)", summary.steps, summary.steps as f64 / secs);
    let mut json = serde_json::to_value(&summary)?;
    json.as_object_mut().map(|o| o.remove("per_episode"));
    println!("{}", serde_json::to_string_pretty(&json)?);
    Ok(())
}
