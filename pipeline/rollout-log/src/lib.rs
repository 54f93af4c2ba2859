//! The `/rl/*` messages of a rollout's MCAP log, in one place: their topics, their JSON
//! Schemas (`schemas/mcap/rl.*.json`, embedded) and the serde types that the agent writes
//! and the report reads. Both sides using these types is what keeps writer and reader in
//! step; the schemas are what other tools (Foxglove, Python) read the same messages by.
//!
//! Every type refuses fields it does not know, so a reader built against another version of
//! the log fails with the field's name instead of dropping it.

use serde::{Deserialize, Serialize};

mod writer;
pub use writer::{LogWriter, WriteError};

pub const RUN_TOPIC: &str = "/rl/run";
pub const STEP_TOPIC: &str = "/rl/step";
pub const EPISODE_TOPIC: &str = "/rl/episode";
pub const EVAL_TOPIC: &str = "/rl/eval";
pub const TRAIN_TOPIC: &str = "/rl/train";
/// Foxglove frames of the rendered evaluation episodes (`foxglove.FrameTransforms`).
pub const EVAL_TF_TOPIC: &str = "/eval/tf";
/// The scene of the rendered evaluation episodes (`foxglove.SceneUpdate`).
pub const EVAL_SCENE_TOPIC: &str = "/eval/scene";

pub const RUN_SCHEMA: &str = include_str!("../../../schemas/mcap/rl.Run.json");
pub const STEP_SCHEMA: &str = include_str!("../../../schemas/mcap/rl.Step.json");
pub const EPISODE_SCHEMA: &str = include_str!("../../../schemas/mcap/rl.Episode.json");
pub const EVAL_SCHEMA: &str = include_str!("../../../schemas/mcap/rl.Evaluation.json");
pub const TRAIN_SCHEMA: &str = include_str!("../../../schemas/mcap/rl.Train.json");

/// `(schema name, topic, schema)` of the `/rl/*` channels, in the order a log registers them.
pub const RL_CHANNELS: [(&str, &str, &str); 5] = [
    ("rl.Run", RUN_TOPIC, RUN_SCHEMA),
    ("rl.Step", STEP_TOPIC, STEP_SCHEMA),
    ("rl.Episode", EPISODE_TOPIC, EPISODE_SCHEMA),
    ("rl.Evaluation", EVAL_TOPIC, EVAL_SCHEMA),
    ("rl.Train", TRAIN_TOPIC, TRAIN_SCHEMA),
];

/// Reward condition of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Condition {
    /// The environment's sparse reward alone.
    Sparse,
    /// Sparse reward plus `alpha * (0.5 - p_t)` from a decoder's feedback bank.
    Rlihf,
}

impl Condition {
    /// The string of the JSON field and of the metrics tables' `condition` column.
    pub fn as_str(self) -> &'static str {
        match self {
            Condition::Sparse => "sparse",
            Condition::Rlihf => "rlihf",
        }
    }

    pub fn parse(s: &str) -> Option<Condition> {
        match s {
            "sparse" => Some(Condition::Sparse),
            "rlihf" => Some(Condition::Rlihf),
            _ => None,
        }
    }
}

/// `/rl/run` (schema `rl.Run`): who the run is; the log's first message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunMessage {
    pub condition: Condition,
    /// 0 for the sparse condition.
    pub alpha: f64,
    /// The held-out subject whose decoder gives the feedback (RLIHF only).
    pub subject: Option<String>,
    pub seed: u64,
    pub task: String,
    pub total_steps: u64,
    pub eval_every: u64,
    pub eval_episodes: u64,
    pub horizon: u64,
    pub feedback_interval: u64,
    pub feedback_delay: u64,
}

/// `/rl/step` (schema `rl.Step`): one training step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StepMessage {
    pub timestep: u64,
    pub episode: u64,
    /// The environment's 7-D action (position delta, rotation delta, gripper).
    pub action: [f32; 7],
    pub r_env: f32,
    pub r_hf: f32,
    /// `r_env + r_hf`: what SAC learned from.
    pub reward: f32,
    /// The decoder's probability of error drawn for this step (null without feedback).
    pub p_t: Option<f32>,
    /// The error oracle's verdict.
    pub erroneous: bool,
    /// A collision started at this step.
    pub collision: bool,
}

