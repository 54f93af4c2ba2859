//! The graph of stage instances that a profile expands into, and the key of each instance.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

use serde::Serialize;
use serde_json::Value;

use crate::error::{EngineError, Result};
use crate::hash::{Digest, FieldHasher, canonical_json};
use crate::select::MIN_KEY_PREFIX;
use crate::stage::{CodeVersion, Stage};

/// Index of an instance in its [`Graph`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct NodeId(pub usize);

/// What the application says about one instance before it is added to the graph.
pub struct InstanceSpec {
    pub stage: Arc<dyn Stage>,
    /// What tells this instance apart from its siblings of the same stage, e.g. `s02` or
    /// `alpha=0.3,s02,seed=1`. Empty for a stage with a single instance.
    pub label: String,
    pub params: Value,
    /// Upstream instances by role; roles are sorted, so their order here does not matter.
    pub inputs: Vec<(String, NodeId)>,
    /// The seeds the instance's generators are derived from, recorded in its manifest.
    pub seeds: BTreeMap<String, u64>,
}

/// Everything the key is made of. Kept beside the key so that `why` can say which part changed.
#[derive(Clone, Debug, Serialize)]
pub struct KeyParts {
    pub stage: String,
    pub code_version: CodeVersion,
    pub params: Value,
    /// Role -> (upstream identity, upstream key).
    pub inputs: BTreeMap<String, (String, Digest)>,
}

impl KeyParts {
    /// blake3 over the stage name, the code version, the canonical parameters and the keys of
    /// the inputs. An upstream key stands for everything upstream, so a change anywhere above
    /// an instance changes its key, and a change elsewhere does not.
    pub fn key(&self) -> Digest {
        let mut h = FieldHasher::new("make-paper instance key v2");
        h.field(self.stage.as_bytes())
            .field(self.code_version.source.as_bytes())
            .field(&self.code_version.explicit.to_le_bytes())
            .field(self.code_version.platform.as_bytes())
            .field(canonical_json(&self.params).as_bytes());
        for (role, (_, key)) in &self.inputs {
            h.field(role.as_bytes()).field(key.to_hex().as_bytes());
        }
        h.finish()
    }
}

/// One instance in the graph, with its key computed.
pub struct Node {
    pub id: NodeId,
    pub stage: Arc<dyn Stage>,
    pub identity: String,
    pub parts: KeyParts,
    pub key: Digest,
    pub inputs: BTreeMap<String, NodeId>,
    pub seeds: BTreeMap<String, u64>,
}

/// A DAG of instances in insertion order, which is a topological order: an input must be added
/// before the instances that read it.
#[derive(Default)]
pub struct Graph {
    nodes: Vec<Node>,
    by_identity: HashMap<String, NodeId>,
}

pub fn identity_of(stage: &str, label: &str) -> String {
    if label.is_empty() { stage.to_string() } else { format!("{stage}[{label}]") }
}

impl Graph {
    pub fn new() -> Graph {
        Graph::default()
    }

    pub fn add(&mut self, spec: InstanceSpec) -> Result<NodeId> {
        let identity = identity_of(spec.stage.name(), &spec.label);
        if self.by_identity.contains_key(&identity) {
            return Err(EngineError::DuplicateIdentity { identity });
        }
        let mut inputs = BTreeMap::new();
        let mut input_parts = BTreeMap::new();
        for (role, id) in spec.inputs {
            let upstream = self
                .nodes
                .get(id.0)
                .ok_or_else(|| EngineError::UnknownInput { identity: identity.clone(), role: role.clone() })?;
            input_parts.insert(role.clone(), (upstream.identity.clone(), upstream.key));
            inputs.insert(role, id);
        }
        let parts = KeyParts {
            stage: spec.stage.name().to_string(),
            code_version: spec.stage.code_version(),
            params: spec.params,
            inputs: input_parts,
        };
        let id = NodeId(self.nodes.len());
        let key = parts.key();
        self.by_identity.insert(identity.clone(), id);
        self.nodes.push(Node { id, stage: spec.stage, identity, parts, key, inputs, seeds: spec.seeds });
        Ok(id)
    }

    pub fn nodes(&self) -> &[Node] {
        &self.nodes
    }

    pub fn node(&self, id: NodeId) -> &Node {
        &self.nodes[id.0]
    }

