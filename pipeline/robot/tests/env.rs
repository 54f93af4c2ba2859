//! Behaviour of the environment: limits, policies, collisions, path efficiency, the oracle,
//! determinism, and layout errors. The behavioural tests run for both arm models: each
//! `fn name(arm)` below becomes the tests `name::kinematic` and `name::dynamic`.

use robot::arm::{DOF, Q_MAX, Q_MIN};
use robot::policy::PolicyKind;
use robot::{ArmKind, Env, EnvConfig, Layout, RobotError, Stage, Task, obs, policy};

/// `mod name { kinematic, dynamic }` tests calling `name(ArmKind::..)`.
macro_rules! for_both_arms {
    ($($name:ident),* $(,)?) => {$(
        mod $name {
            #[test]
            fn kinematic() {
                super::$name(robot::ArmKind::Kinematic)
            }
            #[test]
            fn dynamic() {
                super::$name(robot::ArmKind::Dynamic)
            }
        }
    )*};
}

for_both_arms!(
    observation_has_the_documented_size_and_content,
    joint_limits_hold_under_saturated_actions,
    scripted_policy_solves_reach,
    scripted_policy_solves_lift_place_most_of_the_time,
    scripted_policy_solves_lift_place_from_random_starts,
    random_policy_rarely_succeeds_at_lift_place,
    collision_onsets_are_counted_once_per_contact,
    path_efficiency_is_near_one_for_a_straight_reach_and_lower_for_a_detour,
    path_efficiency_of_a_failed_episode_counts_progress_only,
    oracle_flags_losing_progress_and_moving_across_the_route,
    oracle_flags_a_straight_move_into_a_post_before_contact,
    oracle_flags_idling_when_the_setting_says_so,
    scripted_policy_is_flagged_on_few_steps,
    straight_line_controller_collides_and_the_scripted_policy_does_not,
    same_seed_and_actions_give_bit_identical_trajectories,
    horizon_truncates,
    staged_rewards_pay_the_highest_stage_a_step_ends_in,
    lowering_the_held_cube_into_the_goal_never_pays_less,
    stage_counts_follow_the_scripted_lift_and_place_and_stop_when_the_episode_ends,
    reach_counts_no_held_or_lifted_step_even_in_success,
);

/// The default config of a task (in its shipped layout) with the given arm; success ends the
/// episode, so an episode test stops when the task is done.
fn config(arm: ArmKind, task: Task) -> EnvConfig {
    EnvConfig { arm, end_on_success: true, ..EnvConfig::for_task(task) }
}

/// The same in the lift-place scene, whose posts stand clear of the reach from the start.
fn open_config(arm: ArmKind, task: Task) -> EnvConfig {
    EnvConfig { layout: Layout::default_layout(), ..config(arm, task) }
}

fn get(o: &[f32], name: &str) -> Vec<f64> {
    o[obs::slice(name).unwrap()].iter().map(|&v| v as f64).collect()
}

/// Action towards a point (at most 5 cm per step), gripper open, no rotation.
fn towards(o: &[f32], target: [f64; 3]) -> [f32; 7] {
    let eef = get(o, "eef_pos");
    let v: Vec<f64> = (0..3).map(|i| (target[i] - eef[i]) / 0.05).collect();
    let m = v.iter().fold(1.0_f64, |m, x| m.max(x.abs()));
    [(v[0] / m) as f32, (v[1] / m) as f32, (v[2] / m) as f32, 0.0, 0.0, 0.0, -1.0]
}

fn run_scripted(arm: ArmKind, task: Task, seeds: impl Iterator<Item = u64>) -> Vec<robot::EpisodeMetrics> {
    let cfg = config(arm, task);
    let layout = cfg.layout.clone();
    let mut env = Env::new(cfg).unwrap();
    seeds
        .map(|seed| {
            let mut o = env.reset(seed);
            let mut pi = policy::scripted(task, &layout);
            loop {
                let s = env.step(&pi(&o));
                o = s.obs;
                if s.done || s.truncated {
                    break;
                }
            }
            env.episode_metrics()
        })
        .collect()
}

fn observation_has_the_documented_size_and_content(arm: ArmKind) {
    let mut env = Env::new(config(arm, Task::LiftPlace)).unwrap();
    let o = env.reset(3);
    assert_eq!(o.len(), env.obs_dim());
    assert_eq!(o.len(), obs::OBS_DIM);
    let (eef, cube) = (get(&o, "eef_pos"), get(&o, "cube_pos"));
    let g2c = get(&o, "gripper_to_cube");
    for i in 0..3 {
        assert!((g2c[i] - (cube[i] - eef[i])).abs() < 1e-6);
    }
    // The cube rests on the table inside its start area.
    let l = Layout::default_layout();
    assert!((cube[2] - (l.table.top_z + l.cube.half_size)).abs() < 1e-6);
    assert!((cube[1] - l.cube.start_center[1]).abs() <= l.cube.start_half_extent[1] + 1e-9);
    assert_eq!(get(&o, "grasped"), vec![0.0]);
}

