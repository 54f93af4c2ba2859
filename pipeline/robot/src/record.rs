//! Recording episodes to MCAP: the library behind `make-paper sim record`.
//!
//! Channels (all JSON, zstd chunks, schemas in `schemas/mcap/`): `/tf`
//! (`foxglove.FrameTransforms`, every control step and at each reset), `/scene`
//! (`foxglove.SceneUpdate`, once per episode at its reset), `/step` (`robot.Step`, every
//! control step), `/episode` (`robot.Episode`, at each episode's end). Time runs on the
//! simulation clock: episodes back to back, 50 ms per control step.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use serde::Serialize;
use serde_json::json;

use crate::RobotError;
use crate::env::{Env, EnvConfig, EpisodeMetrics, Step, Task, episode_seed};
use crate::foxglove::{self, FoxgloveChannels};
use crate::layout::Layout;
use crate::policy::{self, PolicyKind};
use crate::scene::ArmKind;

/// JSON Schema of `/step`.
pub const STEP_SCHEMA: &str = include_str!("../../../schemas/mcap/robot.Step.json");
/// JSON Schema of `/episode`.
pub const EPISODE_SCHEMA: &str = include_str!("../../../schemas/mcap/robot.Episode.json");

/// What to record.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    pub task: Task,
    pub episodes: usize,
    pub policy: PolicyKind,
    /// Episode `i` resets with [`episode_seed`]`(seed, i)`; the random policy uses the same.
    pub seed: u64,
    pub out: PathBuf,
    /// Control steps per episode.
    pub horizon: usize,
    /// A layout file replacing the default one.
    pub layout: Option<PathBuf>,
    /// The arm model (kinematic by default).
    pub arm: ArmKind,
}

impl RecordOptions {
    /// Options with the default horizon (500) and layout.
    pub fn new(task: Task, episodes: usize, policy: PolicyKind, seed: u64, out: impl Into<PathBuf>) -> Self {
        RecordOptions {
            task,
            episodes,
            policy,
            seed,
            out: out.into(),
            horizon: 500,
            layout: None,
            arm: ArmKind::Kinematic,
        }
    }
}

/// One recorded episode.
#[derive(Debug, Clone, Serialize)]
pub struct EpisodeRecord {
    pub episode: usize,
    pub seed: u64,
    #[serde(flatten)]
    pub metrics: EpisodeMetrics,
}

/// The result of a recording.
#[derive(Debug, Clone, Serialize)]
pub struct RecordSummary {
    pub task: Task,
    pub policy: PolicyKind,
    pub episodes: usize,
    pub success_rate: f64,
    pub mean_path_efficiency: f64,
    pub mean_collisions: f64,
    pub mean_length: f64,
    pub steps: usize,
    pub messages: u64,
    pub out: PathBuf,
    pub per_episode: Vec<EpisodeRecord>,
}

struct Channels {
    fox: FoxgloveChannels,
    step: u16,
    episode: u16,
}

struct Sink {
    w: mcap::Writer<BufWriter<File>>,
    ch: Channels,
    seq: u32,
}

impl Sink {
    fn write(&mut self, channel: u16, t_ns: u64, msg: &serde_json::Value) -> Result<(), RobotError> {
        self.seq += 1;
        foxglove::write_json(&mut self.w, channel, self.seq, t_ns, msg)
    }
}

fn open(out: &Path) -> Result<Sink, RobotError> {
    let file = File::create(out).map_err(|source| RobotError::Io { path: out.to_path_buf(), source })?;
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .profile("")
        .create(BufWriter::new(file))?;
    let fox = FoxgloveChannels::register(&mut w)?;
    let step = foxglove::add_json_channel(&mut w, "robot.Step", STEP_SCHEMA, "/step")?;
    let episode = foxglove::add_json_channel(&mut w, "robot.Episode", EPISODE_SCHEMA, "/episode")?;
    Ok(Sink { w, ch: Channels { fox, step, episode }, seq: 0 })
}

