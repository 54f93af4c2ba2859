//! `make-paper bench ...`: throughput figures on this machine, for the notes and for comparing
//! against the tools users would otherwise pick (robosuite, DVC).

use std::io::Write;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Subcommand;
use serde::Serialize;

use crate::exit;

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Control steps per second of the robot environment with random actions, on one thread
    /// (robosuite's Lift with OSC_POSE: 137 steps/s here).
    Env {
        /// `lift-place` (the paper's task) or `reach`.
        #[arg(long, default_value = "lift-place", value_parser = crate::choices::TASKS)]
        task: String,
        /// `kinematic` or `dynamic` (a rapier multibody with joint motors).
        #[arg(long, default_value = "kinematic", value_parser = crate::choices::ARMS)]
        arm: String,
        /// Control steps to time.
        #[arg(long, default_value_t = 20_000)]
        steps: usize,
        /// Seed of the resets and of the random actions.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Print the result as JSON.
        #[arg(long)]
        json: bool,
    },
    /// SAC training steps per second (one environment step + its updates each), on one
    /// thread after warm-up (stable-baselines3 on Pendulum, [256, 256], batch 256: 75 steps/s
    /// with 2 threads, 63 with 1).
    Sac {
        /// `pendulum` (gymnasium's Pendulum-v1) or `lift-place` (the robot task).
        #[arg(long, default_value = "pendulum", value_parser = ["pendulum", "lift-place"])]
        env: String,
        /// Training steps to time (after the untimed warm-up).
        #[arg(long, default_value_t = 2_000)]
        steps: usize,
        /// Hidden layer sizes, comma separated.
        #[arg(long, default_value = "256,256", value_delimiter = ',')]
        hidden: Vec<usize>,
        /// Transitions per SAC update.
        #[arg(long, default_value_t = 256)]
        batch_size: usize,
        /// Gradient updates per environment step.
        #[arg(long, default_value_t = 1.0)]
        updates_per_step: f64,
        /// Seed of the agent and the environment.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Print the result as JSON.
        #[arg(long)]
        json: bool,
    },
    /// EEGNet-8,2 training and inference speed on random epochs of the decoder's shape:
    /// one training epoch (forward, backward, Adam, max-norm, batch-norm statistics, in
    /// shuffled batches) over `--epochs` epochs of 27 x 128, then inference over the same
    /// epochs. braindecode's EEGNet on PyTorch CPU: 5.2 s per epoch of 5,500 with 1 thread,
    /// 4.1 s with 2 (the side by side on a real fold: decoder/benches/peers/braindecode_eegnet.py).
    Eegnet {
        /// EEG epochs in the training set (a LOSO fold of the quick profile: ~5,500).
        #[arg(long, default_value_t = 5_500)]
        epochs: usize,
        /// EEG epochs per optimiser step.
        #[arg(long, default_value_t = 64)]
        batch_size: usize,
        /// Worker threads of the kernels.
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// Print the result as JSON.
        #[arg(long)]
        json: bool,
    },
    /// blake3 throughput of the store's file hashing (mmap + rayon) on a scratch file.
    Hash {
        /// Size of the scratch file in MiB.
        #[arg(long, default_value_t = 1024)]
        size_mib: usize,
        /// Print the result as JSON.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Serialize)]
struct EnvBench {
    task: String,
    arm: String,
    steps: usize,
    episodes: usize,
    seconds: f64,
    steps_per_s: f64,
}

#[derive(Serialize)]
struct HashBench {
    bytes: u64,
    seconds: f64,
    gb_per_s: f64,
}

pub fn run(command: BenchCommand) -> Result<u8> {
    match command {
        BenchCommand::Env { task, arm, steps, seed, json } => {
            let task: robot::Task = task.parse().map_err(|e| anyhow::anyhow!("--task {task}: {e}"))?;
            let arm: robot::ArmKind = arm.parse().map_err(|e| anyhow::anyhow!("--arm {arm}: {e}"))?;
            let mut env = robot::Env::new(robot::EnvConfig { arm, ..robot::EnvConfig::for_task(task) })?;
            let mut policy = robot::policy::random(seed);
            let mut obs = env.reset(seed);
            let mut episodes = 1;
            let clock = Instant::now();
            for _ in 0..steps {
                let step = env.step(&policy(&obs));
                obs = step.obs;
                if step.done || step.truncated {
                    obs = env.reset(seed.wrapping_add(episodes as u64));
                    episodes += 1;
                }
            }
            let seconds = clock.elapsed().as_secs_f64();
            let result = EnvBench {
                task: task.to_string(),
                arm: arm.to_string(),
                steps,
                episodes,
                seconds,
                steps_per_s: steps as f64 / seconds,
            };
            if json {
                outln!("{}", serde_json::to_string_pretty(&result)?);
            } else {
                outln!(
                    "{} ({} arm): {steps} control steps ({episodes} episodes) in {seconds:.2} s: {:.0} steps/s",
                    result.task,
                    result.arm,
                    result.steps_per_s
                );
            }
        }
        BenchCommand::Sac { env, steps, hidden, batch_size, updates_per_step, seed, json } => {
            let cfg = agent::SacConfig { hidden, batch_size, updates_per_step, ..agent::SacConfig::default() };
            cfg.validate()?;
            let result = agent::bench::bench_training(&env, &cfg, steps, seed)?;
            if json {
                outln!("{}", serde_json::to_string_pretty(&result)?);
            } else {
                outln!(
                    "SAC on {} ({:?}, batch {}): {} training steps in {:.2} s: {:.1} steps/s",
                    result.env,
                    result.hidden,
                    result.batch_size,
                    result.steps,
                    result.seconds,
                    result.steps_per_s
                );
            }
        }
        BenchCommand::Eegnet { epochs, batch_size, threads, json } => {
            // The benchmark's parameters are this command's options: name them as such.
            let result = decoder::bench::bench_eegnet(epochs, batch_size, threads).map_err(|e| match e {
                decoder::DecoderError::Param { name, message } => {
                    anyhow::anyhow!("--{} {message}", name.replace('_', "-"))
                }
                e => e.into(),
            })?;
            if json {
                outln!("{}", serde_json::to_string_pretty(&result)?);
            } else {
                outln!(
                    "EEGNet-8,2, {epochs} epochs of 27 x 128, batch {batch_size}, {threads} thread(s): training epoch {:.2} s, inference {:.0} epochs/s",
                    result.train_epoch_s,
                    result.inference_epochs_per_s
                );
            }
        }
        BenchCommand::Hash { size_mib, json } => {
            let dir = tempfile::tempdir().context("creating a scratch directory")?;
            let path = dir.path().join("scratch.bin");
            let mut file = std::fs::File::create(&path).with_context(|| format!("{}", path.display()))?;
            let block: Vec<u8> = (0..1u32 << 20).map(|i| (i.wrapping_mul(2_654_435_761) >> 24) as u8).collect();
            for _ in 0..size_mib {
                file.write_all(&block)?;
            }
            file.sync_all()?;
            engine::hash_file(&path)?; // warm the page cache, as for an artifact just written
            let clock = Instant::now();
            let (_, bytes) = engine::hash_file(&path)?;
            let seconds = clock.elapsed().as_secs_f64();
            let result = HashBench { bytes, seconds, gb_per_s: bytes as f64 / seconds / 1e9 };
            if json {
                outln!("{}", serde_json::to_string_pretty(&result)?);
            } else {
                outln!("blake3 (mmap + rayon) of {bytes} bytes in {seconds:.3} s: {:.2} GB/s", result.gb_per_s);
            }
        }
    }
    Ok(exit::OK)
}
