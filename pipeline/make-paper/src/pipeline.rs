//! The stage graph of the paper, expanded from a profile:
//!
//! ```text
//! dataset[s] -> preprocess[s] -> decoder[heldout = s] (trained on every other subject) -> ...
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
use crate::stages::preprocess::{Preprocess, PreprocessInstance};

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
}

struct Stages {
    dataset: Arc<dyn Stage>,
    preprocess: Arc<dyn Stage>,
    decoder: Arc<dyn Stage>,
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
        decoder: Arc::new(Decoder),
    };
    let datasets = dataset_params(profile, source, store)?;
    let mut graph = Graph::new();
    let mut epochs: Vec<(String, NodeId)> = Vec::new();
    for params in datasets {
        let subject = params.subject().to_string();
        let seeds = match &params {
            DatasetParams::Synthetic { synthetic, .. } => BTreeMap::from([("synthetic".to_string(), synthetic.seed)]),
            DatasetParams::Import { .. } => BTreeMap::new(),
        };
        let raw = add(&mut graph, &stages.dataset, &subject, &params, vec![], seeds)?;
        let pre = PreprocessInstance { subject: subject.clone(), preprocess: profile.preprocess.clone() };
        let node = add(&mut graph, &stages.preprocess, &subject, &pre, vec![("raw", raw)], BTreeMap::new())?;
        epochs.push((subject, node));
    }
    add_decoders(&mut graph, &stages, profile, &epochs)?;
    Ok(Pipeline { graph })
}

/// decoder[s] for each subject s: held out s, trained on all the others.
fn add_decoders(graph: &mut Graph, stages: &Stages, profile: &Profile, epochs: &[(String, NodeId)]) -> Result<Vec<NodeId>> {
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
        DatasetSource::Synthetic => Ok(eeg::synthetic::subject_ids(&profile.synthetic)
            .into_iter()
            .map(|subject| DatasetParams::Synthetic { subject, synthetic: profile.synthetic.clone() })
            .collect()),
        DatasetSource::Directory(dir) => import_params(dir, store),
    }
}

/// Finds `sXX_robot.set` (and its `.fdt`) for each subject in `dir`, hashing by content (with
/// the store's stat cache, so unchanged files are not reread).
fn import_params(dir: &Path, store: &Store) -> Result<Vec<DatasetParams>> {
    let entries = std::fs::read_dir(dir).with_context(|| format!("reading dataset directory {}", dir.display()))?;
    let mut sets: Vec<String> = entries
        .flatten()
        .map(|e| e.file_name().to_string_lossy().to_string())
        .filter(|n| n.len() == "s02_robot.set".len() && n.starts_with('s') && n.ends_with("_robot.set"))
        .collect();
    sets.sort();
    if sets.is_empty() {
        bail!("{}: no sXX_robot.set files (the HRI-ErrP layout: s02_robot.set .. s13_robot.set, each with its .fdt)", dir.display());
    }
    let mut params = Vec::new();
    for set in sets {
        let subject = set[..3].to_string();
        let mut files = vec![set.clone()];
        let fdt = set.replace(".set", ".fdt");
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
        params.push(DatasetParams::Import { subject, files });
    }
    Ok(params)
}
