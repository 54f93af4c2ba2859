//! Profiles: TOML files that say how big a reproduction is (`smoke`, `quick`, `paper`, or a
//! user's own). Each section is the typed parameter struct of one stage family, so a typo is
//! an error that names the file and the field, and defaults are filled in before hashing.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::Deserialize;

/// The shipped profiles, embedded so the binary works from any directory.
pub const BUILT_IN: &[(&str, &str)] = &[
    ("smoke", include_str!("../../profiles/smoke.toml")),
    ("quick", include_str!("../../profiles/quick.toml")),
    ("lift", include_str!("../../profiles/lift.toml")),
    ("paper", include_str!("../../profiles/paper.toml")),
];

pub const DEFAULT_PROFILE: &str = "quick";

/// The shipped profiles' names, in the order `--help` lists them.
pub fn built_in_names() -> impl Iterator<Item = &'static str> {
    BUILT_IN.iter().map(|(name, _)| *name)
}

#[derive(Debug, Clone, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct Profile {
    pub name: String,
    pub description: String,
    /// The built-in synthetic HRI-ErrP dataset (used unless `--dataset PATH` is given).
    #[serde(default)]
    pub synthetic: eeg::synthetic::SyntheticParams,
    #[serde(default)]
    pub preprocess: eeg::preprocess::PreprocessParams,
    /// EEGNet's training, for every leave-one-subject-out fold.
    #[serde(default)]
    pub decoder: decoder::DecoderParams,
    /// One SAC run: task, steps, evaluation, feedback timing and `[rollout.sac]`.
    #[serde(default)]
    pub rollout: agent::rollout::RolloutConfig,
    /// Which runs: RLIHF weights, seeds and subjects (the sparse runs are one per seed).
    #[serde(default)]
    pub grid: Grid,
    #[serde(default)]
    pub report: crate::stages::report::ReportParams,
    /// Where `[rollout.env] layout` came from (a built-in name or a file), for the report.
    #[serde(skip)]
    pub layout_source: String,
    /// The `--set section.key=value` overrides applied over the file, as typed.
    #[serde(skip)]
    pub overrides: Vec<String>,
    /// `[rollout.env] layout` as written: a name (built in or a file), or none (inline, or
    /// left out for the task's shipped scene). `profile show` writes it back as it was.
    #[serde(skip)]
    pub layout_written: Option<toml::Value>,
}

/// The experiment grid: rollout[sparse, seed] for each seed and rollout[alpha, subject, seed]
/// for each weight, subject and seed.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct Grid {
    /// RLIHF weights (the paper: 0.1 to 0.5).
    pub alphas: Vec<f64>,
    pub seeds: Vec<u64>,
    /// Subjects whose decoders give feedback; absent: every subject of the dataset.
    pub subjects: Option<Vec<String>>,
    /// Weights run with every subject of the dataset whatever `subjects` says (Fig. 3's
    /// weight, so its per-subject panels cover everyone while the sweep uses a few).
    pub all_subjects_at: Vec<f64>,
}

impl Default for Grid {
    fn default() -> Self {
        Grid {
            alphas: vec![0.1, 0.2, 0.3, 0.4, 0.5],
            seeds: vec![1, 2, 3, 4, 5],
            subjects: None,
            all_subjects_at: Vec::new(),
        }
    }
}

impl Grid {
    /// The subjects the weight `alpha` runs with; `None`: every subject of the dataset.
    pub fn subjects_at(&self, alpha: f64) -> Option<&[String]> {
        if self.all_subjects_at.contains(&alpha) { None } else { self.subjects.as_deref() }
    }

    fn validate(&self) -> Result<(), String> {
        if self.seeds.is_empty() {
            return Err("seeds must not be empty".into());
        }
        if let Some(a) = self.alphas.iter().find(|a| !(a.is_finite() && **a > 0.0)) {
            return Err(format!("alphas must be finite and > 0, got {a}"));
        }
        if let Some(a) = self.all_subjects_at.iter().find(|a| !self.alphas.contains(a)) {
            return Err(format!("all_subjects_at lists {a}, which is not in alphas"));
        }
        let mut seen = std::collections::BTreeSet::new();
        if let Some(s) = self.seeds.iter().find(|s| !seen.insert(**s)) {
            return Err(format!("seed {s} is listed twice"));
        }
        Ok(())
    }
}

