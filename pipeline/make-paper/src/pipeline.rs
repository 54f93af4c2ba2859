//! The stage graph of a profile, expanded from the stage declaration (`stages.toml`):
//!
//! ```text
//! dataset[s] -> preprocess[s] -> decoder[heldout = s] (trained on every other subject)
//!     -> rollout[alpha, s, seed] -> metrics[alpha, s, seed] -> report
//!        rollout[sparse, seed]   -> metrics[sparse, seed]   --^
//! ```
//!
//! Stages are expanded in the declaration's order. A `map` or `gather` stage is expanded from
//! its declaration alone; the `profile` stages (dataset, decoder, rollout) by the functions
//! below, from the profile. Every instance's inputs are checked against its stage's declared
//! roles and upstream stages, and its parameters against the type its adapter reads.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use anyhow::{Context, Result, anyhow, bail};
use code_version::declaration::{self, Declaration, Expand};
use engine::dag::{StageEdge, StageNode};
use engine::{Graph, InstanceSpec, NodeId, StageGraph, Store};
use serde::Serialize;
use serde_json::Value;

use crate::profile::Profile;
use crate::stages::dataset::{self, DatasetParams, ImportedFile};
use crate::stages::decoder::{self, DecoderInstance, HELDOUT_ROLE, TRAIN_ROLE_PREFIX};
use crate::stages::rollout::{self, DECODER_ROLE, RolloutInstance};
use crate::stages::{Adapter, report};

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

/// The stage declaration built into the binary, parsed once.
pub fn declaration() -> Result<&'static Declaration> {
    static PARSED: OnceLock<Result<Declaration, String>> = OnceLock::new();
    PARSED
        .get_or_init(|| Declaration::parse(include_str!("../stages.toml")))
        .as_ref()
        .map_err(|e| anyhow!("the stage declaration {}: {e}", declaration::PATH))
}

/// The expanded graph of one profile.
pub struct Pipeline {
    pub graph: Graph,
    /// The report instance, whose outputs `reproduce` copies to the reports directory.
    pub report: NodeId,
}

pub fn build(profile: &Profile, source: &DatasetSource, store: &Store) -> Result<Pipeline> {
    build_from(declaration()?, profile, source, store)
}

fn build_from(
    declaration: &'static Declaration,
    profile: &Profile,
    source: &DatasetSource,
    store: &Store,
) -> Result<Pipeline> {
    let datasets = dataset_params(profile, source, store)?;
    let mut x = Expansion::new(declaration, profile, source, datasets.len())?;
    for stage in &x.declaration.stages {
        match stage.expand {
            // Added with each instance of their input, right after it.
            Expand::Map => {}
            Expand::Gather => x.gather(&stage.name)?,
            Expand::Profile => match stage.name.as_str() {
                dataset::NAME => add_datasets(&mut x, &datasets)?,
                decoder::NAME => add_decoders(&mut x, profile)?,
                rollout::NAME => add_rollouts(&mut x, profile)?,
                other => bail!(
                    "stage {other} is declared with `expand = \"profile\"`, but pipeline.rs has no expansion for it"
                ),
            },
        }
    }
    let report = match x.instances.get(report::NAME).map(Vec::as_slice) {
        Some([(_, node)]) => *node,
        _ => bail!("the graph has no single {} instance (see {})", report::NAME, declaration::PATH),
    };
    Ok(Pipeline { graph: x.graph, report })
}

/// A graph being expanded, with each stage's instances so far, as (label, node).
struct Expansion {
    declaration: &'static Declaration,
    adapters: BTreeMap<String, Adapter>,
    /// The profile's name: a gather instance's label.
    name: String,
    /// The profile, as JSON: the sections that map and gather stages' parameters hold.
    profile: Value,
    /// What a stage with `provenance = true` holds besides its sections.
    provenance: serde_json::Map<String, Value>,
    graph: Graph,
    instances: BTreeMap<String, Vec<(String, NodeId)>>,
}

/// Where a profile's numbers come from, for a report: the profile, the data, the task, and
/// the discount that bounds what an honest critic estimates.
#[derive(Serialize)]
struct Provenance {
    profile: String,
    description: String,
    dataset: String,
    task: String,
    gamma: f64,
    /// Left out when empty, so a profile that declares none keeps its store keys.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    deviations: Vec<::report::Deviation>,
}