fn joint_limits_hold_under_saturated_actions(arm: ArmKind) {
    let mut env = Env::new(config(arm, Task::LiftPlace)).unwrap();
    let mut rng = policy::random(7);
    // rapier's limits are constraints solved together with the motors (one solver iteration
    // of two PGS sweeps): pressed by saturated actions the dynamic arm passes them by up to
    // 3.0 mrad here (11 mrad with one sweep); 5 mrad is the bound tested.
    let tol = match arm {
        ArmKind::Kinematic => 0.0,
        ArmKind::Dynamic => 5e-3,
    };
    let mut worst: f64 = 0.0;
    for pattern in 0..3 {
        env.reset(pattern);
        for _ in 0..150 {
            let a: [f32; 7] = match pattern {
                0 => [1.0; 7],
                1 => [-1.0; 7],
                _ => rng(&[]).map(|v| v.signum()),
            };
            env.step(&a);
            let q = env.joints();
            for i in 0..DOF {
                worst = worst.max(Q_MIN[i] - q[i]).max(q[i] - Q_MAX[i]);
                assert!(q[i] >= Q_MIN[i] - tol && q[i] <= Q_MAX[i] + tol, "joint {i} = {} out of limits", q[i]);
            }
        }
    }
    eprintln!("{arm}: largest excess over the joint limits {worst:.2e} rad");
}

fn scripted_policy_solves_reach(arm: ArmKind) {
    let m = run_scripted(arm, Task::Reach, 0..10);
    let wins = m.iter().filter(|m| m.success).count();
    assert!(wins >= 9, "reach successes {wins}/10");
    assert!(m.iter().all(|m| !m.success || m.length < 40));
}

fn scripted_policy_solves_lift_place_most_of_the_time(arm: ArmKind) {
    let m = run_scripted(arm, Task::LiftPlace, 100..110);
    let wins = m.iter().filter(|m| m.success).count();
    assert!(wins >= 7, "lift-place successes {wins}/10");
    assert!(m.iter().filter(|m| m.success).all(|m| m.collisions == 0));
}

/// 50 random starts (the seeds `sim record` uses), at least 90 % solved.
fn scripted_policy_solves_lift_place_from_random_starts(arm: ArmKind) {
    let seeds = (0..50).map(|i| robot::episode_seed(0, i));
    let m = run_scripted(arm, Task::LiftPlace, seeds);
    let wins = m.iter().filter(|m| m.success).count();
    assert!(wins >= 45, "{arm} lift-place successes {wins}/50");
}

fn random_policy_rarely_succeeds_at_lift_place(arm: ArmKind) {
    let cfg = EnvConfig { horizon: 100, ..config(arm, Task::LiftPlace) };
    let mut env = Env::new(cfg).unwrap();
    let mut wins = 0;
    for seed in 0..3 {
        let mut pi = policy::random(seed);
        let mut o = env.reset(seed);
        loop {
            let s = env.step(&pi(&o));
            o = s.obs;
            if s.done || s.truncated {
                break;
            }
        }
        wins += env.episode_metrics().success as usize;
        assert_eq!(env.episode_metrics().length, 100);
    }
    assert_eq!(wins, 0);
}

/// Pushing the hand into the top of the middle post for many steps is one collision; lifting
/// off and pushing again is a second. The post also stops the hand.
fn collision_onsets_are_counted_once_per_contact(arm: ArmKind) {
    let layout = Layout::default_layout();
    let post = layout.obstacles[1].clone();
    let top = post.center[2] + post.half_extent[2];
    let mut env = Env::new(open_config(arm, Task::Reach)).unwrap();
    let mut o = env.reset(0);
    let inside = [post.center[0], post.center[1], top - 0.08];
    let above = [post.center[0], post.center[1], top + 0.15];
    let mut onsets = Vec::new();
    for phase in [inside, above, inside] {
        for _ in 0..25 {
            let s = env.step(&towards(&o, phase));
            onsets.push(s.collision_onset);
            assert!(!s.collision_onset || s.erroneous, "a collision onset is an error");
            if s.collision_onset {
                assert!((s.reward - -0.1 * s.collisions as f32).abs() < 1e-6);
            }
            o = s.obs;
            // The post stops the hand well short of the commanded point 8 cm inside it (the
            // open fingers straddle the 4 cm post; the hand's underside lands on its top).
            let eef = get(&o, "eef_pos");
            assert!(eef[2] > inside[2] + 0.02, "grip site at {} went into the post", eef[2]);
        }
    }
    let starts: Vec<usize> = onsets.iter().enumerate().filter(|(_, b)| **b).map(|(i, _)| i).collect();
    assert_eq!(env.episode_metrics().collisions as usize, starts.len());
    assert!(starts.len() >= 2, "onsets at {starts:?}");
    assert!(starts[0] < 25 && *starts.last().unwrap() >= 50, "onsets at {starts:?}");
    // Continuous pushing did not add onsets: at most one per pushing phase per touching part.
    assert!(starts.iter().filter(|&&i| i < 25).count() <= 2, "onsets at {starts:?}");
}