    pub fn len(&self) -> usize {
        self.nodes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    pub fn by_identity(&self, identity: &str) -> Option<&Node> {
        self.by_identity.get(identity).map(|id| &self.nodes[id.0])
    }

    /// Finds an instance by exact identity, by key prefix (at least [`MIN_KEY_PREFIX`] hex digits), or by stage
    /// name when the stage has a single instance.
    pub fn find(&self, query: &str) -> Result<&Node> {
        if let Some(node) = self.by_identity(query) {
            return Ok(node);
        }
        let hex = !query.is_empty() && query.chars().all(|c| c.is_ascii_hexdigit());
        let mut matches: Vec<&Node> = if hex && query.len() >= MIN_KEY_PREFIX {
            self.nodes.iter().filter(|n| n.key.to_hex().starts_with(&query.to_ascii_lowercase())).collect()
        } else {
            self.nodes.iter().filter(|n| n.parts.stage == query).collect()
        };
        match matches.len() {
            1 => Ok(matches.remove(0)),
            0 => Err(EngineError::NotFound { query: query.to_string(), hint: self.not_found_hint(query, hex) }),
            _ => Err(EngineError::Ambiguous {
                query: query.to_string(),
                candidates: matches.iter().take(5).map(|n| n.identity.as_str()).collect::<Vec<_>>().join(", "),
            }),
        }
    }

    /// What to tell a user whose query matched nothing: the shortest key prefix, or the
    /// identities nearest to what they typed.
    fn not_found_hint(&self, query: &str, hex: bool) -> String {
        if hex && query.len() < MIN_KEY_PREFIX {
            return format!(" (a key prefix needs at least {MIN_KEY_PREFIX} hex digits)");
        }
        let closest = crate::select::closest(self, query);
        let listing = format!("`make-paper plan` lists its {} instances", self.nodes.len());
        if closest.is_empty() {
            format!(" in this profile ({listing})")
        } else {
            format!(" in this profile; did you mean {}? ({listing})", closest.join(", "))
        }
    }

    /// `roots` and every instance they read, directly or through others, in topological order:
    /// what must exist before the roots can run. An id from another graph is an error.
    pub fn upstream_closure(&self, roots: &[NodeId]) -> Result<Vec<NodeId>> {
        let mut needed = vec![false; self.nodes.len()];
        for root in roots {
            let slot = needed.get_mut(root.0).ok_or(EngineError::NoSuchNode { id: root.0, len: self.nodes.len() })?;
            *slot = true;
        }
        // Inputs are added before their readers, so one pass from the end reaches everything.
        for node in self.nodes.iter().rev() {
            if needed[node.id.0] {
                for input in node.inputs.values() {
                    needed[input.0] = true;
                }
            }
        }
        Ok(self.nodes.iter().filter(|n| needed[n.id.0]).map(|n| n.id).collect())
    }

    /// A graph of `roots` and their upstream closure alone, with the same identities, key parts
    /// and keys: planned and executed as any graph, it runs only what the roots need, and what
    /// it commits is what a run of the whole graph would have committed.
    pub fn needed_by(&self, roots: &[NodeId]) -> Result<Graph> {
        let mut renumbered: Vec<Option<NodeId>> = vec![None; self.nodes.len()];
        let mut graph = Graph::new();
        for old in self.upstream_closure(roots)? {
            let node = &self.nodes[old.0];
            let inputs = node
                .inputs
                .iter()
                .map(|(role, input)| {
                    let id = renumbered[input.0].ok_or_else(|| EngineError::UnknownInput {
                        identity: node.identity.clone(),
                        role: role.clone(),
                    })?;
                    Ok((role.clone(), id))
                })
                .collect::<Result<BTreeMap<_, _>>>()?;
            let id = NodeId(graph.nodes.len());
            renumbered[old.0] = Some(id);
            graph.by_identity.insert(node.identity.clone(), id);
            graph.nodes.push(Node {
                id,
                stage: node.stage.clone(),
                identity: node.identity.clone(),
                parts: node.parts.clone(),
                key: node.key,
                inputs,
                seeds: node.seeds.clone(),
            });
        }
        Ok(graph)
    }

    /// The instances that read `id`, directly or through others, in topological order.
    pub fn downstream_of(&self, id: NodeId) -> Vec<NodeId> {
        let mut reached = vec![false; self.nodes.len()];
        reached[id.0] = true;
        let mut out = Vec::new();
        for node in &self.nodes[id.0 + 1..] {
            if node.inputs.values().any(|i| reached[i.0]) {
                reached[node.id.0] = true;
                out.push(node.id);
            }
        }
        out
    }
}