impl Expansion {
    fn new(
        declaration: &'static Declaration,
        profile: &Profile,
        source: &DatasetSource,
        subjects: usize,
    ) -> Result<Expansion> {
        let mut adapters = BTreeMap::new();
        for adapter in crate::stages::adapters(profile, source) {
            let name = adapter.stage.name().to_string();
            if declaration.stage(&name).is_none() {
                bail!("stage {name} has an adapter (src/stages/mod.rs) but no entry in {}", declaration::PATH);
            }
            adapters.insert(name, adapter);
        }
        let profile_json = serde_json::to_value(profile).context("the profile as parameters")?;
        for stage in &declaration.stages {
            if !adapters.contains_key(&stage.name) {
                bail!(
                    "stage {} is declared in {} but has no adapter in src/stages/mod.rs",
                    stage.name,
                    declaration::PATH
                );
            }
            if let Some(section) = stage.params.iter().find(|s| profile_json.get(s.as_str()).is_none()) {
                bail!("stage {}: params names the profile section [{section}], which profiles do not have", stage.name);
            }
        }
        let provenance = Provenance {
            profile: profile.name.clone(),
            description: profile.description.clone(),
            // Not the directory's path: moving the recordings must not change a key (their
            // contents are in the inputs' keys).
            dataset: match source {
                DatasetSource::Synthetic => source.to_string(),
                DatasetSource::Directory(_) => {
                    format!("real HRI-ErrP recordings ({subjects} subjects, hashed by content)")
                }
            },
            task: profile.rollout.env.task.to_string(),
            gamma: profile.rollout.sac.gamma,
            deviations: crate::deviations::rows(profile, source, subjects),
        };
        let provenance = serde_json::from_value(serde_json::to_value(provenance)?)?;
        Ok(Expansion {
            declaration,
            adapters,
            name: profile.name.clone(),
            profile: profile_json,
            provenance,
            graph: Graph::new(),
            instances: BTreeMap::new(),
        })
    }

    /// The instances of the stage that `stage`'s declared input `role` comes from.
    fn upstream(&self, stage: &str, role: &str) -> Result<Vec<(String, NodeId)>> {
        let declared = self.declaration.stage(stage).with_context(|| format!("stage {stage} is not declared"))?;
        let input = declared
            .inputs
            .iter()
            .find(|i| i.role == role)
            .with_context(|| format!("stage {stage}: no input {role:?} in {}", declaration::PATH))?;
        Ok(self.instances.get(&input.from).cloned().unwrap_or_default())
    }

    /// One instance over every instance of the stage's inputs, labelled with the profile's name.
    fn gather(&mut self, stage: &str) -> Result<()> {
        let declared = self.declaration.stage(stage).with_context(|| format!("stage {stage} is not declared"))?;
        let mut inputs = Vec::new();
        for input in &declared.inputs {
            for (label, node) in self.instances.get(&input.from).into_iter().flatten() {
                inputs.push((format!("{}{label}", input.role), *node));
            }
        }
        let label = self.name.clone();
        let params = self.declared_params(stage, &label)?;
        self.add(stage, &label, params, inputs, BTreeMap::new())?;
        Ok(())
    }

    /// A map or gather instance's parameters: its label, its profile sections, the provenance.
    fn declared_params(&self, stage: &str, label: &str) -> Result<Value> {
        let declared = self.declaration.stage(stage).with_context(|| format!("stage {stage} is not declared"))?;
        let mut params = serde_json::Map::new();
        let label = declared.label_param.iter().map(|key| (key.clone(), Value::from(label)));
        let sections = declared.params.iter().map(|s| (s.clone(), self.profile[s.as_str()].clone()));
        let provenance = self.provenance.clone().into_iter().filter(|_| declared.provenance);
        for (key, value) in label.chain(sections).chain(provenance) {
            if params.insert(key.clone(), value).is_some() {
                bail!("stage {stage}: parameter {key:?} is given twice (label_param, params, provenance)");
            }
        }
        Ok(Value::Object(params))
    }