/// What Table I needs of one episode (an evaluation's episodes are these).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeScore {
    pub success: bool,
    pub path_efficiency: f64,
    pub collisions: u32,
    pub length: u32,
    pub env_return: f64,
}

/// How many steps of a training episode ended at or beyond each stage of the task's chain
/// (held, held above the lift height, in the goal): where in the chain a learner stalls,
/// which its return alone does not say.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageCounts {
    /// Steps that ended with the cube held, lifted or not, or in the goal (0 in reach).
    pub held_steps: u32,
    /// Steps that ended with the cube held above the lift height, or in the goal (0 in reach).
    pub lifted_steps: u32,
    /// Steps that ended in the task's success state.
    pub success_steps: u32,
}

/// `/rl/episode` (schema `rl.Episode`): one finished training episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeMessage {
    pub episode: u32,
    /// The global timestep of the episode's last step.
    pub timestep: u64,
    pub success: bool,
    pub path_efficiency: f64,
    pub collisions: u32,
    pub length: u32,
    /// See [`StageCounts`] (the fields are spelled out: the message refuses unknown fields,
    /// which a flattened struct cannot).
    pub held_steps: u32,
    pub lifted_steps: u32,
    pub success_steps: u32,
    pub env_return: f64,
    pub total_return: f64,
}

impl EpisodeMessage {
    pub fn new(
        episode: u32,
        timestep: u64,
        score: EpisodeScore,
        stages: StageCounts,
        total_return: f64,
    ) -> EpisodeMessage {
        let EpisodeScore { success, path_efficiency, collisions, length, env_return } = score;
        let StageCounts { held_steps, lifted_steps, success_steps } = stages;
        EpisodeMessage {
            episode,
            timestep,
            success,
            path_efficiency,
            collisions,
            length,
            held_steps,
            lifted_steps,
            success_steps,
            env_return,
            total_return,
        }
    }

    /// The episode's stage counts.
    pub fn stages(&self) -> StageCounts {
        StageCounts { held_steps: self.held_steps, lifted_steps: self.lifted_steps, success_steps: self.success_steps }
    }
}

/// `/rl/eval` (schema `rl.Evaluation`): the deterministic policy from the fixed evaluation
/// starts; the one with `final: true` is the run's Table I entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalMessage {
    pub timestep: u64,
    #[serde(rename = "final")]
    pub is_final: bool,
    pub episodes: Vec<EpisodeScore>,
    pub mean_env_return: f64,
    pub success_rate: f64,
}

impl EvalMessage {
    /// The message for these episodes, with their mean return and success rate.
    pub fn new(timestep: u64, is_final: bool, episodes: Vec<EpisodeScore>) -> EvalMessage {
        let n = episodes.len().max(1) as f64;
        let mean_env_return = episodes.iter().map(|e| e.env_return).sum::<f64>() / n;
        let success_rate = episodes.iter().filter(|e| e.success).count() as f64 / n;
        EvalMessage { timestep, is_final, episodes, mean_env_return, success_rate }
    }
}

/// `/rl/train` (schema `rl.Train`): the training scalars of one finished training episode,
/// written right after its `/rl/episode`. The losses, entropy terms and Q are means over the
/// gradient steps taken during the episode, `None` when it took none (the warm-up).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainMessage {
    pub timestep: u64,
    pub episode: u32,
    pub updates: u64,
    pub total_updates: u64,
    pub actor_loss: Option<f64>,
    pub critic_loss: Option<f64>,
    pub entropy_coef: Option<f64>,
    pub entropy: Option<f64>,
    pub mean_q: Option<f64>,
    pub env_return: f64,
    pub feedback_return: f64,
}

