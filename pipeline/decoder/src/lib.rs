//! The ErrP decoder of make-paper: EEGNet-8,2 (Lawhern et al. 2018) in candle, trained
//! leave-one-subject-out, and the feedback bank it produces for the RLIHF agent.
//!
//! # The network
//!
//! As the reference Keras code (arl-eegmodels `EEGNet`), for input (N, 1, C, T):
//!
//! | layer | here | output |
//! |---|---|---|
//! | Conv2D(F1 = 8, (1, 64), 'same', no bias) | [`ops::TemporalConv`] (no input gradient) | (N, 8, C, T) |
//! | BatchNorm (eps 1e-3, momentum 0.99) | [`ops::BatchNorm`] | |
//! | DepthwiseConv2D((C, 1), D = 2, no bias, max-norm 1) | [`ops::ChannelMix`] | (N, 16, 1, T) |
//! | BatchNorm, ELU, AvgPool(1, 4), Dropout | custom op, candle `elu`, `avg_pool2d`, seeded mask | (N, 16, 1, T/4) |
//! | SeparableConv2D(F2 = 16, (1, 16), 'same', no bias) | [`ops::TemporalConv`] then [`ops::ChannelMix`] | (N, 16, 1, T/4) |
//! | BatchNorm, ELU, AvgPool(1, 8), Dropout | | (N, 16, 1, T/32) |
//! | Flatten, Dense(2, max-norm 0.25), softmax | candle `matmul` | (N, 2) |
//!
//! 'same' padding is Keras' (TensorFlow's): `(K - 1) / 2` zeros on the left and the rest on
//! the right (31 / 32 for K = 64, 7 / 8 for K = 16). Max-norm is Keras' `max_norm` (norm of
//! each depthwise filter over the electrodes, of each dense unit over its inputs), applied
//! after every optimiser step. Batch norm normalises with the biased batch variance and keeps
//! Keras' moving averages (`moving = 0.99 moving + 0.01 batch`, biased variance too).
//! Initialisation is Keras' Glorot-uniform with Keras' fans, from a seeded ChaCha8 stream.
//! Adam (lr 1e-3, betas 0.9 / 0.999, epsilon 1e-7 as Keras), class-weighted cross-entropy.
//!
//! # Weights file (`weights.safetensors`)
//!
//! Tensor names and shapes are those of this PyTorch module's `state_dict()`, so
//! `model.load_state_dict(safetensors.torch.load_file(path))` works as is (C = 27, T = 128):
//!
//! ```text
//! class EEGNet(nn.Module):                       # tensor name          shape        dtype
//!     conv_temporal = nn.Conv2d(1, 8, (1, 64), bias=False)       # conv_temporal.weight  [8, 1, 1, 64]
//!     bn1 = nn.BatchNorm2d(8, eps=1e-3, momentum=0.01)           # bn1.weight/bias/running_mean/running_var [8], bn1.num_batches_tracked [] i64
//!     conv_spatial = nn.Conv2d(8, 16, (C, 1), groups=8, bias=False)  # conv_spatial.weight [16, 1, C, 1]
//!     bn2 = nn.BatchNorm2d(16, eps=1e-3, momentum=0.01)          # bn2.* [16]
//!     conv_separable_depth = nn.Conv2d(16, 16, (1, 16), groups=16, bias=False)  # [16, 1, 1, 16]
//!     conv_separable_point = nn.Conv2d(16, 16, 1, bias=False)   # conv_separable_point.weight [16, 16, 1, 1]
//!     bn3 = nn.BatchNorm2d(16, eps=1e-3, momentum=0.01)          # bn3.* [16]
//!     classifier = nn.Linear(16 * (T // 32), 2)                  # classifier.weight [2, 64], classifier.bias [2]
//!     def forward(self, x):                       # x: (N, 1, C, T), microvolts
//!         x = self.bn1(self.conv_temporal(F.pad(x, (31, 32))))
//!         x = F.elu(self.bn2(self.conv_spatial(x)))
//!         x = F.dropout(F.avg_pool2d(x, (1, 4)), 0.25, self.training)
//!         x = self.conv_separable_point(self.conv_separable_depth(F.pad(x, (7, 8))))
//!         x = F.dropout(F.avg_pool2d(F.elu(self.bn3(x)), (1, 8)), 0.25, self.training)
//!         return self.classifier(x.flatten(1))      # logits; softmax[:, 1] is p_error
//! ```
//!
//! `classifier` flattens PyTorch's way (feature = map * (T / 32) + step), not Keras'
//! channels-last way. PyTorch's `running_var` is normally unbiased; ours is Keras' biased one
//! (the difference is a factor n / (n - 1) with n ~ 220,000 per batch: negligible). The file
//! carries one metadata entry, `eegnet`, a JSON object with the sizes.
//!
//! # Speed
//!
//! The temporal conv (forward and weight gradient, two filters per pass sharing the input
//! loads), the depthwise spatial and pointwise convs, the separable conv's depthwise half and
//! the three batch norms are custom ops with AVX2+FMA kernels (`ops`); ELU, pooling, dropout,
//! the dense layer and the loss are stock candle. [`tune_allocator`] keeps the step's
//! megabyte-sized buffers out of fresh `mmap`s. The crate wants `opt-level = 3` (set for
//! `decoder` in the workspace's dev profile). `examples/step.rs` times the pieces,
//! `benches/eegnet.rs` a step and inference, `examples/loso.rs` whole folds.
//!
//! # Determinism
//!
//! Initial weights, the validation split, the shuffling and the dropout masks come from
//! ChaCha8 streams of `seed` (streams 1, 2, 3). All kernels reduce in a fixed order with one
//! partial per sample (or per channel) added in order, so the weights, curve, metrics and bank
//! are byte-identical run to run and do not depend on `threads`. The safetensors header is
//! written with sorted names and a single metadata entry (a hash map of several would be
//! written in random order).

