//! The stage declaration, `pipeline/make-paper/stages.toml`: one `[[stage]]` per stage, with
//! its inputs by role, its outputs, the profile sections its parameters come from, how its
//! instances are expanded and what its code version covers.
//!
//! make-paper's build script reads it for the code versions ([`Declaration::families`]) and
//! the binary for the graph, so both see one list of stages, checked once by
//! [`Declaration::parse`].

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::Error;

/// The declaration's path, relative to the workspace root.
pub const PATH: &str = "pipeline/make-paper/stages.toml";

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Declaration {
    /// Upstream first: a stage reads only from stages listed before it, so the list is the
    /// order in which the graph is expanded, and a cycle cannot be written.
    #[serde(rename = "stage")]
    pub stages: Vec<Stage>,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Stage {
    pub name: String,
    pub expand: Expand,
    /// Profile sections the parameters hold, each under the section's name
    /// (`preprocess = { ... }`).
    #[serde(default)]
    pub params: Vec<String>,
    /// A map or gather stage's parameter that holds the instance's label (`subject`, `run`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label_param: Option<String>,
    /// A map or gather stage's parameters also hold where the profile's numbers come from:
    /// its name and description, the dataset, the task and the deviations from the paper.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub provenance: bool,
    #[serde(default)]
    pub inputs: Vec<Input>,
    /// The files every instance writes; `{label}` stands for the instance's label.
    pub outputs: Vec<String>,
    #[serde(skip_serializing)]
    pub code: Code,
}

/// How a stage's instances are made from the profile and from its inputs' instances.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Expand {
    /// By make-paper's `pipeline.rs`, from the profile (per subject, per held-out subject, per
    /// grid cell).
    Profile,
    /// One instance per instance of its single input, with that instance's label.
    Map,
    /// One instance over every instance of its inputs, labelled with the profile's name.
    Gather,
}

#[derive(Debug, Clone, PartialEq, Eq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Input {
    /// A role ending in `/` is a prefix: one input per upstream instance, named prefix +
    /// the instance's label (`train/s03`).
    pub role: String,
    /// The upstream stage.
    pub from: String,
}

impl Input {
    pub fn is_prefix(&self) -> bool {
        self.role.ends_with('/')
    }

    /// Whether an instance's input role is this one (or, for a prefix, one of its family).
    pub fn matches(&self, role: &str) -> bool {
        if self.is_prefix() { role.len() > self.role.len() && role.starts_with(&self.role) } else { role == self.role }
    }

    /// The role as a graph's edge names it: `train/` is `train`.
    pub fn label(&self) -> &str {
        self.role.trim_end_matches('/')
    }
}

/// What a stage's code version covers.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Code {
    /// The workspace crates (package names) whose libraries the stage calls.
    #[serde(default)]
    pub crates: Vec<String>,
    /// Modules (`crate::module`) of those crates that the stage never runs, with everything
    /// under them. A module listed here must not be reachable from the stage: its code would
    /// change results without changing the version.
    #[serde(default)]
    pub not_run: Vec<String>,
    /// The stage's adapter, relative to the workspace root.
    pub adapter: String,
    /// Third-party crates the adapter calls itself (the libraries' own come from the lock file).
    #[serde(default)]
    pub adapter_dependencies: Vec<String>,
}

/// One stage's code version inputs, under the name of the constant make-paper reads it from.
#[derive(Debug, Clone)]
pub struct Family {
    /// The stage's name in capitals: `DATASET`.
    pub name: String,
    pub code: Code,
}

impl Declaration {
    /// `PATH` under the workspace root.
    pub fn read(workspace_root: &Path) -> Result<Declaration, Error> {
        let path = crate::normalize(&workspace_root.join(PATH));
        Declaration::parse(&crate::read(&path)?).map_err(|message| Error::Parse { path, message })
    }

    /// Parses and checks a declaration; the error names the stage and what is wrong.
    pub fn parse(text: &str) -> Result<Declaration, String> {
        let declaration: Declaration = toml::from_str(text).map_err(|e| e.to_string())?;
        declaration.check()?;
        Ok(declaration)
    }