/// Where a profile came from, for messages and for `REPORT.md`.
#[derive(Debug, Clone)]
pub enum ProfileSource {
    BuiltIn(&'static str),
    File(PathBuf),
}

impl std::fmt::Display for ProfileSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ProfileSource::BuiltIn(name) => write!(f, "{name} (built in)"),
            ProfileSource::File(path) => write!(f, "{}", path.display()),
        }
    }
}

/// Loads a profile by built-in name (`smoke`) or by path (`my.toml`, `./smoke.toml`).
/// Reads a built-in profile or a profile file, applies `overrides` (`section.key=value`, as
/// `--set` takes them) over it, and checks the result as a whole.
pub fn load(name_or_path: &str, overrides: &[String]) -> Result<(Profile, ProfileSource)> {
    if let Some((name, text)) = BUILT_IN.iter().find(|(n, _)| *n == name_or_path) {
        let profile = parse(text, Path::new(&format!("pipeline/profiles/{name}.toml")), overrides)?;
        return Ok((profile, ProfileSource::BuiltIn(name)));
    }
    let path = PathBuf::from(name_or_path);
    if !path.exists() {
        let names: Vec<&str> = built_in_names().collect();
        bail!("no profile `{name_or_path}`: not a built-in profile ({}) and no such file", names.join(", "));
    }
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading profile {}", path.display()))?;
    Ok((parse(&text, &path, overrides)?, ProfileSource::File(path)))
}

/// How a profile's `--set` overrides are named after it: ` with --set a=1 b=2`, or nothing.
pub fn with_sets(overrides: &[String]) -> String {
    if overrides.is_empty() { String::new() } else { format!(" with --set {}", overrides.join(" ")) }
}

fn parse(text: &str, path: &Path, overrides: &[String]) -> Result<Profile> {
    let sets = with_sets(overrides);
    let at = |e: &dyn std::fmt::Display| anyhow::anyhow!("{}{sets}: {e}", path.display());
    let mut table: toml::Table = toml::from_str(text).map_err(|e| at(&e))?;
    for assignment in overrides {
        apply_override(&mut table, assignment)?;
    }
    // Like every other field, the name and description may be left out: the file's name, and none.
    let stem = path.file_stem().map_or("profile".into(), |s| s.to_string_lossy().into_owned());
    table.entry("name").or_insert(toml::Value::String(stem));
    table.entry("description").or_insert(toml::Value::String(String::new()));
    let layout_written =
        table.get("rollout").and_then(|r| r.get("env")).and_then(|e| e.get("layout")).filter(|l| l.is_str()).cloned();
    let layout_source = resolve_layout(&mut table, path)?;
    let mut profile: Profile = toml::Value::Table(table).try_into().map_err(|e| at(&e))?;
    profile.layout_source = layout_source;
    profile.layout_written = layout_written;
    profile.overrides = overrides.to_vec();
    profile.synthetic.validate().map_err(|e| anyhow::anyhow!("{}: [synthetic] {e}", path.display()))?;
    profile.decoder.validate().map_err(|e| anyhow::anyhow!("{}: [decoder] {e}", path.display()))?;
    profile.rollout.validate().map_err(|e| anyhow::anyhow!("{}: [rollout] {e}", path.display()))?;
    profile.grid.validate().map_err(|e| anyhow::anyhow!("{}: [grid] {e}", path.display()))?;
    cross_field_rules(&profile).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(profile)
}