fn reach_efficiency(arm: ArmKind, detour: Option<[f64; 3]>) -> (bool, f64) {
    // The lift-place scene with its posts moved to the far edge: nothing near the reach.
    let mut layout = Layout::default_layout();
    for o in &mut layout.obstacles {
        o.center[1] = 0.35;
    }
    let mut pi = policy::scripted(Task::Reach, &layout);
    let mut env = Env::new(EnvConfig { layout, ..config(arm, Task::Reach) }).unwrap();
    let mut o = env.reset(5);
    let mut via = detour;
    loop {
        let a = match via {
            Some(w) => {
                let e = get(&o, "eef_pos");
                if (0..3).map(|i| (w[i] - e[i]).powi(2)).sum::<f64>().sqrt() < 0.01 {
                    via = None;
                }
                towards(&o, w)
            }
            None => pi(&o),
        };
        let s = env.step(&a);
        o = s.obs;
        if s.done || s.truncated {
            break;
        }
    }
    let m = env.episode_metrics();
    (m.success, m.path_efficiency)
}

fn path_efficiency_is_near_one_for_a_straight_reach_and_lower_for_a_detour(arm: ArmKind) {
    let (ok, straight) = reach_efficiency(arm, None);
    // The dynamic arm lags and overshoots the scripted servo's full-speed steps a little.
    let near_one = match arm {
        ArmKind::Kinematic => 0.95,
        ArmKind::Dynamic => 0.8,
    };
    assert!(ok && straight > near_one, "straight reach: success {ok}, efficiency {straight}");
    let (ok, detour) = reach_efficiency(arm, Some([0.25, -0.3, 1.05]));
    assert!(ok && detour < 0.7, "detour reach: success {ok}, efficiency {detour}");
}

fn path_efficiency_of_a_failed_episode_counts_progress_only(arm: ArmKind) {
    let cfg = EnvConfig { horizon: 4, ..open_config(arm, Task::Reach) };
    let mut env = Env::new(cfg).unwrap();
    let mut o = env.reset(2);
    // Moving straight away from the cube makes no progress.
    for _ in 0..4 {
        let e = get(&o, "eef_pos");
        o = env.step(&towards(&o, [e[0] - 0.1, e[1] + 0.2, e[2] + 0.1])).obs;
    }
    let m = env.episode_metrics();
    assert!(!m.success && m.travelled > 0.1);
    assert_eq!(m.path_efficiency, 0.0);
}

/// Zero actions let the dynamic arm come to rest (the kinematic one does not move).
fn settle(env: &mut Env) -> robot::Step {
    (0..10).map(|_| env.step(&[0.0; 7])).last().unwrap()
}

/// The dynamic arm lags its commands, so a one-step probe of it is not clean: the probes away
/// from and across the route run on the kinematic arm, where a command is the motion.
fn oracle_flags_losing_progress_and_moving_across_the_route(arm: ArmKind) {
    let mut env = Env::new(config(arm, Task::LiftPlace)).unwrap();
    let o = env.reset(1);
    let cube = get(&o, "cube_pos");
    let toward = env.step(&towards(&o, [cube[0], cube[1], cube[2] + 0.05]));
    assert!(!toward.erroneous && toward.path_delta < 0.0, "delta {}", toward.path_delta);
    assert_eq!(toward.reward, 0.0);
    if arm == ArmKind::Dynamic {
        return;
    }
    let e = get(&toward.obs, "eef_pos");
    let away = env.step(&towards(&toward.obs, [e[0], e[1], e[2] + 0.2]));
    assert!(away.erroneous && away.path_delta > 0.005, "delta {}", away.path_delta);
    // Sideways to the route: the remaining path barely changes, yet the hand moved 5 cm.
    let (e, c) = (get(&away.obs, "eef_pos"), get(&away.obs, "cube_pos"));
    let (dx, dy) = (c[0] - e[0], c[1] - e[1]);
    let n = dx.hypot(dy);
    let across = env.step(&towards(&away.obs, [e[0] - dy / n * 0.05, e[1] + dx / n * 0.05, e[2]]));
    assert!(across.erroneous, "delta {}", across.path_delta);
}

