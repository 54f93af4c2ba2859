//! The stage graph: the instance graph folded to one node per stage and one edge per
//! (upstream stage, stage, role), with counts. What `make-paper dag` draws.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::graph::Graph;

#[derive(Debug, Serialize, PartialEq)]
pub struct StageNode {
    pub name: String,
    pub instances: usize,
}

#[derive(Debug, Serialize, PartialEq)]
pub struct StageEdge {
    pub from: String,
    pub to: String,
    /// The input role, up to its first `/`: the report's `run/a0.3/s02/seed1` is `run`.
    pub role: String,
    /// Instance-level edges folded into this one.
    pub count: usize,
}

#[derive(Debug, Serialize, PartialEq)]
pub struct StageGraph {
    /// In the order their first instance was added: upstream before downstream.
    pub stages: Vec<StageNode>,
    pub edges: Vec<StageEdge>,
}

impl StageGraph {
    pub fn of(graph: &Graph) -> StageGraph {
        let mut stages: Vec<StageNode> = Vec::new();
        let mut edges: BTreeMap<(usize, usize, String), usize> = BTreeMap::new();
        let position = |name: &str, stages: &mut Vec<StageNode>| match stages.iter().position(|s| s.name == name) {
            Some(i) => i,
            None => {
                stages.push(StageNode { name: name.to_string(), instances: 0 });
                stages.len() - 1
            }
        };
        for node in graph.nodes() {
            let to = position(&node.parts.stage, &mut stages);
            stages[to].instances += 1;
            for (role, input) in &node.inputs {
                let from = position(&graph.node(*input).parts.stage, &mut stages);
                let role = role.split('/').next().unwrap_or(role).to_string();
                *edges.entry((from, to, role)).or_default() += 1;
            }
        }
        let edges = edges
            .into_iter()
            .map(|((from, to, role), count)| StageEdge {
                from: stages[from].name.clone(),
                to: stages[to].name.clone(),
                role,
                count,
            })
            .collect();
        StageGraph { stages, edges }
    }

    /// A Mermaid flowchart (GitHub renders it in Markdown).
    pub fn to_mermaid(&self) -> String {
        let mut out = String::from("flowchart LR\n");
        for s in &self.stages {
            out.push_str(&format!("  {0}[\"{0} x{1}\"]\n", s.name, s.instances));
        }
        for e in &self.edges {
            out.push_str(&format!("  {} -->|\"{} ({})\"| {}\n", e.from, e.role, e.count, e.to));
        }
        out
    }

    /// Graphviz: `make-paper dag --format dot | dot -Tsvg > dag.svg`.
    pub fn to_dot(&self) -> String {
        let mut out = String::from("digraph stages {\n  rankdir=LR;\n  node [shape=box];\n");
        for s in &self.stages {
            out.push_str(&format!("  \"{0}\" [label=\"{0}\\n{1} instances\"];\n", s.name, s.instances));
        }
        for e in &self.edges {
            out.push_str(&format!("  \"{}\" -> \"{}\" [label=\"{} ({})\"];\n", e.from, e.to, e.role, e.count));
        }
        out.push_str("}\n");
        out
    }
}
