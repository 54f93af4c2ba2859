//! `decoder[sXX]`: EEGNet trained leave-one-subject-out. Inputs: the held-out subject's epochs
//! (`heldout`) and every other subject's (`train/sYY`). Outputs: the weights, the training
//! curve, the held-out metrics and the feedback bank (p_error of every held-out epoch), which
//! the RLIHF rollouts draw their human feedback from.

use engine::{CodeVersion, RunContext, Stage, StageFailure};
use serde::{Deserialize, Serialize};

use super::fail;
use super::preprocess::EPOCHS_FILE;

/// Bumped by hand when results change for a reason the sources do not show.
const EXPLICIT_VERSION: u32 = 1;
pub const NAME: &str = "decoder";
pub const HELDOUT_ROLE: &str = "heldout";
pub const TRAIN_ROLE_PREFIX: &str = "train/";

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DecoderInstance {
    pub heldout: String,
    /// Without `threads`, which changes the speed only (the decoder's tests compare the bytes
    /// trained with 1 and 2 threads): the stage takes it from the profile at run time.
    #[serde(serialize_with = "without_threads")]
    pub decoder: decoder::DecoderParams,
}

fn without_threads<S: serde::Serializer>(p: &decoder::DecoderParams, s: S) -> Result<S::Ok, S::Error> {
    let mut value = serde_json::to_value(p).map_err(serde::ser::Error::custom)?;
    if let Some(fields) = value.as_object_mut() {
        fields.remove("threads");
    }
    value.serialize(s)
}

pub struct Decoder {
    /// Worker threads per fold (the profile's `decoder.threads`): not part of any key.
    pub threads: usize,
}

impl Stage for Decoder {
    fn name(&self) -> &str {
        NAME
    }

    fn code_version(&self) -> CodeVersion {
        super::versions::DECODER.code_version(EXPLICIT_VERSION).with_platform(super::simd_platform())
    }

    fn run(&self, ctx: &RunContext) -> Result<(), StageFailure> {
        let mut p: DecoderInstance = ctx.params()?;
        p.decoder.threads = self.threads;
        let read =
            |path: std::path::PathBuf| eeg::preprocess::read_epochs_parquet(&path).map_err(|e| fail(path.display(), e));
        let heldout = read(ctx.input(HELDOUT_ROLE)?.file(EPOCHS_FILE))?;
        let train = ctx
            .inputs_with_prefix(TRAIN_ROLE_PREFIX)
            .map(|(_, input)| read(input.file(EPOCHS_FILE)))
            .collect::<Result<Vec<_>, _>>()?;
        ctx.log(format!(
            "held out {} ({} epochs); training on {} subjects ({} epochs)",
            p.heldout,
            heldout.labels.len(),
            train.len(),
            train.iter().map(|e| e.labels.len()).sum::<usize>()
        ));
        let output = decoder::train_fold(&train, &heldout, &p.decoder, &mut |epoch, max| {
            ctx.progress(epoch as u64, max as u64);
        })
        .map_err(|e| fail(format!("decoder[{}]", p.heldout), e))?;
        for (i, row) in output.curve.iter().enumerate() {
            ctx.log(format!(
                "epoch {:>3}: {row:?} ({:.2} s)",
                i + 1,
                output.epoch_seconds.get(i).copied().unwrap_or(0.0)
            ));
        }
        let m = output.metrics();
        ctx.log(format!(
            "held-out balanced accuracy {:?}, AUC {:?}, best epoch {}",
            m.balanced_accuracy, m.auc, m.best_epoch
        ));
        output.write(ctx.out_dir()).map_err(|e| fail(format!("decoder[{}]", p.heldout), e))?;
        Ok(())
    }
}
