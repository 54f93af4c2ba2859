//! Diff of two sets of instances (two stores, or two profiles' graphs on one store): what is
//! only on one side, and for instances with the same identity but different keys, which part of
//! the key differs.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::graph::{Graph, KeyParts};
use crate::hash::Digest;
use crate::plan::{Change, compare_parts};
use crate::store::Store;

/// One side of a diff: identity -> (key, what the key was made of).
pub type InstanceSet = BTreeMap<String, (Digest, KeyParts)>;

pub fn instances_of_graph(graph: &Graph) -> InstanceSet {
    graph.nodes().iter().map(|n| (n.identity.clone(), (n.key, n.parts.clone()))).collect()
}

/// The latest committed instance of each identity in a store.
pub fn instances_of_store(store: &Store) -> crate::error::Result<InstanceSet> {
    Ok(store.latest_by_identity()?.into_iter().map(|(id, m)| (id, (m.key, m.key_parts()))).collect())
}

#[derive(Debug, Serialize, PartialEq)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum DiffEntry {
    OnlyInA {
        identity: String,
        key: String,
    },
    OnlyInB {
        identity: String,
        key: String,
    },
    /// Same identity, different key.
    Changed {
        identity: String,
        key_a: String,
        key_b: String,
        /// Which parts of the key differ: `code`, `params`, `inputs`.
        parts: Vec<&'static str>,
        changes: Vec<Change>,
    },
}

impl DiffEntry {
    pub fn identity(&self) -> &str {
        match self {
            DiffEntry::OnlyInA { identity, .. }
            | DiffEntry::OnlyInB { identity, .. }
            | DiffEntry::Changed { identity, .. } => identity,
        }
    }
}

/// Every difference between `a` and `b`, in identity order. Instances with equal keys are equal
/// and not listed.
pub fn diff(a: &InstanceSet, b: &InstanceSet) -> Vec<DiffEntry> {
    let mut entries = Vec::new();
    for (identity, (key_a, parts_a)) in a {
        match b.get(identity) {
            None => entries.push(DiffEntry::OnlyInA { identity: identity.clone(), key: key_a.to_hex() }),
            Some((key_b, _)) if key_b == key_a => {}
            Some((key_b, parts_b)) => {
                let changes = compare_parts(parts_a, parts_b);
                entries.push(DiffEntry::Changed {
                    identity: identity.clone(),
                    key_a: key_a.to_hex(),
                    key_b: key_b.to_hex(),
                    parts: changed_parts(&changes),
                    changes,
                });
            }
        }
    }
    for (identity, (key_b, _)) in b {
        if !a.contains_key(identity) {
            entries.push(DiffEntry::OnlyInB { identity: identity.clone(), key: key_b.to_hex() });
        }
    }
    entries.sort_by(|x, y| x.identity().cmp(y.identity()));
    entries
}

fn changed_parts(changes: &[Change]) -> Vec<&'static str> {
    let mut parts: Vec<&'static str> = changes
        .iter()
        .map(|c| match c {
            Change::Code { .. } => "code",
            Change::Param { .. } => "params",
            Change::Input { .. } | Change::InputAdded { .. } | Change::InputRemoved { .. } => "inputs",
        })
        .collect();
    parts.dedup();
    parts
}
