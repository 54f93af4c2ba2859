//! `make-paper sim ...`: the manipulation environment outside the pipeline.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Subcommand;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::{exit, render};

#[derive(Subcommand)]
pub enum SimCommand {
    /// Run episodes of the task with a built-in policy, record them to MCAP
    /// (Foxglove-compatible: open the file in Foxglove to watch them) and print their metrics.
    Record {
        /// `lift-place` (the paper's task) or `reach`.
        #[arg(long, default_value = "lift-place", value_parser = crate::choices::TASKS)]
        task: String,
        /// How many episodes (at least 1).
        #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..))]
        episodes: u32,
        /// `scripted` (solves the task over the obstacles), `straight` (heads for the target
        /// through them: what the obstacles are there to defeat) or `random`.
        #[arg(long, default_value = "scripted", value_parser = crate::choices::POLICIES)]
        policy: String,
        /// Seed of the episodes' starts (episode i resets with a seed drawn from it) and of
        /// the random policy.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Control steps (at 20 Hz) per episode.
        #[arg(long, default_value_t = 500)]
        horizon: usize,
        /// A layout TOML replacing datasets/robot/layout.toml.
        #[arg(long)]
        layout: Option<PathBuf>,
        /// `kinematic` (links posed from forward kinematics) or `dynamic` (a rapier multibody
        /// with joint motors).
        #[arg(long, default_value = "kinematic", value_parser = crate::choices::ARMS)]
        arm: String,
        /// The MCAP file to write.
        #[arg(long, default_value = "run.mcap")]
        out: PathBuf,
        /// Print the summary as JSON (success_rate, means, per_episode).
        #[arg(long)]
        json: bool,
    },
}

pub fn run(command: SimCommand, quiet: bool) -> Result<u8> {
    let SimCommand::Record { task, episodes, policy, seed, horizon, layout, arm, out, json } = command;
    let task: robot::Task = task.parse().map_err(|e| anyhow::anyhow!("--task {task}: {e}"))?;
    let policy: robot::policy::PolicyKind = policy.parse().map_err(|e| anyhow::anyhow!("--policy {policy}: {e}"))?;
    let episodes = episodes as usize;
    let mut opts = robot::record::RecordOptions::new(task, episodes, policy, seed, &out);
    opts.horizon = horizon;
    opts.layout = layout;
    opts.arm = arm.parse().map_err(|e| anyhow::anyhow!("--arm {arm}: {e}"))?;
    let bar = ProgressBar::with_draw_target(
        Some(episodes as u64),
        if quiet || json { ProgressDrawTarget::hidden() } else { ProgressDrawTarget::stderr() },
    );
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} episodes")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let summary = robot::record::record(&opts, &mut |done| bar.set_position(done as u64))
        .with_context(|| format!("recording to {}", out.display()))?;
    bar.finish_and_clear();
    if json {
        outln!("{}", serde_json::to_string_pretty(&summary)?);
        return Ok(exit::OK);
    }
    let rows: Vec<Vec<String>> = summary
        .per_episode
        .iter()
        .map(|e| {
            vec![
                e.episode.to_string(),
                if e.metrics.success { "yes" } else { "no" }.to_string(),
                format!("{:.3}", e.metrics.path_efficiency),
                e.metrics.collisions.to_string(),
                e.metrics.length.to_string(),
            ]
        })
        .collect();
    out!("{}", render::table(&["EPISODE", "SUCCESS", "PATH EFF.", "COLLISIONS", "LENGTH"], &rows));
    outln!(
        "\n{task} with the {policy:?} policy: success rate {:.2}, path efficiency {:.3}, collisions {:.2}, length {:.1}\nrecorded {} steps ({} messages) to {}",
        summary.success_rate,
        summary.mean_path_efficiency,
        summary.mean_collisions,
        summary.mean_length,
        summary.steps,
        summary.messages,
        out.display()
    );
    Ok(exit::OK)
}