    /// Adds one instance, checked against the declaration, then the instances of the stages
    /// that map it.
    fn add(
        &mut self,
        stage: &str,
        label: &str,
        params: Value,
        inputs: Vec<(String, NodeId)>,
        seeds: BTreeMap<String, u64>,
    ) -> Result<NodeId> {
        let declaration = self.declaration;
        let declared = declaration.stage(stage).with_context(|| format!("stage {stage} is not declared"))?;
        for (role, node) in &inputs {
            let from = &self.graph.node(*node).parts.stage;
            let Some(input) = declared.inputs.iter().find(|i| i.matches(role)) else {
                let roles: Vec<&str> = declared.inputs.iter().map(|i| i.role.as_str()).collect();
                bail!(
                    "{stage}[{label}]: input role {role:?} is not declared for {stage} in {} (declared: {})",
                    declaration::PATH,
                    roles.join(", ")
                );
            };
            if input.from != *from {
                bail!(
                    "{stage}[{label}]: input {role:?} is a {from} instance, {} says {}",
                    declaration::PATH,
                    input.from
                );
            }
        }
        let adapter = self.adapters.get(stage).with_context(|| format!("stage {stage} has no adapter"))?;
        (adapter.check_params)(&params)
            .with_context(|| format!("the parameters of {stage}[{label}] are not what its adapter reads"))?;
        let spec = InstanceSpec { stage: adapter.stage.clone(), label: label.to_string(), params, inputs, seeds };
        let node = self.graph.add(spec)?;
        self.instances.entry(stage.to_string()).or_default().push((label.to_string(), node));
        for map in declaration.maps_of(stage) {
            let params = self.declared_params(&map.name, label)?;
            self.add(&map.name, label, params, vec![(map.inputs[0].role.clone(), node)], BTreeMap::new())?;
        }
        Ok(node)
    }

    /// [`Expansion::add`] with typed parameters.
    fn add_typed(
        &mut self,
        stage: &str,
        label: &str,
        params: &impl Serialize,
        inputs: Vec<(String, NodeId)>,
        seeds: BTreeMap<String, u64>,
    ) -> Result<NodeId> {
        let params = serde_json::to_value(params).with_context(|| format!("parameters of {stage}[{label}]"))?;
        self.add(stage, label, params, inputs, seeds)
    }
}

/// dataset[s] for each subject of the dataset.
fn add_datasets(x: &mut Expansion, datasets: &[DatasetParams]) -> Result<()> {
    for params in datasets {
        let seeds = match params {
            DatasetParams::Synthetic { synthetic, .. } => {
                BTreeMap::from([("synthetic".to_string(), synthetic.settings.seed)])
            }
            DatasetParams::Import { .. } => BTreeMap::new(),
        };
        x.add_typed(dataset::NAME, params.subject(), params, vec![], seeds)?;
    }
    Ok(())
}

/// decoder[s] for each subject s: held out s, trained on all the others.
fn add_decoders(x: &mut Expansion, profile: &Profile) -> Result<()> {
    let epochs = x.upstream(decoder::NAME, HELDOUT_ROLE)?;
    if epochs.len() < 2 {
        bail!("leave-one-subject-out needs at least 2 subjects, the dataset has {}", epochs.len());
    }
    for (heldout, heldout_node) in &epochs {
        let mut inputs = vec![(HELDOUT_ROLE.to_string(), *heldout_node)];
        for (other, node) in epochs.iter().filter(|(s, _)| s != heldout) {
            inputs.push((format!("{TRAIN_ROLE_PREFIX}{other}"), *node));
        }
        let params = DecoderInstance { heldout: heldout.clone(), decoder: profile.decoder.clone() };
        let seeds = BTreeMap::from([("decoder".to_string(), profile.decoder.seed)]);
        x.add_typed(decoder::NAME, heldout, &params, inputs, seeds)?;
    }
    Ok(())
}

/// rollout[sparse/seedN] once per seed (no subject, no decoder in its key), and
/// rollout[aA/sXX/seedN] for each weight, subject and seed.
fn add_rollouts(x: &mut Expansion, profile: &Profile) -> Result<()> {
    let decoders = x.upstream(rollout::NAME, DECODER_ROLE)?;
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
    for &seed in &grid.seeds {
        let sparse = RolloutInstance { alpha: None, subject: None, seed, rollout: profile.rollout.clone() };
        add_run(x, &sparse, None)?;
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
                add_run(x, &run, Some(*decoder))?;
            }
        }
    }
    Ok(())
}

fn add_run(x: &mut Expansion, run: &RolloutInstance, decoder: Option<NodeId>) -> Result<NodeId> {
    let inputs = decoder.map(|d| vec![(DECODER_ROLE.to_string(), d)]).unwrap_or_default();
    let seeds = BTreeMap::from([("rollout".to_string(), run.seed)]);
    x.add_typed(rollout::NAME, &run.label(), run, inputs, seeds)
}