/// Sets `section.key=value` in a profile's table. The value is read as TOML (`1e5`, `true`,
/// `[1, 2]`, `"text"`); anything that is not TOML is taken as a string, so that
/// `--set rollout.env.layout=lift-short` needs no quotes. Whether the key exists and the value
/// fits is checked with the whole profile afterwards, as for the file.
fn apply_override(table: &mut toml::Table, assignment: &str) -> Result<()> {
    let Some((path, text)) = assignment.split_once('=') else {
        bail!("--set {assignment}: expected section.key=value (for example rollout.total_steps=20000)");
    };
    let keys: Vec<&str> = path.trim().split('.').map(str::trim).collect();
    if keys.iter().any(|k| k.is_empty()) {
        bail!("--set {assignment}: `{path}` is not a dotted field name such as rollout.env.horizon");
    }
    let value = toml::from_str::<toml::Table>(&format!("v = {text}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(text.to_string()));
    let (last, sections) = keys.split_last().expect("split gives at least one key");
    let mut here = table;
    for (depth, key) in sections.iter().enumerate() {
        let entry = here.entry(key.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        here = match entry {
            toml::Value::Table(t) => t,
            _ => bail!("--set {assignment}: `{}` is a value, not a section", keys[..=depth].join(".")),
        };
    }
    here.insert(last.to_string(), value);
    Ok(())
}

/// Replay memory a run may ask for: far above any profile that fits this kind of machine,
/// far below what would only fail hours into a run.
const MAX_REPLAY_BYTES: u64 = 16 << 30;

/// Rules that tie fields together or would only fail once instances run; each message names
/// the section, the field and the rule.
fn cross_field_rules(p: &Profile) -> Result<(), String> {
    let pre = &p.preprocess;
    let rate = pre.resample.unwrap_or(p.synthetic.sfreq);
    if !(rate.is_finite() && rate > 0.0) {
        return Err(format!("[preprocess] resample must be a positive rate in Hz, got {rate}"));
    }
    if let Some(l) = pre.l_freq
        && !(l.is_finite() && l >= 0.0)
    {
        return Err(format!("[preprocess] l_freq must be >= 0 Hz, got {l}"));
    }
    if let Some(h) = pre.h_freq {
        if !(h.is_finite() && h > 0.0 && h < rate / 2.0) {
            return Err(format!("[preprocess] h_freq must lie in (0, resample / 2 = {}) Hz, got {h}", rate / 2.0));
        }
        if let Some(l) = pre.l_freq
            && l >= h
        {
            return Err(format!("[preprocess] l_freq ({l} Hz) must be below h_freq ({h} Hz)"));
        }
    }
    if !(pre.tmin.is_finite() && pre.tmax.is_finite() && pre.tmin < pre.tmax) {
        return Err(format!("[preprocess] tmin ({}) must be below tmax ({})", pre.tmin, pre.tmax));
    }
    if p.grid.alphas.is_empty() {
        return Err(
            "[grid] alphas must list at least one RLIHF weight (the report compares them with sparse RL)".into()
        );
    }
    if !p.grid.alphas.contains(&p.report.fig3_alpha) {
        return Err(format!(
            "[report] fig3_alpha = {} is not in [grid] alphas {:?}",
            p.report.fig3_alpha, p.grid.alphas
        ));
    }
    if !p.report.return_threshold.is_finite() {
        return Err(format!("[report] return_threshold must be finite, got {}", p.report.return_threshold));
    }
    replay_fits(&p.rollout)?;
    steps_fit(&p.rollout)
}

/// Settings that run but would not measure what their names say, one message each (section,
/// field, why, what to set); the commands that read a profile print them as warnings.
pub fn warnings(p: &Profile) -> Vec<String> {
    let env = &p.rollout.env;
    // In f32, as the environment pays it: 0.1 x 100 is 10 there, and `lift`'s threshold is 10.
    let reaching_pays = env.reach_reward * env.horizon as f32;
    let mut found = Vec::new();
    if env.task == robot::Task::LiftPlace && p.report.return_threshold < f64::from(reaching_pays) {
        found.push(format!(
            "[report] return_threshold = {} is below what reaching alone pays in an episode \
             ([rollout.env] reach_reward {} x horizon {} = {reaching_pays}): the learning-speed \
             rows would time reaching the cube, not holding it; set it to at least {reaching_pays}",
            p.report.return_threshold, env.reach_reward, env.horizon
        ));
    }
    found
}

/// Steps of one run above which a profile is refused: the run's log grows with every step.
const MAX_TOTAL_STEPS: usize = 100_000_000;
/// Order of magnitude of a rollout log's bytes per step (steps, evaluations, the scene
/// transforms), for the message.
const LOG_BYTES_PER_STEP: f64 = 100.0;

/// A run of more steps than anyone could wait for or store is a typo: say what it would need.
fn steps_fit(r: &agent::rollout::RolloutConfig) -> Result<(), String> {
    if r.total_steps <= MAX_TOTAL_STEPS {
        return Ok(());
    }
    Err(format!(
        "[rollout] total_steps = {} is above the limit of {MAX_TOTAL_STEPS}: one run would write about {:.0} GB of log \
         and, at a few hundred steps per second, take about {:.0} days",
        r.total_steps,
        r.total_steps as f64 * LOG_BYTES_PER_STEP / 1e9,
        r.total_steps as f64 / 300.0 / 86_400.0
    ))
}

/// The replay buffer of one run must fit in memory: a run that cannot allocate it would fail
/// only when it gets there. A transition is obs, action, reward and next obs in f32 and a
/// one-byte done flag (`agent::replay`), counted here as 4 bytes: a slight overestimate.
fn replay_fits(r: &agent::rollout::RolloutConfig) -> Result<(), String> {
    let per_transition = (2 * robot::obs::OBS_DIM + r.controller.action_dim() + 2) as u64 * 4;
    let transitions = r.sac.buffer_size.min(r.total_steps) as u64;
    let bytes = transitions.saturating_mul(per_transition);
    if bytes > MAX_REPLAY_BYTES {
        return Err(format!(
            "[rollout] total_steps = {} with [rollout.sac] buffer_size = {} needs a {:.1} GiB replay buffer per run, above the {} GiB limit: lower buffer_size",
            r.total_steps,
            r.sac.buffer_size,
            bytes as f64 / (1u64 << 30) as f64,
            MAX_REPLAY_BYTES >> 30
        ));
    }
    Ok(())
}

/// `[rollout.env] layout` names a scene: a shipped one (`robot::layout::BUILT_IN`) or a TOML
/// file, relative to the profile's folder. The scene itself replaces the name before the
/// profile is read, so the key holds the scene, not its file name. Without the key, the
/// task's shipped scene. Returns where the scene came from.
fn resolve_layout(table: &mut toml::Table, profile_path: &Path) -> Result<String> {
    let env = table
        .entry("rollout")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()))
        .as_table_mut()
        .and_then(|r| r.entry("env").or_insert_with(|| toml::Value::Table(toml::Table::new())).as_table_mut());
    let Some(env) = env else { return Ok(String::new()) };
    let (layout, source) = match env.get("layout") {
        None => {
            let task = match env.get("task").and_then(|t| t.as_str()) {
                Some(name) => name
                    .parse::<robot::Task>()
                    .map_err(|e| anyhow::anyhow!("{}: [rollout.env] task: {e}", profile_path.display()))?,
                None => robot::EnvConfig::default().task,
            };
            (robot::Layout::for_task(task), format!("the shipped scene of {task}"))
        }
        Some(toml::Value::String(name)) => load_layout(name, profile_path)?,
        Some(_) => return Ok("inline [rollout.env.layout]".into()),
    };
    let value = toml::Value::try_from(&layout).context("layout to TOML")?;
    env.insert("layout".into(), value);
    Ok(source)
}

fn load_layout(name: &str, profile_path: &Path) -> Result<(robot::Layout, String)> {
    if let Some(layout) = robot::Layout::built_in(name) {
        return Ok((layout, format!("{name} (built in)")));
    }
    let file = profile_path.parent().unwrap_or(Path::new(".")).join(name);
    if !file.exists() {
        let names: Vec<&str> = robot::layout::BUILT_IN.iter().map(|(n, _, _)| *n).collect();
        bail!(
            "{}: [rollout.env] layout = {name:?}: not a built-in layout ({}) and no file {}",
            profile_path.display(),
            names.join(", "),
            file.display()
        );
    }
    let layout = robot::Layout::from_toml_path(&file)
        .map_err(|e| anyhow::anyhow!("{}: [rollout.env] layout: {e}", profile_path.display()))?;
    Ok((layout, file.display().to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_built_in_profile_parses() {
        for (name, _) in BUILT_IN {
            let (profile, _) = load(name, &[]).unwrap();
            assert_eq!(&profile.name, name);
        }
    }

    #[test]
    fn built_in_profiles_warn_of_nothing() {
        for (name, _) in BUILT_IN {
            let (profile, _) = load(name, &[]).unwrap();
            assert_eq!(warnings(&profile), Vec::<String>::new(), "{name}");
        }
    }

    #[test]
    fn a_return_threshold_that_reaching_alone_pays_is_warned_of() {
        let staged = ["rollout.env.reach_reward=0.1", "rollout.env.grasp_reward=0.35"].map(String::from);
        let (profile, _) = load("paper", &staged).unwrap();
        let found = warnings(&profile);
        assert!(
            found.len() == 1 && found[0].contains("return_threshold") && found[0].contains("at least 50"),
            "{found:?}"
        );
        let raise = "report.return_threshold=50".to_string();
        let (raised, _) = load("paper", &[staged.as_slice(), &[raise]].concat()).unwrap();
        assert!(warnings(&raised).is_empty());
    }

    #[test]
    fn unknown_field_is_an_error_naming_file_and_field() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.toml");
        std::fs::write(&path, "name = \"x\"\ndescription = \"\"\n[preprocess]\nl_freqq = 2.0\n").unwrap();
        let err = load(path.to_str().unwrap(), &[]).unwrap_err().to_string();
        assert!(err.contains("bad.toml") && err.contains("l_freqq"), "{err}");
    }

    #[test]
    fn out_of_range_values_are_errors_naming_the_section() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("big.toml");
        std::fs::write(&path, "name = \"x\"\ndescription = \"\"\n[decoder]\nbatch_size = 0\n").unwrap();
        let err = load(path.to_str().unwrap(), &[]).unwrap_err().to_string();
        assert!(err.contains("big.toml") && err.contains("[decoder]") && err.contains("batch_size"), "{err}");
    }

    /// Malformed profiles, each refused at load time with a message naming its field.
    #[test]
    fn malformed_profiles_are_refused_naming_the_field() {
        let cases: &[(&str, &str)] = &[
            ("[preprocess]\nl_freq = 30.0\nh_freq = 20.0\n", "l_freq"),
            ("[preprocess]\nresample = 0.0\n", "resample"),
            ("[preprocess]\nresample = -128.0\n", "resample"),
            ("[preprocess]\nh_freq = 64.0\nresample = 128.0\n", "h_freq"),
            ("[preprocess]\nh_freq = -1.0\n", "h_freq"),
            ("[preprocess]\nl_freq = -0.5\n", "l_freq"),
            ("[preprocess]\ntmin = 1.0\ntmax = 0.5\n", "tmin"),
            ("[grid]\nalphas = []\n", "alphas"),
            ("[grid]\nalphas = [0.0]\n", "alphas"),
            ("[grid]\nseeds = []\n", "seeds"),
            ("[grid]\nseeds = [1, 1]\n", "seed 1"),
            ("[grid]\nall_subjects_at = [0.7]\n", "all_subjects_at"),
            ("[report]\nfig3_alpha = 0.7\n", "fig3_alpha"),
            ("[rollout]\ntotal_steps = 99999999999999\n[rollout.sac]\nbuffer_size = 99999999999999\n", "buffer_size"),
            ("[rollout]\ntotal_steps = 0\n", "total_steps"),
            ("[rollout]\ntotal_steps = 99999999999999\n", "total_steps = 99999999999999 is above the limit"),
            ("[rollout]\neval_every = 0\n", "eval_every"),
            ("[rollout]\nfeedback_interval = 0\n", "feedback_interval"),
            ("[rollout]\ncontroller = \"osc\"\n", "controller"),
            ("[rollout.env]\ntask = \"lift\"\n", "lift"),
            ("[rollout.env]\nhorizon = 0\n", "horizon"),
            ("[rollout.env]\nlayout = \"no-such-scene\"\n", "no-such-scene"),
            ("[rollout.env]\ncollision_penalty = 0.5\n", "collision_penalty"),
            ("[rollout.env]\nreach_tolerance = -1.0\n", "reach_tolerance"),
            ("[rollout.env]\npath_clearance = -1.0\n", "path_clearance"),
            ("[rollout.env.oracle]\nmin_alignment = 2.0\n", "min_alignment"),
            ("[rollout.env.oracle]\ntolerance = -0.1\n", "tolerance"),
            ("[rollout.env.oracle]\nidle = true\n", "idle"),
            ("[rollout.sac]\nhidden = []\n", "hidden"),
            ("[rollout.sac]\ngamma = 1.5\n", "gamma"),
            ("[rollout.sac]\nbatch_size = 0\n", "batch_size"),
            ("[decoder]\nbatch_size = 0\n", "batch_size"),
            ("[synthetic]\nn_subjects = 13\n", "n_subjects"),
        ];
        let dir = tempfile::tempdir().unwrap();
        for (i, (body, field)) in cases.iter().enumerate() {
            let path = dir.path().join(format!("bad{i}.toml"));
            std::fs::write(&path, format!("name = \"x\"\ndescription = \"\"\n{body}")).unwrap();
            let err = format!("{:#}", load(path.to_str().unwrap(), &[]).unwrap_err());
            assert!(err.contains(&format!("bad{i}.toml")) && err.contains(field), "case {i} ({body:?}): {err}");
        }
    }

    #[test]
    fn missing_profile_lists_the_built_in_ones() {
        let err = load("nope", &[]).unwrap_err().to_string();
        assert!(err.contains("smoke, quick, lift, paper"), "{err}");
    }
}
