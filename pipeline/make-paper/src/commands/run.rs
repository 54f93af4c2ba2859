//! `reproduce`, `plan` and `status`.

use anyhow::Result;
use engine::{Decision, Outcome, RunOptions};
use serde::Serialize;

use super::{Session, crate_versions, session};
use crate::render;
use crate::{Global, Selection, exit};

pub fn reproduce(global: &Global, selection: &Selection, jobs: Option<usize>) -> Result<u8> {
    let s = session(global, selection)?;
    let plan = engine::plan(&s.pipeline.graph, &s.store)?;
    let to_run = plan.iter().filter(|p| p.status == Decision::Run).count();
    if !global.quiet {
        eprintln!(
            "profile {} on {}: {} instances, {} cached, {to_run} to run (store {})",
            s.profile_source,
            s.dataset,
            plan.len(),
            plan.len() - to_run,
            s.store.root().display()
        );
    }
    let opts = RunOptions {
        jobs: jobs.unwrap_or_else(|| RunOptions::default().jobs).max(1),
        progress: !global.quiet,
        crate_versions: crate_versions(),
    };
    let report = engine::run_local(&s.pipeline.graph, &plan, &s.store, &opts)?;
    let failures = report.failures();
    if failures.is_empty() {
        if !global.quiet {
            eprintln!("done: {} ran, {} cached", report.ran(), plan.len() - to_run);
        }
        return Ok(exit::OK);
    }
    eprintln!("\n{} of {} instances did not complete:", failures.len(), plan.len());
    for (identity, outcome) in &failures {
        match outcome {
            Outcome::Failed { error, log } => eprintln!("  FAILED  {identity}: {error}\n          log: {}", log.display()),
            Outcome::Skipped { failed_input } => eprintln!("  skipped {identity}: its input {failed_input} failed"),
            _ => {}
        }
    }
    eprintln!("What completed is cached; fix the cause and run `make-paper reproduce` again to resume.");
    Ok(exit::FAILURE)
}

pub fn plan(global: &Global, selection: &Selection, json: bool) -> Result<u8> {
    let s = session(global, selection)?;
    let plan = engine::plan(&s.pipeline.graph, &s.store)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&plan)?);
    } else {
        print!("{}", render::plan(&s.profile.name, &plan));
    }
    Ok(exit::OK)
}

/// One stage's line in `status`.
#[derive(Serialize, Debug, PartialEq)]
pub struct StageStatus {
    pub stage: String,
    pub total: usize,
    pub done: usize,
    pub to_run: usize,
    pub failed: Vec<FailedInstance>,
}

#[derive(Serialize, Debug, PartialEq)]
pub struct FailedInstance {
    pub identity: String,
    pub error: String,
    pub log: String,
}

pub fn status(global: &Global, selection: &Selection, json: bool) -> Result<u8> {
    let s = session(global, selection)?;
    let stages = stage_status(&s)?;
    if json {
        let value = serde_json::json!({
            "profile": s.profile.name,
            "description": s.profile.description,
            "dataset": s.dataset.to_string(),
            "store": s.store.root().display().to_string(),
            "stages": stages,
        });
        println!("{}", serde_json::to_string_pretty(&value)?);
    } else {
        print!("{}", render::status(&s.profile.name, &s.dataset.to_string(), &stages));
    }
    Ok(exit::OK)
}

fn stage_status(s: &Session) -> Result<Vec<StageStatus>> {
    let mut stages: Vec<StageStatus> = Vec::new();
    for node in s.pipeline.graph.nodes() {
        let stage = node.parts.stage.as_str();
        if !stages.iter().any(|l| l.stage == stage) {
            stages.push(StageStatus { stage: stage.to_string(), total: 0, done: 0, to_run: 0, failed: Vec::new() });
        }
        let Some(line) = stages.iter_mut().find(|l| l.stage == stage) else { continue };
        line.total += 1;
        if s.store.is_committed(&node.key) {
            line.done += 1;
        } else if let Some(error) = s.store.failure(&node.key) {
            line.failed.push(FailedInstance {
                identity: node.identity.clone(),
                error: error.lines().next().unwrap_or_default().to_string(),
                log: s.store.failed_dir(&node.key).join("log.txt").display().to_string(),
            });
        } else {
            line.to_run += 1;
        }
    }
    Ok(stages)
}