/// The straight-line controller of the reach task heads for the cube through the wall: the
/// oracle calls its steps erroneous before the hand touches the wall.
fn oracle_flags_a_straight_move_into_a_post_before_contact(arm: ArmKind) {
    let mut env = Env::new(config(arm, Task::Reach)).unwrap();
    let mut pi = policy::straight(Task::Reach);
    let mut o = env.reset(3);
    let mut flagged_before_contact = false;
    for _ in 0..40 {
        let s = env.step(&pi(&o));
        if s.collision_onset {
            break;
        }
        flagged_before_contact |= s.erroneous;
        o = s.obs;
    }
    assert!(env.episode_metrics().collisions > 0, "the straight move hits the wall");
    assert!(flagged_before_contact, "no step was flagged before the contact");
}

fn oracle_flags_idling_when_the_setting_says_so(arm: ArmKind) {
    for idle_is_error in [true, false] {
        let oracle = robot::OracleConfig { idle_is_error, ..Default::default() };
        let mut env = Env::new(EnvConfig { oracle, ..config(arm, Task::LiftPlace) }).unwrap();
        env.reset(2);
        settle(&mut env);
        let idle = env.step(&[0.0; 7]);
        assert_eq!(idle.erroneous, idle_is_error, "idle step with idle_is_error = {idle_is_error}");
    }
}

/// Runs `policy` from 20 random starts; returns (episodes with a collision, flagged steps,
/// steps), steps counted until success or the horizon.
fn judge_policy(arm: ArmKind, task: Task, kind: policy::PolicyKind) -> (usize, usize, usize) {
    judge_policy_in(arm, task, Layout::for_task(task), kind)
}

/// Over 20 random starts in a scene: episodes with a collision, steps flagged, steps.
fn judge_policy_in(arm: ArmKind, task: Task, layout: Layout, kind: policy::PolicyKind) -> (usize, usize, usize) {
    let cfg = EnvConfig { horizon: 150, layout, ..config(arm, task) };
    let layout = cfg.layout.clone();
    let mut env = Env::new(cfg).unwrap();
    let (mut collided, mut flagged, mut steps) = (0, 0, 0);
    for i in 0..20 {
        let seed = robot::episode_seed(7, i);
        let mut pi = policy::make(kind, task, &layout, seed);
        let mut o = env.reset(seed);
        loop {
            let s = env.step(&pi(&o));
            flagged += s.erroneous as usize;
            steps += 1;
            o = s.obs;
            if s.done || s.truncated {
                break;
            }
        }
        collided += (env.episode_metrics().collisions > 0) as usize;
    }
    (collided, flagged, steps)
}

/// Under 5 % of the scripted policy's steps are flagged. The dynamic arm lags its servo
/// targets and overshoots, and the oracle sees each correction of the sway while hovering
/// over the cube as lost progress: there the bound is 20 %.
fn scripted_policy_is_flagged_on_few_steps(arm: ArmKind) {
    for task in [Task::Reach, Task::LiftPlace] {
        let (_, flagged, steps) = judge_policy(arm, task, policy::PolicyKind::Scripted);
        eprintln!("{arm} {task}: scripted flagged on {flagged} of {steps} steps");
        let bound = if arm == ArmKind::Dynamic && task == Task::LiftPlace { 0.2 } else { 0.05 };
        assert!((flagged as f64) < bound * steps as f64, "{task}: flagged on {flagged} of {steps} steps");
    }
}

/// The obstacles stand in the way of every shipped task: heading straight for the target
/// collides from at least 90 % of random starts, the obstacle-aware route from at most 5 %.
fn straight_line_controller_collides_and_the_scripted_policy_does_not(arm: ArmKind) {
    for (task, scene) in
        [(Task::Reach, "reach-over-wall"), (Task::LiftPlace, "lift-place"), (Task::LiftPlace, "lift-short")]
    {
        let judge = |kind| judge_policy_in(arm, task, Layout::built_in(scene).unwrap(), kind);
        let (straight, _, _) = judge(policy::PolicyKind::Straight);
        let (scripted, _, _) = judge(policy::PolicyKind::Scripted);
        eprintln!("{arm} {task} in {scene}: collisions straight {straight}/20, scripted {scripted}/20");
        assert!(straight >= 18, "{scene}: the straight line collided from {straight} of 20 starts");
        assert!(scripted <= 1, "{scene}: the scripted policy collided from {scripted} of 20 starts");
    }
}

