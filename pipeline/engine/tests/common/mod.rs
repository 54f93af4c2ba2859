//! Small test-only stages: they write what they were given, so a test can see what ran.

use std::fs::OpenOptions;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use engine::{CodeVersion, Graph, InstanceSpec, NodeId, RunContext, Stage, StageFailure};
use serde_json::{Value, json};

/// What a [`Echo`] does besides writing its output.
#[derive(Clone)]
pub enum Behaviour {
    Normal,
    Fail,
    Panic,
    /// Writes part of its output, then sleeps (so a test can kill the process mid-stage).
    Hang,
}

/// Writes `out.txt` = its parameters and the contents of its inputs, and appends its identity to
/// a journal file outside the store (to count executions across processes).
pub struct Echo {
    pub name: String,
    pub version: String,
    pub behaviour: Behaviour,
    pub journal: Option<PathBuf>,
}

impl Stage for Echo {
    fn name(&self) -> &str {
        &self.name
    }
    fn code_version(&self) -> CodeVersion {
        CodeVersion::new(&self.version, 1)
    }
    fn run(&self, ctx: &RunContext) -> Result<(), StageFailure> {
        let params: Value = ctx.params()?;
        let mut text = format!("{} {}\n", ctx.identity(), engine::canonical_json(&params));
        for (role, input) in ctx.inputs_with_prefix("") {
            text.push_str(&format!("{role}: {}", std::fs::read_to_string(input.file("out.txt"))?));
        }
        if let Some(journal) = &self.journal {
            // One write of the whole line: `writeln!` may issue the text and the newline as two
            // writes, and two processes appending at once would then interleave them.
            let mut f = OpenOptions::new().create(true).append(true).open(journal)?;
            f.write_all(format!("{}\n", ctx.identity()).as_bytes())?;
        }
        ctx.log(format!("writing {} bytes", text.len()));
        match self.behaviour {
            Behaviour::Normal => {}
            Behaviour::Fail => return Err(format!("{} was told to fail", ctx.identity()).into()),
            Behaviour::Panic => panic!("{} was told to panic", ctx.identity()),
            Behaviour::Hang => {
                std::fs::write(ctx.out_dir().join("partial.txt"), "half")?;
                std::thread::sleep(std::time::Duration::from_secs(600));
            }
        }
        std::fs::write(ctx.out_dir().join("out.txt"), text)?;
        Ok(())
    }
}

pub fn echo(name: &str) -> Arc<dyn Stage> {
    Arc::new(Echo { name: name.into(), version: "v1".into(), behaviour: Behaviour::Normal, journal: None })
}

pub fn spec(stage: &Arc<dyn Stage>, label: &str, params: Value, inputs: Vec<(&str, NodeId)>) -> InstanceSpec {
    InstanceSpec {
        stage: stage.clone(),
        label: label.into(),
        params,
        inputs: inputs.into_iter().map(|(r, n)| (r.to_string(), n)).collect(),
        seeds: Default::default(),
    }
}

/// source -> a[x], a[y] -> b (reads both): a diamond small enough to reason about.
pub fn diamond(source: Arc<dyn Stage>, a: Arc<dyn Stage>, b: Arc<dyn Stage>, seed: u64) -> Graph {
    let mut g = Graph::new();
    let s = g.add(spec(&source, "", json!({"seed": seed}), vec![])).unwrap();
    let x = g.add(spec(&a, "x", json!({"which": "x"}), vec![("src", s)])).unwrap();
    let y = g.add(spec(&a, "y", json!({"which": "y"}), vec![("src", s)])).unwrap();
    g.add(spec(&b, "", json!({}), vec![("left", x), ("right", y)])).unwrap();
    g
}

pub fn journal_lines(path: &Path) -> Vec<String> {
    std::fs::read_to_string(path).unwrap_or_default().lines().map(str::to_string).collect()
}