impl TrainMessage {
    /// The scalars by TensorBoard tag (SB3's names where it has one), the absent ones left out.
    pub fn scalars(&self) -> Vec<(&'static str, f64)> {
        let optional = [
            ("train/actor_loss", self.actor_loss),
            ("train/critic_loss", self.critic_loss),
            ("train/ent_coef", self.entropy_coef),
            ("train/entropy", self.entropy),
            ("train/mean_q", self.mean_q),
        ];
        let mut out: Vec<(&'static str, f64)> = optional.into_iter().filter_map(|(k, v)| Some((k, v?))).collect();
        out.push(("rollout/ep_env_return", self.env_return));
        out.push(("rollout/ep_feedback_return", self.feedback_return));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn validate(schema: &str, value: &serde_json::Value) -> Result<(), String> {
        let mut schemas = boon::Schemas::new();
        let mut compiler = boon::Compiler::new();
        compiler.add_resource("urn:s", serde_json::from_str::<serde_json::Value>(schema).unwrap()).unwrap();
        let id = compiler.compile("urn:s", &mut schemas).unwrap();
        schemas.validate(value, id).map_err(|e| e.to_string())
    }

    fn score(success: bool) -> EpisodeScore {
        EpisodeScore {
            success,
            path_efficiency: 0.5,
            collisions: 1,
            length: 40,
            env_return: if success { 1.0 } else { -0.1 },
        }
    }

    #[test]
    fn every_type_matches_its_schema_and_round_trips() {
        let run = RunMessage {
            condition: Condition::Rlihf,
            alpha: 0.3,
            subject: Some("s02".into()),
            seed: 1,
            task: "reach".into(),
            total_steps: 100,
            eval_every: 50,
            eval_episodes: 2,
            horizon: 25,
            feedback_interval: 1,
            feedback_delay: 0,
        };
        let step = StepMessage {
            timestep: 3,
            episode: 0,
            action: [0.1; 7],
            r_env: 0.0,
            r_hf: 0.12,
            reward: 0.12,
            p_t: Some(0.1),
            erroneous: false,
            collision: false,
        };
        let stages = StageCounts { held_steps: 12, lifted_steps: 7, success_steps: 3 };
        let episode = EpisodeMessage::new(0, 25, score(true), stages, 2.5);
        let eval = EvalMessage::new(50, false, vec![score(true), score(false)]);
        let train = TrainMessage {
            timestep: 25,
            episode: 0,
            updates: 0,
            total_updates: 0,
            actor_loss: None,
            critic_loss: None,
            entropy_coef: None,
            entropy: None,
            mean_q: None,
            env_return: -0.1,
            feedback_return: 0.3,
        };
        let values = [
            (RUN_SCHEMA, serde_json::to_value(&run).unwrap()),
            (STEP_SCHEMA, serde_json::to_value(&step).unwrap()),
            (EPISODE_SCHEMA, serde_json::to_value(&episode).unwrap()),
            (EVAL_SCHEMA, serde_json::to_value(&eval).unwrap()),
            (TRAIN_SCHEMA, serde_json::to_value(&train).unwrap()),
        ];
        for (schema, value) in &values {
            validate(schema, value).unwrap_or_else(|e| panic!("{value} does not match its schema: {e}"));
        }
        assert_eq!(serde_json::from_value::<RunMessage>(values[0].1.clone()).unwrap(), run);
        assert_eq!(serde_json::from_value::<StepMessage>(values[1].1.clone()).unwrap(), step);
        assert_eq!(serde_json::from_value::<EpisodeMessage>(values[2].1.clone()).unwrap(), episode);
        assert_eq!(episode.stages(), stages);
        assert_eq!(serde_json::from_value::<EvalMessage>(values[3].1.clone()).unwrap(), eval);
        assert_eq!(serde_json::from_value::<TrainMessage>(values[4].1.clone()).unwrap(), train);
        let warmup: Vec<&str> = train.scalars().iter().map(|(k, _)| *k).collect();
        assert_eq!(warmup, ["rollout/ep_env_return", "rollout/ep_feedback_return"]);
        let trained = TrainMessage { updates: 2, total_updates: 2, mean_q: Some(-0.2), ..train };
        validate(TRAIN_SCHEMA, &serde_json::to_value(&trained).unwrap()).unwrap();
        assert_eq!(trained.scalars()[0], ("train/mean_q", -0.2));
        assert_eq!((eval.mean_env_return, eval.success_rate), (0.45, 0.5));
    }

    #[test]
    fn an_unknown_field_or_condition_is_refused() {
        let mut v = serde_json::to_value(EpisodeMessage::new(0, 25, score(true), StageCounts::default(), 2.5)).unwrap();
        v["reward_hacked"] = serde_json::json!(1);
        let e = serde_json::from_value::<EpisodeMessage>(v).unwrap_err().to_string();
        assert!(e.contains("reward_hacked"), "{e}");
        assert!(serde_json::from_str::<Condition>("\"dense\"").is_err());
        assert_eq!(Condition::parse(Condition::Rlihf.as_str()), Some(Condition::Rlihf));
    }
}
