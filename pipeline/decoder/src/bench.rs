//! `make-paper bench eegnet`: the speed of EEGNet-8,2 training and inference on seeded random
//! epochs of the decoder's shape. The training epoch is [`crate::train`]'s own (shuffle,
//! batches through `train_step` with the default dropout, learning rate and batch size), so
//! the figure is what a LOSO fold spends per epoch.

use std::time::Instant;

use crate::model::{EegNet, EegNetConfig};
use crate::train::{Adam, Pool, balanced_class_weights, rng, run_epoch};
use crate::{DecoderError, DecoderParams};
use rand::RngExt;

/// The decoder's input: 27 electrodes, 1 s at 128 Hz.
const CHANNELS: usize = 27;
const TIMES: usize = 128;
const SFREQ: f64 = 128.0;
/// Epochs in the validation pass that follows a training epoch (untimed).
const VALIDATION: usize = 256;

/// One measurement of [`bench_eegnet`].
#[derive(Debug, Clone, serde::Serialize)]
pub struct EegNetBench {
    pub epochs: usize,
    pub batch_size: usize,
    pub threads: usize,
    /// Seconds of one training pass over all epochs (forward, backward, Adam, max-norm,
    /// batch-norm statistics), the validation forward excluded.
    pub train_epoch_s: f64,
    pub inference_epochs_per_s: f64,
}

/// One training epoch over `epochs` random epochs (a third of them errors, so the class
/// weights are not 1), then inference over the same epochs, on a pool of `threads` threads.
pub fn bench_eegnet(epochs: usize, batch_size: usize, threads: usize) -> Result<EegNetBench, DecoderError> {
    let p = DecoderParams { batch_size, threads, ..DecoderParams::default() };
    p.validate()?;
    if epochs == 0 {
        return Err(DecoderError::Param { name: "epochs", message: "must be >= 1".into() });
    }
    let per = CHANNELS * TIMES;
    let mut data_rng = rng(p.seed, 0);
    let data: Vec<f32> = (0..epochs * per).map(|_| data_rng.random_range(-20.0f32..20.0)).collect();
    let labels: Vec<u8> = (0..epochs).map(|i| u8::from(i % 3 == 0)).collect();
    let n_val = VALIDATION.min(epochs);
    let (va_data, va_labels) = (data[..n_val * per].to_vec(), labels[..n_val].to_vec());
    let pool = Pool { data, labels, per };
    let cfg = EegNetConfig::published(CHANNELS, TIMES, SFREQ)?;
    let mut net = EegNet::new(cfg, p.seed)?;
    let mut adam = Adam::new(p.learning_rate, &net.vars());
    let mut order: Vec<usize> = (0..epochs).collect();
    let mut train_rng = rng(p.seed, 1);
    let threads = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| DecoderError::Threads(e.to_string()))?;
    let n_error = pool.labels.iter().filter(|&&l| l == 1).count();
    let cw = balanced_class_weights(epochs - n_error, n_error);
    let (_, train_epoch_s, _, _) = threads.install(|| {
        run_epoch(&mut net, &mut adam, &mut order, &mut train_rng, &pool, &cfg, &cw, &p, &va_data, &va_labels)
    })?;
    let clock = Instant::now();
    let probabilities = threads.install(|| net.predict_error_proba(&pool.data, epochs, 256))?;
    let inference_s = clock.elapsed().as_secs_f64();
    if probabilities.len() != epochs {
        return Err(DecoderError::Data(format!("inference gave {} values for {epochs} epochs", probabilities.len())));
    }
    let inference_epochs_per_s = epochs as f64 / inference_s;
    Ok(EegNetBench { epochs, batch_size, threads: p.threads, train_epoch_s, inference_epochs_per_s })
}
