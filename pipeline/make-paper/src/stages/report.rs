//! `report`: every run's metrics and every decoder's held-out metrics -> Table I, the
//! figures and REPORT.md. `make-paper reproduce` then copies its outputs to `reports/`.

use engine::{CodeVersion, RunContext, Stage, StageFailure};
use serde::{Deserialize, Serialize};

use super::fail;

const EXPLICIT_VERSION: u32 = 1;
pub const NAME: &str = "report";
pub const RUN_ROLE_PREFIX: &str = "run/";
pub const DECODER_ROLE_PREFIX: &str = "decoder/";

/// The `[report]` section of a profile.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReportParams {
    /// Learning speed: the first timestep whose evaluation return reaches this.
    pub return_threshold: f64,
    /// The RLIHF weight Fig. 3 sets against sparse RL, per subject.
    pub fig3_alpha: f64,
}

impl Default for ReportParams {
    fn default() -> Self {
        ReportParams { return_threshold: 0.5, fig3_alpha: 0.3 }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReportInstance {
    pub profile: String,
    pub description: String,
    pub dataset: String,
    pub task: String,
    /// The rollouts' SAC discount, which bounds what an honest critic estimates.
    pub gamma: f64,
    pub report: ReportParams,
    /// Where the profile's setting departs from the paper's, for REPORT.md's table. Left out
    /// of the parameters when empty, so a profile that declares none keeps its store keys.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub deviations: Vec<report::Deviation>,
}

pub struct Report;

impl Stage for Report {
    fn name(&self) -> &str {
        NAME
    }

    fn code_version(&self) -> CodeVersion {
        super::versions::REPORT.code_version(EXPLICIT_VERSION)
    }

    fn run(&self, ctx: &RunContext) -> Result<(), StageFailure> {
        let p: ReportInstance = ctx.params()?;
        let given: Vec<ReportSource> = ctx
            .inputs_with_prefix("")
            .map(|(role, input)| ReportSource {
                role: role.to_string(),
                identity: input.identity.clone(),
                key: input.key.to_hex(),
                dir: Some(input.dir.clone()),
            })
            .collect();
        let inputs = assemble(&p, &given)?;
        let outputs = report::build(&inputs, ctx.out_dir()).map_err(|e| fail("report", e))?;
        ctx.log(format!("{outputs:?}"));
        Ok(())
    }
}

/// One input of the report: a run's metrics or a decoder's outputs; `dir` is `None` when the
/// instance failed or never ran (the report then names the gap).
pub struct ReportSource {
    pub role: String,
    pub identity: String,
    pub key: String,
    pub dir: Option<std::path::PathBuf>,
}

/// Reads what the report is built from.
pub fn assemble(p: &ReportInstance, given: &[ReportSource]) -> Result<report::ReportInputs, StageFailure> {
    let mut inputs = report::ReportInputs {
        runs: Vec::new(),
        missing_runs: Vec::new(),
        decoders: Vec::new(),
        provenance: report::Provenance {
            profile: p.profile.clone(),
            profile_description: p.description.clone(),
            dataset: p.dataset.clone(),
            task: p.task.clone(),
            keys: Vec::new(),
        },
        options: report::ReportOptions {
            return_threshold: p.report.return_threshold,
            fig3_alpha: p.report.fig3_alpha,
            gamma: p.gamma,
        },
        deviations: p.deviations.clone(),
    };
    for source in given {
        let Some(dir) = &source.dir else {
            inputs.missing_runs.push(source.identity.clone());
            continue;
        };
        if source.role.starts_with(RUN_ROLE_PREFIX) {
            inputs.runs.push(report::metrics::read(dir).map_err(|e| fail(dir.display(), e))?);
        } else if source.role.starts_with(DECODER_ROLE_PREFIX) {
            inputs.decoders.push(read_decoder(&dir.join(decoder::METRICS_FILE))?);
        } else {
            return Err(fail(
                &source.identity,
                format!(
                    "input role {:?} is neither {RUN_ROLE_PREFIX}* nor {DECODER_ROLE_PREFIX}*: \
                     the report does not know what to do with it",
                    source.role
                ),
            ));
        }
        inputs.provenance.keys.push((source.identity.clone(), source.key.clone()));
    }
    Ok(inputs)
}

/// A decoder's `metrics.json`, as the report needs it.
pub fn read_decoder(path: &std::path::Path) -> Result<report::DecoderSummary, StageFailure> {
    let text = std::fs::read_to_string(path).map_err(|e| fail(path.display(), e))?;
    let m: decoder::HeldOutMetrics = serde_json::from_str(&text).map_err(|e| fail(path.display(), e))?;
    Ok(report::DecoderSummary {
        subject: m.subject,
        balanced_accuracy: m.balanced_accuracy,
        auc: m.auc,
        tpr: m.tpr,
        tnr: m.tnr,
        n_epochs: m.n_epochs,
        n_error: m.n_error,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn instance(deviations: Vec<report::Deviation>) -> ReportInstance {
        ReportInstance {
            profile: "p".into(),
            description: "d".into(),
            dataset: "synthetic".into(),
            task: "reach".into(),
            gamma: 0.99,
            report: ReportParams::default(),
            deviations,
        }
    }

    #[test]
    fn no_deviations_leave_the_parameters_as_they_were() {
        let json = serde_json::to_value(instance(Vec::new())).unwrap();
        assert!(json.get("deviations").is_none(), "{json}");
        let back: ReportInstance = serde_json::from_value(json).unwrap();
        assert!(back.deviations.is_empty());
    }

    #[test]
    fn deviations_reach_the_report_inputs() {
        let d = report::Deviation { aspect: "task".into(), paper: "Lift with obstacles".into(), ours: "reach".into() };
        let p = instance(vec![d.clone()]);
        let json = serde_json::to_value(&p).unwrap();
        assert_eq!(json["deviations"][0]["ours"], "reach");
        let inputs = assemble(&serde_json::from_value(json).unwrap(), &[]).unwrap();
        assert_eq!(inputs.deviations, vec![d]);
    }

    #[test]
    fn an_input_role_the_report_does_not_know_is_refused() {
        let dir = std::env::temp_dir();
        let given =
            [ReportSource { role: "extra/x".into(), identity: "extra[x]".into(), key: "k".into(), dir: Some(dir) }];
        let err = assemble(&instance(Vec::new()), &given).unwrap_err().to_string();
        assert!(err.contains("extra[x]") && err.contains("\"extra/x\""), "{err}");
    }
}
