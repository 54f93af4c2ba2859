//! The stage graph of the paper, expanded from a profile:
//!
//! ```text
//! dataset[s] -> preprocess[s] -> decoder[heldout = s] (trained on every other subject)
//!     -> rollout[alpha, s, seed] -> metrics[alpha, s, seed] -> report
//!        rollout[sparse, seed]   -> metrics[sparse, seed]   --^
//! ```
//!
//! This is the only place that knows how the stage families fit together.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use engine::{Graph, InstanceSpec, NodeId, Stage, Store};

use crate::profile::Profile;
use crate::stages::dataset::{Dataset, DatasetParams, ImportedFile};
use crate::stages::decoder::{Decoder, DecoderInstance, HELDOUT_ROLE, TRAIN_ROLE_PREFIX};
use crate::stages::metrics::{Metrics, MetricsInstance, ROLLOUT_ROLE};
use crate::stages::preprocess::{Preprocess, PreprocessInstance};
use crate::stages::report::{DECODER_ROLE_PREFIX, RUN_ROLE_PREFIX, Report, ReportInstance};
use crate::stages::rollout::{DECODER_ROLE, Rollout, RolloutInstance};

/// Where the raw EEG comes from.
#[derive(Debug, Clone)]
pub enum DatasetSource {
    /// The built-in synthetic copy of HRI-ErrP, with the profile's `[synthetic]` parameters.
    Synthetic,
    /// A directory holding the real recordings (`sXX_robot.set` + `.fdt`).
    Directory(PathBuf),
}

impl std::fmt::Display for DatasetSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DatasetSource::Synthetic => write!(f, "synthetic HRI-ErrP (built in)"),
            DatasetSource::Directory(d) => write!(f, "{}", d.display()),
        }
    }
}

/// The expanded graph of one profile.
pub struct Pipeline {
    pub graph: Graph,
    /// The report instance, whose outputs `reproduce` copies to the reports directory.
    pub report: NodeId,
}

struct Stages {
    dataset: Arc<dyn Stage>,
    preprocess: Arc<dyn Stage>,
    decoder: Arc<dyn Stage>,
    rollout: Arc<dyn Stage>,
    metrics: Arc<dyn Stage>,
    report: Arc<dyn Stage>,
}

pub fn build(profile: &Profile, source: &DatasetSource, store: &Store) -> Result<Pipeline> {
    let stages = Stages {
        dataset: Arc::new(Dataset {
            import_root: match source {
                DatasetSource::Directory(d) => Some(d.clone()),
                DatasetSource::Synthetic => None,
            },
        }),
        preprocess: Arc::new(Preprocess),
        decoder: Arc::new(Decoder { threads: profile.decoder.threads }),
        rollout: Arc::new(Rollout),
        metrics: Arc::new(Metrics),
        report: Arc::new(Report),
    };
    let datasets = dataset_params(profile, source, store)?;
    let mut graph = Graph::new();
    let mut epochs: Vec<(String, NodeId)> = Vec::new();
    for params in datasets {
        let subject = params.subject().to_string();
        let seeds = match &params {
            DatasetParams::Synthetic { synthetic, .. } => {
                BTreeMap::from([("synthetic".to_string(), synthetic.settings.seed)])
            }
            DatasetParams::Import { .. } => BTreeMap::new(),
        };
        let raw = add(&mut graph, &stages.dataset, &subject, &params, vec![], seeds)?;
        let pre = PreprocessInstance { subject: subject.clone(), preprocess: profile.preprocess.clone() };
        let node = add(&mut graph, &stages.preprocess, &subject, &pre, vec![("raw", raw)], BTreeMap::new())?;
        epochs.push((subject, node));
    }
    let decoders = add_decoders(&mut graph, &stages, profile, &epochs)?;
    let subjects: Vec<(String, NodeId)> = epochs.iter().map(|(s, _)| s.clone()).zip(decoders).collect();
    let runs = add_rollouts(&mut graph, &stages, profile, &subjects)?;
    let report = add_report(&mut graph, &stages, profile, source, &runs, &subjects)?;
    Ok(Pipeline { graph, report })
}