pub mod bench;
pub mod metrics;
pub mod model;
pub mod ops;
pub mod tables;
pub mod train;

pub use metrics::{Confusion, auc};
pub use model::{EegNet, EegNetConfig};
pub use tables::{CurveRow, FeedbackBank, read_bank};

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum DecoderError {
    #[error("invalid decoder parameter {name}: {message}")]
    Param { name: &'static str, message: String },
    #[error("bad input: {0}")]
    Data(String),
    #[error("tensor computation: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("weights: {0}")]
    Weights(String),
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}: {message}", path.display())]
    Table { path: PathBuf, message: String },
    #[error("could not start the training threads: {0}")]
    Threads(String),
}

impl DecoderError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> DecoderError {
        DecoderError::Io { path: path.to_path_buf(), source }
    }
}

/// Training parameters of one LOSO fold. Everything that changes the result is here (the
/// stage key hashes it); `threads` only changes the speed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DecoderParams {
    /// Epochs per optimiser step (the last batch of an epoch may be smaller).
    pub batch_size: usize,
    /// Upper bound on training epochs (passes over the training split).
    pub max_epochs: usize,
    /// Stop after this many epochs without a lower validation loss; the best epoch's weights
    /// are kept.
    pub patience: usize,
    /// Adam's step size.
    pub learning_rate: f64,
    /// Share of each training subject's epochs of each class held out for validation.
    pub validation_fraction: f64,
    /// Dropout rate after both pooling layers (0.25: Lawhern's cross-subject setting).
    pub dropout: f64,
    /// Seed of the initial weights, the split, the shuffling and the dropout masks.
    pub seed: u64,
    /// Worker threads of the custom kernels (a rayon pool of this size runs the training).
    /// Default 1: the pipeline runs several folds side by side (one per core is the best use
    /// of a small machine), and results do not depend on it. candle's own elementwise ops use
    /// candle's pool, sized by the `CANDLE_NUM_THREADS` environment variable (default: all
    /// cores); a caller running folds in parallel should set it to 1 for the process.
    pub threads: usize,
    /// Weight the loss by n / (2 n_class) of the training split (errors are ~35 %).
    pub class_weights: bool,
}

impl Default for DecoderParams {
    fn default() -> Self {
        DecoderParams {
            batch_size: 64,
            max_epochs: 100,
            patience: 10,
            learning_rate: 1e-3,
            validation_fraction: 0.2,
            dropout: 0.25,
            seed: 0,
            threads: 1,
            class_weights: true,
        }
    }
}

impl DecoderParams {
    pub fn validate(&self) -> Result<(), DecoderError> {
        let bad = |name: &'static str, message: &str| Err(DecoderError::Param { name, message: message.into() });
        if self.batch_size == 0 {
            return bad("batch_size", "must be at least 1");
        }
        if self.max_epochs == 0 {
            return bad("max_epochs", "must be at least 1");
        }
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return bad("learning_rate", "must be positive and finite");
        }
        if !(self.validation_fraction > 0.0 && self.validation_fraction < 1.0) {
            return bad("validation_fraction", "must be in (0, 1)");
        }
        if !(self.dropout >= 0.0 && self.dropout < 1.0) {
            return bad("dropout", "must be in [0, 1)");
        }
        if self.threads == 0 || self.threads > 256 {
            return bad("threads", "must be in 1..=256");
        }
        Ok(())
    }
}