fn same_seed_and_actions_give_bit_identical_trajectories(arm: ArmKind) {
    let run = |seed: u64| -> Vec<Vec<u32>> {
        let mut env = Env::new(config(arm, Task::LiftPlace)).unwrap();
        let mut pi = policy::random(99);
        let mut o = env.reset(seed);
        let mut out = vec![o.iter().map(|v| v.to_bits()).collect()];
        for _ in 0..300 {
            o = env.step(&pi(&o)).obs;
            out.push(o.iter().map(|v| v.to_bits()).collect());
        }
        out
    };
    let a = run(11);
    assert_eq!(a, run(11));
    assert_ne!(a[0], run(12)[0], "another seed moves the cube");
    // A reused env gives the same trajectory as a fresh one.
    let mut env = Env::new(config(arm, Task::LiftPlace)).unwrap();
    let mut pi = policy::random(5);
    let mut o = env.reset(3);
    for _ in 0..50 {
        o = env.step(&pi(&o)).obs;
    }
    let mut pi = policy::random(99);
    let mut o = env.reset(11);
    let mut again = vec![o.iter().map(|v| v.to_bits()).collect::<Vec<u32>>()];
    for _ in 0..300 {
        o = env.step(&pi(&o)).obs;
        again.push(o.iter().map(|v| v.to_bits()).collect());
    }
    assert_eq!(a, again);
}

fn horizon_truncates(arm: ArmKind) {
    let cfg = EnvConfig { horizon: 5, ..config(arm, Task::LiftPlace) };
    let mut env = Env::new(cfg).unwrap();
    env.reset(0);
    for t in 1..=5 {
        let s = env.step(&[0.0; 7]);
        assert_eq!(s.truncated, t == 5);
        assert!(!s.done);
        assert_eq!(s.reward, 0.0);
    }
    assert_eq!(env.episode_metrics().length, 5);
}

/// The scripted policy in the short lift scene, with staged rewards: each step's reward is
/// the stage it ends in (0 before the grasp, `grasp_reward` held, `lift_reward` held above the
/// obstacles or over the goal plus the carry term that grows toward the goal, `success_reward`
/// in the goal), and all stages occur. With a dense lift, a held step below the lift height
/// and off the goal earns the share of the way from `grasp_reward` to `lift_reward` that the
/// cube has risen; with a dense reach, a step not holding the cube earns
/// `reach_reward (1 - tanh(10 d))`; without stages, only success pays.
fn staged_rewards_pay_the_highest_stage_a_step_ends_in(arm: ArmKind) {
    let layout = Layout::built_in("lift-short").unwrap();
    let top = layout.obstacle_top();
    let staged = EnvConfig {
        grasp_reward: 0.25,
        lift_reward: 0.5,
        carry_reward: 0.2,
        layout: layout.clone(),
        ..config(arm, Task::LiftPlace)
    };
    let dense_lift = EnvConfig { dense_lift: true, ..staged.clone() };
    let dense_reach = EnvConfig { reach_reward: 0.1, ..dense_lift.clone() };
    let sparse_stages = EnvConfig { carry_reward: 0.0, ..staged.clone() };
    let sparse = EnvConfig { grasp_reward: 0.0, lift_reward: 0.0, ..sparse_stages.clone() };
    for cfg in [staged, dense_lift, dense_reach, sparse_stages, sparse] {
        let mut carried = Vec::new();
        let (mut partly_lifted, mut reached) = (0, 0);
        let mut env = Env::new(cfg.clone()).unwrap();
        let mut seen = std::collections::BTreeSet::new();
        let mut o = env.reset(5);
        let mut pi = policy::scripted(Task::LiftPlace, &layout);
        loop {
            let s = env.step(&pi(&o));
            o = s.obs;
            let cube = env.cube_pose().translation.vector;
            let underside = cube.z - layout.cube.half_size;
            let lifted = underside > top + 0.5 * cfg.path_clearance;
            let (g, c) = (layout.goal.center, layout.cube.start_center);
            let d = (cube.x - g[0]).hypot(cube.y - g[1]);
            let carry = cfg.carry_reward * (1.0 - d / (c[0] - g[0]).hypot(c[1] - g[1])).max(0.0) as f32;
            let over_goal = layout.over_goal([cube.x, cube.y]);
            let stage = if s.success {
                cfg.success_reward
            } else if s.grasped && (lifted || over_goal) {
                carried.push(d);
                cfg.lift_reward + carry
            } else if s.grasped && cfg.dense_lift {
                let risen = (underside - layout.table.top_z) / (top + 0.5 * cfg.path_clearance - layout.table.top_z);
                partly_lifted += usize::from(risen > 0.1 && risen < 0.9);
                cfg.grasp_reward + (cfg.lift_reward - cfg.grasp_reward) * risen.clamp(0.0, 1.0) as f32
            } else if s.grasped {
                cfg.grasp_reward
            } else if cfg.reach_reward > 0.0 {
                let d = (env.cube_pose().translation.vector - env.robot_pose().frames.tcp.translation.vector).norm();
                reached += usize::from(d < 0.05);
                cfg.reach_reward * (1.0 - (10.0 * d).tanh()) as f32
            } else {
                0.0
            };
            let expected = stage + cfg.collision_penalty * s.collisions as f32;
            assert_eq!(
                s.reward,
                expected,
                "{arm}: step {} (grasped {}, success {})",
                env.elapsed(),
                s.grasped,
                s.success
            );
            seen.insert((s.grasped, s.grasped && lifted, s.success));
            if s.done || s.truncated {
                break;
            }
        }
        let nearer = carried.first().zip(carried.last()).is_some_and(|(a, b)| b < a);
        assert!(nearer, "{arm}: the scripted carry moves the cube toward the goal: {carried:?}");
        assert!(env.episode_metrics().success, "{arm}: the scripted policy solves lift-short");
        assert_eq!(partly_lifted > 0, cfg.dense_lift, "{arm}: held steps partway up: {partly_lifted}");
        assert_eq!(reached > 0, cfg.reach_reward > 0.0, "{arm}: steps by the cube, not holding it: {reached}");
        assert!(
            seen.contains(&(true, false, false)) && seen.contains(&(true, true, false)),
            "{arm}: stages seen {seen:?}"
        );
    }
}

