//! "Deviations from the paper": what a profile runs beside what the paper did or left unsaid,
//! generated from the profile so the table cannot drift from the settings that produced the
//! report.

use crate::pipeline::DatasetSource;
use crate::profile::Profile;

/// The rows for a profile run on a dataset with `n_subjects` subjects.
pub fn rows(p: &Profile, source: &DatasetSource, n_subjects: usize) -> Vec<report::Deviation> {
    let r = &p.rollout;
    let env = &r.env;
    let o = &env.oracle;
    let g = &p.grid;
    let row = |aspect: &str, paper: &str, ours: String| report::Deviation {
        aspect: aspect.into(),
        paper: paper.into(),
        ours,
    };
    let per_alpha: Vec<String> =
        g.alphas.iter().map(|&a| format!("{a}: {}", g.subjects_at(a).map_or(n_subjects, <[String]>::len))).collect();
    let mut rows = vec![
        row(
            "EEG",
            "HRI-ErrP recordings of 12 people",
            match source {
                DatasetSource::Synthetic => {
                    "synthetic HRI-ErrP (same layout and format; ErrP model in eeg::synthetic)".into()
                }
                DatasetSource::Directory(_) => "HRI-ErrP recordings".into(),
            },
        ),
        row(
            "Decoder",
            "EEGNet, leave-one-subject-out",
            format!(
                "EEGNet, leave-one-subject-out; up to {} epochs, patience {}",
                p.decoder.max_epochs, p.decoder.patience
            ),
        ),
        row(
            "Task",
            "robosuite Lift with obstacles and a fixed goal area (lift-and-place)",
            format!("{} in the scene {}", env.task, p.layout_source),
        ),
        row("Simulator and arm", "MuJoCo (robosuite), Panda", format!("rapier3d, Panda kinematics, {} arm", env.arm)),
        row(
            "Controller",
            "silent (robosuite default: OSC_POSE)",
            serde_json::to_value(r.controller).ok().and_then(|v| v.as_str().map(String::from)).unwrap_or_default(),
        ),
        row("Steps per run", "250,000", r.total_steps.to_string()),
        row("Seeds", "5", g.seeds.len().to_string()),
        row("Subjects per weight", "12 (Fig. 3 at alpha 0.3); silent for the sweep", per_alpha.join(", ")),
        row(
            "Networks",
            "silent (SAC; stable-baselines3 default [256, 256], batch 256)",
            format!("{:?}, batch {}, warm-up {} steps", r.sac.hidden, r.sac.batch_size, r.sac.warmup_steps),
        ),
        row("Horizon", "silent (robosuite default 500)", env.horizon.to_string()),
        row(
            "Success",
            "cube in the goal region",
            match env.task {
                robot::Task::Reach => format!("the grip site within {} m of the cube centre", env.reach_tolerance),
                robot::Task::LiftPlace => "the cube centre in the goal region".into(),
            },
        ),
        row("Success ends the episode", "silent (robosuite Lift: no)", yes_no(env.end_on_success)),
        row("Sparse reward", "success events and collision penalties; values silent", sparse_reward(env)),
        row(
            "Feedback",
            "a decoded EEG epoch at each timestep",
            format!(
                "every {} step(s), delay {} step(s); epoch drawn from the subject's bank by the oracle's class",
                r.feedback_interval, r.feedback_delay
            ),
        ),
        row(
            "Error oracle",
            "the observers' perception (real EEG)",
            format!(
                "collision onset; remaining obstacle-aware path +{} m; progress under {} of the motion; idling {}",
                o.tolerance,
                o.min_alignment,
                if o.idle_is_error { "is an error" } else { "is correct" }
            ),
        ),
        row("Final evaluation", "silent", format!("{} episodes per run from fixed starts", r.final_episodes)),
    ];
    // Listed only where it departs from stable-baselines3, which the paper's SAC presumably is.
    if r.sac.squash_correction == agent::policy::SquashCorrection::Exact {
        rows.push(row(
            "SAC log-probability",
            "silent (stable-baselines3: ln(1 - tanh(u)^2 + 1e-6))",
            "exact ln(1 - tanh(u)^2) = 2 (ln 2 - u - softplus(-2u)), which keeps a gradient in saturation".into(),
        ));
    }
    if r.sac.tau != agent::SacConfig::default().tau {
        rows.push(row("SAC target-network rate (tau)", "silent (stable-baselines3: 0.005)", r.sac.tau.to_string()));
    }
    rows
}

fn sparse_reward(env: &robot::EnvConfig) -> String {
    let carry = if env.carry_reward > 0.0 {
        format!(
            ", plus up to +{} more as it nears the goal (a dense carry stage: linear in the distance left)",
            env.carry_reward
        )
    } else {
        String::new()
    };
    let lift = if env.dense_lift {
        format!(", rising linearly with its height to +{} at the lift height (a dense lift stage)", env.lift_reward)
    } else {
        String::new()
    };
    let reach = if env.reach_reward > 0.0 {
        format!(
            "up to +{} per step near the cube (a dense reach stage: {} (1 - tanh(10 d)), d the hand's distance to it), ",
            env.reach_reward, env.reach_reward
        )
    } else {
        String::new()
    };
    let stages = if env.reach_reward > 0.0 || env.grasp_reward > 0.0 || env.lift_reward > 0.0 || env.carry_reward > 0.0
    {
        format!(
            " (staged: {reach}+{} per step holding the cube{lift}, +{} holding it above the obstacles or, at any height, above the goal{carry}; a step earns its highest stage)",
            env.grasp_reward, env.lift_reward
        )
    } else {
        String::new()
    };
    format!(
        "+{} per step in the success state{stages}, {} per collision onset",
        env.success_reward, env.collision_penalty
    )
}

fn yes_no(b: bool) -> String {
    if b { "yes" } else { "no" }.to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn aspects(overrides: &[&str]) -> Vec<String> {
        let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
        let (profile, _) = crate::profile::load("lift", &overrides).unwrap();
        rows(&profile, &DatasetSource::Synthetic, 12).into_iter().map(|d| d.aspect).collect()
    }

    #[test]
    fn a_sac_setting_is_listed_only_where_it_departs_from_stable_baselines3() {
        let tau = "SAC target-network rate (tau)";
        assert!(!aspects(&["rollout.sac.tau=0.005"]).iter().any(|a| a == tau));
        assert!(aspects(&["rollout.sac.tau=0.001"]).iter().any(|a| a == tau));
        let squash = "SAC log-probability";
        assert!(!aspects(&["rollout.sac.squash_correction=epsilon"]).iter().any(|a| a == squash));
        assert!(aspects(&["rollout.sac.squash_correction=exact"]).iter().any(|a| a == squash));
    }
}