/// What the held-out subject's evaluation gives (written as `metrics.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HeldOutMetrics {
    pub subject: String,
    pub train_subjects: Vec<String>,
    pub n_epochs: usize,
    pub n_error: usize,
    pub n_correct: usize,
    /// Predicted error when p_error >= threshold.
    pub threshold: f64,
    pub confusion: Confusion,
    pub tpr: Option<f64>,
    pub tnr: Option<f64>,
    pub balanced_accuracy: Option<f64>,
    pub auc: Option<f64>,
    /// 1-based epoch whose weights were kept.
    pub best_epoch: usize,
    pub epochs_trained: usize,
    pub best_val_loss: Option<f64>,
    pub best_val_balanced_accuracy: Option<f64>,
    pub n_train: usize,
    pub n_val: usize,
    /// Loss weights of (correct, error).
    pub class_weight: [f32; 2],
}

/// Everything one fold produces.
#[derive(Debug, Clone)]
pub struct LosoOutput {
    pub config: EegNetConfig,
    /// The kept (best validation loss) weights, as safetensors bytes.
    pub weights: Vec<u8>,
    pub curve: Vec<CurveRow>,
    pub metrics: HeldOutMetrics,
    pub bank: FeedbackBank,
    /// Wall time of each training epoch's optimisation (not written: it is not reproducible).
    pub epoch_seconds: Vec<f64>,
    pub total_seconds: f64,
}

pub const WEIGHTS_FILE: &str = "weights.safetensors";
pub const CURVE_FILE: &str = "curve.parquet";
pub const METRICS_FILE: &str = "metrics.json";
pub const BANK_FILE: &str = "bank.parquet";

impl LosoOutput {
    pub fn metrics(&self) -> &HeldOutMetrics {
        &self.metrics
    }

    /// The trained network (loaded from the kept weights).
    pub fn model(&self) -> Result<EegNet, DecoderError> {
        EegNet::from_safetensors(self.config, &self.weights)
    }

    /// Writes weights.safetensors, curve.parquet, metrics.json and bank.parquet into `out_dir`
    /// (created if missing) and returns their paths in that order.
    pub fn write(&self, out_dir: &Path) -> Result<Vec<PathBuf>, DecoderError> {
        std::fs::create_dir_all(out_dir).map_err(|e| DecoderError::io(out_dir, e))?;
        let w = out_dir.join(WEIGHTS_FILE);
        std::fs::write(&w, &self.weights).map_err(|e| DecoderError::io(&w, e))?;
        let c = out_dir.join(CURVE_FILE);
        tables::write_curve(&self.curve, &self.metrics.subject, &c)?;
        let m = out_dir.join(METRICS_FILE);
        let json = serde_json::to_string_pretty(&self.metrics).map_err(|e| DecoderError::Data(e.to_string()))?;
        std::fs::write(&m, json + "\n").map_err(|e| DecoderError::io(&m, e))?;
        let b = out_dir.join(BANK_FILE);
        self.bank.write(&b)?;
        Ok(vec![w, c, m, b])
    }
}

/// Keeps large buffers in glibc's heap instead of fresh `mmap`s: every training step
/// allocates and frees several 7 MB activations and gradients, and by default each one is a
/// new mapping whose pages fault in zeroed (a quarter of a step's time). Sets
/// `M_MMAP_THRESHOLD` to 256 MiB and `M_TRIM_THRESHOLD` to 512 MiB, process-wide; it changes
/// speed and peak resident memory only, never results. A process-wide setting, so binaries
/// call it (make-paper's `main`, the benchmark), never the library; a no-op outside linux-gnu.
pub fn tune_allocator() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        unsafe extern "C" {
            fn mallopt(param: std::ffi::c_int, value: std::ffi::c_int) -> std::ffi::c_int;
        }
        const M_TRIM_THRESHOLD: std::ffi::c_int = -1;
        const M_MMAP_THRESHOLD: std::ffi::c_int = -3;
        // SAFETY: mallopt only changes allocator tuning parameters.
        unsafe {
            mallopt(M_MMAP_THRESHOLD, 256 << 20);
            mallopt(M_TRIM_THRESHOLD, 512 << 20);
        }
    }
}

/// Trains EEGNet on `train` (the other subjects' epochs), early-stopped on a validation split
/// of them, and evaluates the kept weights on `heldout`. `progress(epoch, max_epochs)` is
/// called after every training epoch.
pub fn train_fold(
    train: &[eeg::preprocess::Epochs],
    heldout: &eeg::preprocess::Epochs,
    p: &DecoderParams,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<LosoOutput, DecoderError> {
    p.validate()?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(p.threads)
        .build()
        .map_err(|e| DecoderError::Threads(e.to_string()))?;
    // Only the heavy work runs inside the pool (`install` needs a Send closure, and `progress`
    // need not be Send).
    let mut exec = |f: &mut (dyn FnMut() + Send)| pool.install(f);
    train::train_fold_inner(train, heldout, p, progress, &mut exec)
}