/// The scripted policy in the short lift scene with the `lift` profile's staged reward: every
/// step that ends with the held cube above the goal region earns at least `lift_reward`, the
/// steps lowering it below the lift height included (there is at least one), so the descent
/// into the goal costs no more than drifting off the goal centre costs in the carry term.
fn lowering_the_held_cube_into_the_goal_never_pays_less(arm: ArmKind) {
    let layout = Layout::built_in("lift-short").unwrap();
    let cfg = EnvConfig {
        reach_reward: 0.1,
        grasp_reward: 0.35,
        lift_reward: 0.5,
        dense_lift: true,
        carry_reward: 0.2,
        layout: layout.clone(),
        ..config(arm, Task::LiftPlace)
    };
    let lift_reward = cfg.lift_reward;
    let mut env = Env::new(cfg).unwrap();
    let mut o = env.reset(5);
    let mut pi = policy::scripted(Task::LiftPlace, &layout);
    let (mut descent, mut lowered) = (Vec::new(), 0);
    loop {
        let s = env.step(&pi(&o));
        o = s.obs;
        let cube = env.cube_pose().translation.vector;
        let over_goal = layout.over_goal([cube.x, cube.y]);
        if s.grasped && over_goal && !s.success {
            descent.push(s.reward);
            lowered += usize::from(s.stage == Stage::Held);
        }
        if s.success || s.done || s.truncated {
            break;
        }
    }
    assert!(env.episode_metrics().success, "{arm}: the scripted policy solves lift-short");
    assert!(lowered > 0, "{arm}: some step lowers the held cube over the goal below the lift height");
    assert!(descent.iter().all(|&r| r >= lift_reward), "{arm}: rewards over the goal {descent:?}");
}

#[test]
fn staged_rewards_are_checked() {
    let refuse = |cfg: EnvConfig, field: &str| match Env::new(cfg) {
        Err(RobotError::Config(m)) => assert!(m.contains(field), "{m}"),
        Ok(_) => panic!("{field} accepted"),
        Err(e) => panic!("{e}"),
    };
    refuse(EnvConfig { grasp_reward: 1.5, ..EnvConfig::default() }, "grasp_reward");
    refuse(EnvConfig { lift_reward: -0.1, ..EnvConfig::default() }, "lift_reward");
    refuse(EnvConfig { lift_reward: f32::NAN, ..EnvConfig::default() }, "lift_reward");
    refuse(EnvConfig { grasp_reward: 0.2, ..EnvConfig::for_task(Task::Reach) }, "lift-place task only");
    refuse(EnvConfig { carry_reward: -0.2, ..EnvConfig::default() }, "carry_reward");
    refuse(EnvConfig { lift_reward: 0.5, carry_reward: 0.6, ..EnvConfig::default() }, "lift_reward + carry_reward");
    refuse(EnvConfig { carry_reward: 0.2, ..EnvConfig::for_task(Task::Reach) }, "lift-place task only");
    refuse(EnvConfig { dense_lift: true, ..EnvConfig::for_task(Task::Reach) }, "lift-place task only");
    refuse(EnvConfig { reach_reward: 0.1, ..EnvConfig::for_task(Task::Reach) }, "lift-place task only");
    refuse(EnvConfig { reach_reward: 0.3, grasp_reward: 0.25, ..EnvConfig::default() }, "below grasp_reward");
    assert!(Env::new(EnvConfig { grasp_reward: 0.25, lift_reward: 0.5, ..EnvConfig::default() }).is_ok());
}

