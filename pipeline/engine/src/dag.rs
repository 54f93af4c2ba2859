//! The stage graph: one node per stage and one edge per (upstream stage, stage, role), with
//! counts, and its drawings. make-paper builds it from its stage declaration (`make-paper dag`).

use serde::Serialize;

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
    /// Upstream before downstream.
    pub stages: Vec<StageNode>,
    pub edges: Vec<StageEdge>,
}

impl StageGraph {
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
