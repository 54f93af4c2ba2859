//! The planner: for each instance of a graph, cached or to run, and why.

use std::collections::BTreeMap;

use serde::Serialize;
use serde_json::Value;

use crate::error::Result;
use crate::graph::{Graph, KeyParts, Node, NodeId};
use crate::hash::canonical_json;
use crate::manifest::Manifest;
use crate::store::Store;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Decision {
    Cached,
    Run,
}

#[derive(Clone, Debug, Serialize)]
pub struct PlanItem {
    #[serde(skip)]
    pub node: NodeId,
    pub stage: String,
    pub identity: String,
    pub key: String,
    pub status: Decision,
    pub reason: String,
    /// Which parts of the key differ from the last committed instance of this identity.
    pub changes: Vec<Change>,
}

/// One difference between an instance's key parts now and in an earlier run of it.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "part", rename_all = "snake_case")]
pub enum Change {
    /// The stage's sources changed (or its explicit version was bumped, or the platform).
    /// `parts` names what changed, where the earlier manifest recorded its parts.
    Code {
        before: String,
        after: String,
        parts: Vec<String>,
    },
    Param {
        name: String,
        before: Value,
        after: Value,
    },
    Input {
        role: String,
        identity: String,
    },
    InputAdded {
        role: String,
    },
    InputRemoved {
        role: String,
    },
}

impl std::fmt::Display for Change {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Change::Code { before, after, parts } if parts.is_empty() => {
                write!(f, "code changed ({before} -> {after})")
            }
            Change::Code { before, after, parts } => {
                write!(f, "code changed ({before} -> {after}): {}", parts.join(", "))
            }
            Change::Param { name, before, after } => {
                write!(f, "parameter {name}: {} -> {}", canonical_json(before), canonical_json(after))
            }
            Change::Input { role, identity } => write!(f, "input {role} ({identity}) changed"),
            Change::InputAdded { role } => write!(f, "new input {role}"),
            Change::InputRemoved { role } => write!(f, "input {role} removed"),
        }
    }
}

/// What differs between the key parts of an instance now and a manifest of an earlier run.
pub fn compare(now: &KeyParts, before: &Manifest) -> Vec<Change> {
    compare_parts(&before.key_parts(), now)
}

/// What differs from `before` to `after`: code, each parameter down to the leaf, each input.
pub fn compare_parts(before: &KeyParts, after: &KeyParts) -> Vec<Change> {
    let mut changes = Vec::new();
    if after.code_version != before.code_version {
        changes.push(Change::Code {
            before: before.code_version.label(),
            after: after.code_version.label(),
            parts: after.code_version.changed_parts(&before.code_version),
        });
    }
    param_changes("", &before.params, &after.params, &mut changes);
    for (role, (identity, key)) in &after.inputs {
        match before.inputs.get(role) {
            None => changes.push(Change::InputAdded { role: role.clone() }),
            Some((_, old)) if old != key => {
                changes.push(Change::Input { role: role.clone(), identity: identity.clone() })
            }
            Some(_) => {}
        }
    }
    for role in before.inputs.keys().filter(|r| !after.inputs.contains_key(*r)) {
        changes.push(Change::InputRemoved { role: role.clone() });
    }
    changes
}

/// Differences down to the leaf, named by dotted path (`filter.l_freq`).
fn param_changes(prefix: &str, before: &Value, after: &Value, out: &mut Vec<Change>) {
    if canonical_json(before) == canonical_json(after) {
        return;
    }
    match (before, after) {
        (Value::Object(b), Value::Object(a)) => {
            let mut names: Vec<&String> = b.keys().chain(a.keys()).collect();
            names.sort();
            names.dedup();
            for name in names {
                let path = if prefix.is_empty() { name.clone() } else { format!("{prefix}.{name}") };
                param_changes(&path, b.get(name).unwrap_or(&Value::Null), a.get(name).unwrap_or(&Value::Null), out);
            }
        }
        _ => out.push(Change::Param {
            name: if prefix.is_empty() { "(all)".to_string() } else { prefix.to_string() },
            before: before.clone(),
            after: after.clone(),
        }),
    }
}

/// Decides, for every instance of `graph`, whether it is cached in `store`, and why not.
pub fn plan(graph: &Graph, store: &Store) -> Result<Vec<PlanItem>> {
    let mut latest: Option<BTreeMap<String, Manifest>> = None;
    let mut items = Vec::with_capacity(graph.len());
    for node in graph.nodes() {
        if store.is_committed(&node.key) {
            let reason = match store.damage(&node.key) {
                None => "cached".to_string(),
                Some(damage) => format!("cached but DAMAGED: {damage} (`make-paper verify` hashes every file)"),
            };
            items.push(item(node, Decision::Cached, reason, Vec::new()));
            continue;
        }
        // Reading every manifest is only needed to explain a rerun, so it waits until one is.
        let latest = match &mut latest {
            Some(map) => map,
            None => latest.insert(store.latest_by_identity()?),
        };
        let (mut reason, changes) = explain(node, latest.get(&node.identity), store);
        if store.has_checkpoint(&node.key) {
            reason = format!("interrupted, continues from its checkpoint ({reason})");
        }
        items.push(item(node, Decision::Run, reason, changes));
    }
    Ok(items)
}

fn item(node: &Node, status: Decision, reason: String, changes: Vec<Change>) -> PlanItem {
    PlanItem {
        node: node.id,
        stage: node.parts.stage.clone(),
        identity: node.identity.clone(),
        key: node.key.to_hex(),
        status,
        reason,
        changes,
    }
}

fn explain(node: &Node, previous: Option<&Manifest>, store: &Store) -> (String, Vec<Change>) {
    if let Some(error) = store.failure(&node.key) {
        let first_line = error.lines().next().unwrap_or("").to_string();
        return (format!("failed last time: {first_line}"), Vec::new());
    }
    let Some(previous) = previous else {
        return ("new: never run in this store".to_string(), Vec::new());
    };
    let changes = compare(&node.parts, previous);
    let reason = if changes.is_empty() {
        "key scheme changed since the last run".to_string()
    } else {
        changes.iter().map(|c| c.to_string()).collect::<Vec<_>>().join("; ")
    };
    (reason, changes)
}