    pub fn stage(&self, name: &str) -> Option<&Stage> {
        self.stages.iter().find(|s| s.name == name)
    }

    /// The stages downstream of `name` that are maps of it.
    pub fn maps_of<'a>(&'a self, name: &'a str) -> impl Iterator<Item = &'a Stage> {
        self.stages.iter().filter(move |s| s.expand == Expand::Map && s.inputs[0].from == name)
    }

    pub fn families(&self) -> Vec<Family> {
        self.stages.iter().map(|s| Family { name: s.name.to_uppercase(), code: s.code.clone() }).collect()
    }

    fn check(&self) -> Result<(), String> {
        if self.stages.is_empty() {
            return Err("no [[stage]]".into());
        }
        for (i, stage) in self.stages.iter().enumerate() {
            let name = &stage.name;
            let mut chars = name.chars();
            if !(chars.next().is_some_and(|c| c.is_ascii_lowercase())
                && chars.all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_'))
            {
                return Err(format!("stage {name:?}: a name is lowercase letters, digits and `_`, from a letter"));
            }
            if self.stages[..i].iter().any(|s| s.name == *name) {
                return Err(format!("stage {name}: declared twice"));
            }
            for (j, input) in stage.inputs.iter().enumerate() {
                let role = &input.role;
                if role.is_empty() || role == "/" {
                    return Err(format!("stage {name}: an input has an empty role"));
                }
                if stage.inputs[..j].iter().any(|other| other.role == *role) {
                    return Err(format!("stage {name}: input role {role:?} is declared twice"));
                }
                let from = &input.from;
                if !self.stages[..i].iter().any(|s| s.name == *from) {
                    let later = self.stages[i..].iter().any(|s| s.name == *from);
                    return Err(match later.then(|| self.path(from, name)) {
                        None => format!("stage {name}: input {role:?} comes from {from:?}, which is not declared"),
                        Some(Some(path)) => {
                            format!("stage {name}: a cycle (each reads from the next): {name} -> {}", path.join(" -> "))
                        }
                        Some(None) => format!(
                            "stage {name}: input {role:?} comes from {from}, which is declared after it \
                             (stages are listed upstream first)"
                        ),
                    });
                }
            }
            match stage.expand {
                Expand::Map if stage.inputs.len() != 1 || stage.inputs[0].is_prefix() => {
                    return Err(format!("stage {name}: a map has exactly one input, with a role that is not a prefix"));
                }
                Expand::Gather if stage.inputs.is_empty() || !stage.inputs.iter().all(Input::is_prefix) => {
                    return Err(format!(
                        "stage {name}: a gather reads every instance of its inputs: at least one input, \
                         each role a prefix ending in `/`"
                    ));
                }
                Expand::Profile if stage.label_param.is_some() || stage.provenance => {
                    return Err(format!(
                        "stage {name}: label_param and provenance are for map and gather stages \
                         (pipeline.rs builds a profile stage's parameters)"
                    ));
                }
                _ => {}
            }
            if stage.outputs.is_empty() {
                return Err(format!("stage {name}: no outputs"));
            }
        }
        Ok(())
    }

    /// A path of inputs from `from` back up to `to`, if `from` reads (transitively) from `to`.
    fn path(&self, from: &str, to: &str) -> Option<Vec<String>> {
        fn walk<'a>(d: &'a Declaration, from: &'a str, to: &str, seen: &mut Vec<&'a str>) -> Option<Vec<String>> {
            if from == to {
                return Some(vec![from.to_string()]);
            }
            if seen.contains(&from) {
                return None;
            }
            seen.push(from);
            let rest = d.stage(from)?.inputs.iter().find_map(|input| walk(d, &input.from, to, seen))?;
            Some([from.to_string()].into_iter().chain(rest).collect())
        }
        walk(self, from, to, &mut Vec::new())
    }
}