/// rollout[sparse/seedN] once per seed (no subject, no decoder in its key), and
/// rollout[aA/sXX/seedN] for each weight, subject and seed, each followed by its metrics.
fn add_rollouts(
    graph: &mut Graph,
    stages: &Stages,
    profile: &Profile,
    decoders: &[(String, NodeId)],
) -> Result<Vec<(String, NodeId)>> {
    let grid = &profile.grid;
    let chosen: Vec<&(String, NodeId)> = match &grid.subjects {
        None => decoders.iter().collect(),
        Some(list) => list
            .iter()
            .map(|s| {
                decoders
                    .iter()
                    .find(|(d, _)| d == s)
                    .with_context(|| format!("[grid] subject {s} is not in the dataset"))
            })
            .collect::<Result<_>>()?,
    };
    let mut runs = Vec::new();
    for &seed in &grid.seeds {
        let sparse = RolloutInstance { alpha: None, subject: None, seed, rollout: profile.rollout.clone() };
        runs.push(add_run(graph, stages, &sparse, None)?);
    }
    for &alpha in &grid.alphas {
        let subjects: Vec<&(String, NodeId)> =
            if grid.subjects_at(alpha).is_none() { decoders.iter().collect() } else { chosen.clone() };
        for (subject, decoder) in subjects {
            for &seed in &grid.seeds {
                let run = RolloutInstance {
                    alpha: Some(alpha),
                    subject: Some(subject.clone()),
                    seed,
                    rollout: profile.rollout.clone(),
                };
                runs.push(add_run(graph, stages, &run, Some(*decoder))?);
            }
        }
    }
    Ok(runs)
}

fn add_run(
    graph: &mut Graph,
    stages: &Stages,
    run: &RolloutInstance,
    decoder: Option<NodeId>,
) -> Result<(String, NodeId)> {
    let label = run.label();
    let inputs = decoder.map(|d| vec![(DECODER_ROLE, d)]).unwrap_or_default();
    let seeds = BTreeMap::from([("rollout".to_string(), run.seed)]);
    let rollout = add(graph, &stages.rollout, &label, run, inputs, seeds)?;
    let metrics = MetricsInstance { run: label.clone() };
    let node = add(graph, &stages.metrics, &label, &metrics, vec![(ROLLOUT_ROLE, rollout)], BTreeMap::new())?;
    Ok((label, node))
}

fn add_report(
    graph: &mut Graph,
    stages: &Stages,
    profile: &Profile,
    source: &DatasetSource,
    runs: &[(String, NodeId)],
    decoders: &[(String, NodeId)],
) -> Result<NodeId> {
    let params = ReportInstance {
        profile: profile.name.clone(),
        description: profile.description.clone(),
        // Not the directory's path: moving the recordings must not change a key (their
        // contents are in the inputs' keys).
        dataset: match source {
            DatasetSource::Synthetic => source.to_string(),
            DatasetSource::Directory(_) => {
                format!("real HRI-ErrP recordings ({} subjects, hashed by content)", decoders.len())
            }
        },
        task: profile.rollout.env.task.to_string(),
        gamma: profile.rollout.sac.gamma,
        report: profile.report.clone(),
        deviations: crate::deviations::rows(profile, source, decoders.len()),
    };
    let roles: Vec<(String, NodeId)> = runs
        .iter()
        .map(|(label, node)| (format!("{RUN_ROLE_PREFIX}{label}"), *node))
        .chain(decoders.iter().map(|(s, node)| (format!("{DECODER_ROLE_PREFIX}{s}"), *node)))
        .collect();
    let inputs = roles.iter().map(|(r, n)| (r.as_str(), *n)).collect();
    add(graph, &stages.report, &profile.name, &params, inputs, BTreeMap::new())
}

/// decoder[s] for each subject s: held out s, trained on all the others.
fn add_decoders(
    graph: &mut Graph,
    stages: &Stages,
    profile: &Profile,
    epochs: &[(String, NodeId)],
) -> Result<Vec<NodeId>> {
    if epochs.len() < 2 {
        bail!("leave-one-subject-out needs at least 2 subjects, the dataset has {}", epochs.len());
    }
    let mut decoders = Vec::new();
    for (heldout, heldout_node) in epochs {
        let mut inputs = vec![(HELDOUT_ROLE.to_string(), *heldout_node)];
        for (other, node) in epochs.iter().filter(|(s, _)| s != heldout) {
            inputs.push((format!("{TRAIN_ROLE_PREFIX}{other}"), *node));
        }
        let params = DecoderInstance { heldout: heldout.clone(), decoder: profile.decoder.clone() };
        let seeds = BTreeMap::from([("decoder".to_string(), profile.decoder.seed)]);
        let inputs = inputs.iter().map(|(r, n)| (r.as_str(), *n)).collect();
        decoders.push(add(graph, &stages.decoder, heldout, &params, inputs, seeds)?);
    }
    Ok(decoders)
}

