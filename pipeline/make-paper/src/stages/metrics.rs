//! `metrics[run]`: a rollout's MCAP log turned into Parquet tables (episodes, the learning
//! curve on the evaluation grid, the final evaluation, the training scalars) with polars, and
//! a TensorBoard event file of the training scalars.

use engine::{CodeVersion, RunContext, Stage, StageFailure};
use serde::{Deserialize, Serialize};

use super::fail;
use super::rollout::LOG_FILE;

const EXPLICIT_VERSION: u32 = 1;
pub const NAME: &str = "metrics";
pub const ROLLOUT_ROLE: &str = "rollout";

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MetricsInstance {
    /// The rollout's label, for messages (its key is in the input).
    pub run: String,
}

pub struct Metrics;

impl Stage for Metrics {
    fn name(&self) -> &str {
        NAME
    }

    fn code_version(&self) -> CodeVersion {
        super::versions::METRICS.code_version(EXPLICIT_VERSION)
    }

    fn run(&self, ctx: &RunContext) -> Result<(), StageFailure> {
        let p: MetricsInstance = ctx.params()?;
        let path = ctx.input(ROLLOUT_ROLE)?.file(LOG_FILE);
        let log = report::log::read_log(&path).map_err(|e| fail(path.display(), e))?;
        let metrics = report::metrics::from_log(&log, &path).map_err(|e| fail(path.display(), e))?;
        metrics.write(ctx.out_dir()).map_err(|e| fail(format!("metrics[{}]", p.run), e))?;
        let events = ctx.out_dir().join(report::tensorboard::EVENTS_FILE);
        std::fs::write(&events, report::tensorboard::events(&log)).map_err(|e| fail(events.display(), e))?;
        ctx.log(format!(
            "{}: {} training episodes, {} curve points, {} final episodes, {} training-scalar rows",
            p.run,
            metrics.episodes.height(),
            metrics.curve.height(),
            metrics.final_eval.height(),
            metrics.train.height()
        ));
        Ok(())
    }
}