#[test]
fn task_and_config_parse() {
    assert_eq!("reach".parse::<Task>().unwrap(), Task::Reach);
    assert_eq!("lift-place".parse::<Task>().unwrap(), Task::LiftPlace);
    assert!(matches!("lift".parse::<Task>(), Err(RobotError::UnknownTask(_))));
    assert_eq!(serde_json::to_string(&Task::LiftPlace).unwrap(), "\"lift-place\"");
    let cfg: EnvConfig = serde_json::from_str(r#"{"task": "reach", "collision_penalty": -0.5}"#).unwrap();
    assert_eq!(cfg.task, Task::Reach);
    assert_eq!(cfg.horizon, 500);
    assert!(!cfg.end_on_success, "robosuite's Lift semantics by default");
    let cfg: EnvConfig =
        serde_json::from_str(r#"{"task": "reach", "collision_penalty": -0.5, "oracle": {"idle_is_error": false}}"#)
            .unwrap();
    assert!(!cfg.oracle.idle_is_error);
    assert!(serde_json::from_str::<EnvConfig>(r#"{"oracle": {"idle": true}}"#).is_err());
    assert_eq!(cfg.collision_penalty, -0.5);
    assert_eq!(cfg.layout, Layout::default_layout());
    // The arm model: kinematic unless asked, by name; unknown names and fields are errors.
    assert_eq!(cfg.arm, ArmKind::Kinematic);
    let cfg: EnvConfig = serde_json::from_str(r#"{"arm": "dynamic", "dynamics": {"solver_iterations": 2}}"#).unwrap();
    assert_eq!(cfg.arm, ArmKind::Dynamic);
    assert_eq!(cfg.dynamics.solver_iterations, 2);
    assert_eq!(cfg.dynamics.joint_frequency, robot::DynamicsConfig::default().joint_frequency);
    assert!(serde_json::from_str::<EnvConfig>(r#"{"arm": "soft"}"#).is_err());
    assert!(serde_json::from_str::<EnvConfig>(r#"{"dynamics": {"iterations": 2}}"#).is_err());
    assert!(serde_json::from_str::<EnvConfig>(r#"{"arms": "dynamic"}"#).is_err());
    assert_eq!("dynamic".parse::<ArmKind>().unwrap(), ArmKind::Dynamic);
    assert!(matches!("soft".parse::<ArmKind>(), Err(RobotError::UnknownArm(_))));
    let bad = EnvConfig {
        dynamics: robot::DynamicsConfig { solver_iterations: 0, ..Default::default() },
        ..EnvConfig::default()
    };
    assert!(matches!(Env::new(bad), Err(RobotError::Config(_))));
    let bad = EnvConfig { substeps: 0, ..EnvConfig::default() };
    assert!(matches!(Env::new(bad), Err(RobotError::Config(_))));
    let mut layout = Layout::default_layout();
    layout.obstacles.truncate(2);
    let bad = EnvConfig { layout, ..EnvConfig::default() };
    assert!(matches!(Env::new(bad), Err(RobotError::Config(m)) if m.contains("obstacles")));
}

#[test]
fn bad_layout_files_are_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, text: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let good = robot::layout::DEFAULT_LAYOUT_TOML;
    let ok = write("ok.toml", good);
    assert_eq!(Layout::from_toml_path(&ok).unwrap(), Layout::default_layout());

    let missing = write("missing.toml", &good.replace("top_z = 0.8", ""));
    let e = Layout::from_toml_path(&missing).unwrap_err();
    assert!(matches!(e, RobotError::LayoutParse { .. }), "{e}");
    assert!(e.to_string().contains("missing.toml") && e.to_string().contains("top_z"), "{e}");

    let wrong_type = write("type.toml", &good.replace("half_size = 0.02", "half_size = \"big\""));
    assert!(matches!(Layout::from_toml_path(&wrong_type), Err(RobotError::LayoutParse { .. })));

    let syntax = write("syntax.toml", "[table\nhalf_x = ");
    assert!(matches!(Layout::from_toml_path(&syntax), Err(RobotError::LayoutParse { .. })));

    let negative = write("neg.toml", &good.replace("half_size = 0.02", "half_size = -0.02"));
    let e = Layout::from_toml_path(&negative).unwrap_err();
    assert!(matches!(e, RobotError::LayoutInvalid { .. }) && e.to_string().contains("cube.half_size"), "{e}");

    let cut = good.find("[[obstacles]]").unwrap();
    let few = write("few.toml", &good[..cut]);
    let e = Layout::from_toml_path(&few).unwrap_err();
    assert!(e.to_string().contains("obstacles"), "{e}");

    let absent = dir.path().join("absent.toml");
    assert!(matches!(Layout::from_toml_path(&absent), Err(RobotError::LayoutRead { .. })));
}

#[test]
fn every_shipped_layout_loads_and_the_arm_starts_clear_of_it() {
    for (name, _, _) in robot::layout::BUILT_IN {
        let layout = Layout::built_in(name).unwrap();
        for arm in [ArmKind::Kinematic, ArmKind::Dynamic] {
            let mut env = Env::new(EnvConfig { layout: layout.clone(), arm, ..EnvConfig::default() }).unwrap();
            env.reset(0);
            let still = env.step(&[0.0; 7]);
            assert!(!still.collision_onset, "{name}: the arm touches the scene at its start ({arm})");
        }
    }
    assert!(Layout::built_in("no-such-scene").is_none());
    assert_eq!(Layout::for_task(Task::LiftPlace), Layout::default_layout());
}

/// The scripted policy in the short lift scene: every step's stage is what the cube's state
/// says (in the goal; held above the lift height; held; neither), the episode's counts are
/// the steps at or beyond each stage, all three are reached, and a step after the episode
/// ended counts no more.
fn stage_counts_follow_the_scripted_lift_and_place_and_stop_when_the_episode_ends(arm: ArmKind) {
    let layout = Layout::built_in("lift-short").unwrap();
    let cfg = EnvConfig { layout: layout.clone(), ..config(arm, Task::LiftPlace) };
    let lift_height = layout.obstacle_top() + 0.5 * cfg.path_clearance;
    let mut env = Env::new(cfg).unwrap();
    let mut o = env.reset(5);
    let mut pi = policy::scripted(Task::LiftPlace, &layout);
    let (mut held, mut lifted, mut success) = (0, 0, 0);
    loop {
        let s = env.step(&pi(&o));
        o = s.obs;
        let underside = env.cube_pose().translation.vector.z - layout.cube.half_size;
        let expected = match (s.success, s.grasped, underside > lift_height) {
            (true, _, _) => Stage::Success,
            (false, true, true) => Stage::Lifted,
            (false, true, false) => Stage::Held,
            (false, false, _) => Stage::Free,
        };
        assert_eq!(s.stage, expected, "{arm}: step {}", env.elapsed());
        held += usize::from(expected >= Stage::Held);
        lifted += usize::from(expected >= Stage::Lifted);
        success += usize::from(expected == Stage::Success);
        if s.done || s.truncated {
            break;
        }
    }
    let m = env.episode_metrics();
    assert_eq!((m.held_steps, m.lifted_steps, m.success_steps), (held, lifted, success), "{arm}");
    assert!(m.held_steps >= m.lifted_steps && m.lifted_steps > 0, "{arm}: {m:?}");
    assert!(m.success && m.success_steps > 0, "{arm}: {m:?}");
    env.step(&pi(&o));
    assert_eq!(env.episode_metrics(), m, "{arm}: a step after the end counts nothing");
}

/// The reach task has no carrying stages: random actions never count a held or lifted step,
/// and its success steps are the steps that ended in success.
fn reach_counts_no_held_or_lifted_step_even_in_success(arm: ArmKind) {
    let mut env = Env::new(EnvConfig { horizon: 100, end_on_success: false, ..config(arm, Task::Reach) }).unwrap();
    let layout = env.config().layout.clone();
    for (seed, kind) in [(0, PolicyKind::Random), (1, PolicyKind::Random), (2, PolicyKind::Scripted)] {
        let mut pi = policy::make(kind, Task::Reach, &layout, seed);
        let mut o = env.reset(seed);
        let mut successes = 0;
        loop {
            let s = env.step(&pi(&o));
            assert!(matches!(s.stage, Stage::Free | Stage::Success), "{arm}: {:?}", s.stage);
            successes += usize::from(s.success);
            o = s.obs;
            if s.done || s.truncated {
                break;
            }
        }
        let m = env.episode_metrics();
        assert_eq!((m.held_steps, m.lifted_steps, m.success_steps), (0, 0, successes), "{arm}: seed {seed}");
        assert!(kind == PolicyKind::Random || successes > 0, "{arm}: the scripted reach succeeds");
    }
}