/// The declared stages with a graph's instance counts, and one edge per declared input with
/// the number of instance inputs it stands for: what `make-paper dag` draws.
pub fn stage_graph(graph: &Graph) -> Result<StageGraph> {
    let declaration = declaration()?;
    fn of<'a>(graph: &'a Graph, stage: &'a str) -> impl Iterator<Item = &'a engine::Node> {
        graph.nodes().iter().filter(move |n| n.parts.stage == stage)
    }
    let stages =
        declaration.stages.iter().map(|s| StageNode { name: s.name.clone(), instances: of(graph, &s.name).count() });
    let mut edges = Vec::new();
    for (to, stage) in declaration.stages.iter().enumerate() {
        for input in &stage.inputs {
            let from = declaration.stages.iter().position(|s| s.name == input.from).unwrap_or_default();
            let count =
                of(graph, &stage.name).map(|n| n.inputs.keys().filter(|role| input.matches(role)).count()).sum();
            edges.push((from, to, input.label().to_string(), count));
        }
    }
    edges.sort();
    let edges = edges
        .into_iter()
        .map(|(from, to, role, count)| StageEdge {
            from: declaration.stages[from].name.clone(),
            to: declaration.stages[to].name.clone(),
            role,
            count,
        })
        .collect();
    Ok(StageGraph { stages: stages.collect(), edges })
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stages::{metrics, preprocess};

    /// A map's or a gather's input roles come from the declaration, and its adapter reads
    /// them by its own names: they must be the same.
    #[test]
    fn the_adapters_read_the_declared_roles() {
        let declared = declaration().unwrap();
        for (stage, role) in [
            (preprocess::NAME, "raw"),
            (decoder::NAME, HELDOUT_ROLE),
            (decoder::NAME, TRAIN_ROLE_PREFIX),
            (rollout::NAME, DECODER_ROLE),
            (metrics::NAME, metrics::ROLLOUT_ROLE),
            (report::NAME, report::RUN_ROLE_PREFIX),
            (report::NAME, report::DECODER_ROLE_PREFIX),
        ] {
            assert!(declared.stage(stage).unwrap().inputs.iter().any(|i| i.role == role), "{stage}: {role}");
        }
    }

    /// The smoke profile's graph under the declaration `edit` makes of stages.toml.
    fn build_edited(edit: impl FnOnce(&str) -> String) -> Result<Pipeline> {
        let text = include_str!("../stages.toml");
        let edited = edit(text);
        assert_ne!(text, edited, "the edit changed nothing");
        let declaration = Box::leak(Box::new(Declaration::parse(&edited).map_err(|e| anyhow!(e))?));
        let (profile, _) = crate::profile::load("smoke", &[])?;
        let store = tempfile::tempdir()?;
        build_from(declaration, &profile, &DatasetSource::Synthetic, &Store::at(store.path()))
    }

    fn error(result: Result<Pipeline>) -> String {
        format!("{:#}", result.err().expect("the edited declaration was accepted"))
    }

    #[test]
    fn an_input_role_the_declaration_does_not_list_is_an_error() {
        let e = error(build_edited(|t| t.replace(r#", { role = "train/", from = "preprocess" }"#, "")));
        assert!(e.contains(r#"decoder[s02]: input role "train/s03" is not declared for decoder"#), "{e}");
        let e = error(build_edited(|t| t.replace(r#"role = "heldout""#, r#"role = "held_out""#)));
        assert!(e.contains(r#"stage decoder: no input "heldout" in pipeline/make-paper/stages.toml"#), "{e}");
    }

    #[test]
    fn a_stage_without_adapter_expansion_or_profile_section_is_an_error() {
        let extra = "\n[[stage]]\nname = \"extra\"\nexpand = \"map\"\ninputs = [{ role = \"in\", from = \"metrics\" }]\n\
                     outputs = [\"o\"]\ncode.crates = [\"report\"]\ncode.adapter = \"x.rs\"\n";
        let e = error(build_edited(|t| format!("{t}{extra}")));
        assert!(e.contains("stage extra is declared in pipeline/make-paper/stages.toml but has no adapter"), "{e}");
        let e = error(build_edited(|t| t.replace("expand = \"map\"\nlabel_param = \"run\"", "expand = \"profile\"")));
        assert!(
            e.contains("stage metrics is declared with `expand = \"profile\"`, but pipeline.rs has no expansion"),
            "{e}"
        );
        let e = error(build_edited(|t| t.replace("params = [\"preprocess\"]", "params = [\"preprocessing\"]")));
        assert!(e.contains("stage preprocess: params names the profile section [preprocessing]"), "{e}");
        let e = error(build_edited(|t| t.replace("label_param = \"subject\"", "label_param = \"preprocess\"")));
        assert!(e.contains("stage preprocess: parameter \"preprocess\" is given twice"), "{e}");
        let e = error(build_edited(|t| t.replace("label_param = \"run\"", "label_param = \"label\"")));
        assert!(e.contains("the parameters of metrics[sparse/seed1] are not what its adapter reads"), "{e}");
    }
}