fn add(
    graph: &mut Graph,
    stage: &Arc<dyn Stage>,
    label: &str,
    params: &impl serde::Serialize,
    inputs: Vec<(&str, NodeId)>,
    seeds: BTreeMap<String, u64>,
) -> Result<NodeId> {
    let params = serde_json::to_value(params).with_context(|| format!("parameters of {}[{label}]", stage.name()))?;
    let spec = InstanceSpec {
        stage: stage.clone(),
        label: label.to_string(),
        params,
        inputs: inputs.into_iter().map(|(r, n)| (r.to_string(), n)).collect(),
        seeds,
    };
    Ok(graph.add(spec)?)
}

fn dataset_params(profile: &Profile, source: &DatasetSource, store: &Store) -> Result<Vec<DatasetParams>> {
    match source {
        DatasetSource::Synthetic => eeg::synthetic::subject_ids(&profile.synthetic)
            .into_iter()
            .map(|subject| {
                let synthetic = profile.synthetic.for_subject(&subject)?;
                Ok(DatasetParams::Synthetic { subject, synthetic })
            })
            .collect(),
        DatasetSource::Directory(dir) => import_params(dir, store),
    }
}

/// The recordings of the HRI-ErrP dataset, one per subject.
const HRI_ERRP_SUBJECTS: [&str; 12] =
    ["s02", "s03", "s04", "s05", "s06", "s07", "s08", "s09", "s10", "s11", "s12", "s13"];

/// Finds `sXX_robot.set` (and its `.fdt`) for each subject in `dir`, names the subjects whose
/// files are missing and refuses files that are not MAT v5 (the format EEGLAB's `.set` is),
/// then hashes by content (with the store's stat cache, so unchanged files are not reread).
fn import_params(dir: &Path, store: &Store) -> Result<Vec<DatasetParams>> {
    std::fs::read_dir(dir).with_context(|| format!("reading dataset directory {}", dir.display()))?;
    let present: Vec<&str> =
        HRI_ERRP_SUBJECTS.iter().copied().filter(|s| dir.join(format!("{s}_robot.set")).is_file()).collect();
    if present.is_empty() {
        bail!(
            "{}: no sXX_robot.set files (the HRI-ErrP layout: s02_robot.set .. s13_robot.set, each with its .fdt)",
            dir.display()
        );
    }
    let missing: Vec<String> =
        HRI_ERRP_SUBJECTS.iter().filter(|s| !present.contains(s)).map(|s| format!("{s}_robot.set")).collect();
    if !missing.is_empty() {
        eprintln!(
            "note: {}: {} of 12 recordings missing ({}); using the {} present",
            dir.display(),
            missing.len(),
            missing.join(", "),
            present.len()
        );
    }
    let mut params = Vec::new();
    for subject in present {
        let set = format!("{subject}_robot.set");
        check_mat_header(&dir.join(&set))?;
        let mut files = vec![set];
        let fdt = format!("{subject}_robot.fdt");
        if dir.join(&fdt).exists() {
            files.push(fdt);
        }
        let files = files
            .into_iter()
            .map(|name| {
                let digest = store.external_digest(&dir.join(&name))?;
                Ok(ImportedFile { name, blake3: digest.to_hex() })
            })
            .collect::<Result<Vec<_>>>()?;
        params.push(DatasetParams::Import { subject: subject.to_string(), files });
    }
    Ok(params)
}

/// A `.set` is a MAT file: its 128-byte header starts with `MATLAB`. Checked before anything
/// runs, so a wrong file is named at once instead of failing its stage later.
fn check_mat_header(path: &Path) -> Result<()> {
    use std::io::Read;
    let mut head = [0u8; 6];
    let mut file = std::fs::File::open(path).with_context(|| format!("{}", path.display()))?;
    if file.read_exact(&mut head).is_err() || &head != b"MATLAB" {
        bail!(
            "{}: not an EEGLAB .set (a MAT file starts with `MATLAB`); is the dataset directory right?",
            path.display()
        );
    }
    Ok(())
}