/// Runs `opts.episodes` episodes with the chosen policy and writes them to `opts.out`;
/// `progress` is called with the number of episodes finished.
pub fn record(opts: &RecordOptions, progress: &mut dyn FnMut(usize)) -> Result<RecordSummary, RobotError> {
    let layout = match &opts.layout {
        Some(p) => Layout::from_toml_path(p)?,
        None => Layout::for_task(opts.task),
    };
    // A recording shows each episode up to its success, so success ends it here.
    let cfg = EnvConfig {
        task: opts.task,
        layout: layout.clone(),
        horizon: opts.horizon,
        arm: opts.arm,
        end_on_success: true,
        ..EnvConfig::default()
    };
    let mut env = Env::new(cfg)?;
    let mut sink = open(&opts.out)?;
    let dt_ns = (env.config().control_dt * 1e9).round() as u64;
    let mut clock = 0u64;
    let mut per_episode = Vec::with_capacity(opts.episodes);
    for i in 0..opts.episodes {
        let seed = episode_seed(opts.seed, i);
        let metrics = run_episode(&mut env, &mut sink, opts, &layout, i, seed, &mut clock, dt_ns)?;
        per_episode.push(EpisodeRecord { episode: i, seed, metrics });
        progress(i + 1);
    }
    let messages = sink.seq as u64;
    sink.w.finish()?;
    Ok(summarize(opts, per_episode, messages))
}

#[allow(clippy::too_many_arguments)]
fn run_episode(
    env: &mut Env,
    sink: &mut Sink,
    opts: &RecordOptions,
    layout: &Layout,
    i: usize,
    seed: u64,
    clock: &mut u64,
    dt_ns: u64,
) -> Result<EpisodeMetrics, RobotError> {
    let mut pi = policy::make(opts.policy, opts.task, layout, seed);
    let mut obs = env.reset(seed);
    let (tf, scene) = (sink.ch.fox.tf, sink.ch.fox.scene);
    sink.write(scene, *clock, &foxglove::scene_update(*clock, layout, env.scene()))?;
    sink.write(tf, *clock, &foxglove::frame_transforms(*clock, &env.robot_pose(), &env.cube_pose()))?;
    loop {
        let action = pi(&obs);
        let s = env.step(&action);
        *clock += dt_ns;
        sink.write(tf, *clock, &foxglove::frame_transforms(*clock, &env.robot_pose(), &env.cube_pose()))?;
        let step_ch = sink.ch.step;
        sink.write(step_ch, *clock, &step_message(i, env, &action, &s))?;
        obs = s.obs;
        if s.done || s.truncated {
            break;
        }
    }
    let m = env.episode_metrics();
    let mut msg = serde_json::to_value(&m)?;
    msg["episode"] = json!(i);
    msg["seed"] = json!(seed);
    msg["task"] = json!(opts.task);
    msg["policy"] = json!(opts.policy);
    let ep_ch = sink.ch.episode;
    sink.write(ep_ch, *clock, &msg)?;
    Ok(m)
}

fn step_message(i: usize, env: &Env, action: &[f32; 7], s: &Step) -> serde_json::Value {
    let eef = env.robot_pose().frames.tcp.translation.vector;
    let cube = env.cube_pose().translation.vector;
    json!({
        "episode": i, "t": env.elapsed(), "action": action, "reward": s.reward,
        "done": s.done, "truncated": s.truncated, "success": s.success,
        "collision_onset": s.collision_onset, "collisions": s.collisions, "erroneous": s.erroneous,
        "path_delta": s.path_delta, "grasped": s.grasped,
        "eef_pos": [eef.x, eef.y, eef.z], "cube_pos": [cube.x, cube.y, cube.z],
    })
}

fn summarize(opts: &RecordOptions, per_episode: Vec<EpisodeRecord>, messages: u64) -> RecordSummary {
    let n = per_episode.len().max(1) as f64;
    let mean = |f: &dyn Fn(&EpisodeMetrics) -> f64| per_episode.iter().map(|e| f(&e.metrics)).sum::<f64>() / n;
    RecordSummary {
        task: opts.task,
        policy: opts.policy,
        episodes: per_episode.len(),
        success_rate: mean(&|m| m.success as u8 as f64),
        mean_path_efficiency: mean(&|m| m.path_efficiency),
        mean_collisions: mean(&|m| m.collisions as f64),
        mean_length: mean(&|m| m.length as f64),
        steps: per_episode.iter().map(|e| e.metrics.length).sum(),
        messages,
        out: opts.out.clone(),
        per_episode,
    }
}
