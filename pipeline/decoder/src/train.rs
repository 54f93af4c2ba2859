//! Leave-one-subject-out training: split, Adam, early stopping, held-out evaluation.

use crate::metrics::{Confusion, auc};
use crate::model::{Dropout, EegNet, EegNetConfig, softmax_rows, weighted_cross_entropy};
use crate::tables::{CurveRow, FeedbackBank};
use crate::{DecoderError, DecoderParams, HeldOutMetrics, LosoOutput};
use candle_core::{Device, Tensor, Var};
use eeg::preprocess::Epochs;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

/// Independent seeded streams, so that changing e.g. the split does not change the weights'
/// initial values.
const STREAM_INIT: u64 = 1;
const STREAM_SPLIT: u64 = 2;
const STREAM_TRAIN: u64 = 3;

pub(crate) fn rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(stream);
    r
}

fn shuffle<T>(v: &mut [T], rng: &mut ChaCha8Rng) {
    for i in (1..v.len()).rev() {
        let j = rng.random_range(0..=i);
        v.swap(i, j);
    }
}

/// Adam as Keras implements it (epsilon 1e-7 added to sqrt(v), bias correction folded into
/// the step size), on host copies of the (small) parameters.
pub struct Adam {
    lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    t: i32,
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
}

impl Adam {
    pub fn new(lr: f64, vars: &[&Var]) -> Adam {
        let sizes: Vec<usize> = vars.iter().map(|v| v.elem_count()).collect();
        Adam {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-7,
            t: 0,
            m: sizes.iter().map(|&n| vec![0.0; n]).collect(),
            v: sizes.iter().map(|&n| vec![0.0; n]).collect(),
        }
    }

    pub fn step(&mut self, vars: &[&Var], grads: &candle_core::backprop::GradStore) -> Result<(), DecoderError> {
        self.t += 1;
        let (b1, b2) = (self.beta1 as f32, self.beta2 as f32);
        let alpha = (self.lr * (1.0 - self.beta2.powi(self.t)).sqrt() / (1.0 - self.beta1.powi(self.t))) as f32;
        let eps = self.eps as f32;
        for (i, var) in vars.iter().enumerate() {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            let g = g.flatten_all()?.to_vec1::<f32>()?;
            let mut p = var.as_tensor().flatten_all()?.to_vec1::<f32>()?;
            if g.len() != p.len() || self.m[i].len() != p.len() {
                return Err(DecoderError::Data("gradient size mismatch".into()));
            }
            let (m, v) = (&mut self.m[i], &mut self.v[i]);
            for j in 0..p.len() {
                m[j] = b1 * m[j] + (1.0 - b1) * g[j];
                v[j] = b2 * v[j] + (1.0 - b2) * g[j] * g[j];
                p[j] -= alpha * m[j] / (v[j].sqrt() + eps);
            }
            var.set(&Tensor::from_vec(p, var.dims(), &Device::Cpu)?)?;
        }
        Ok(())
    }
}

/// The pooled training epochs of the other subjects.
pub(crate) struct Pool {
    pub data: Vec<f32>,
    pub labels: Vec<u8>,
    pub per: usize,
}

impl Pool {
    fn batch(&self, idx: &[usize], cfg: &EegNetConfig) -> Result<(Tensor, Vec<u8>), DecoderError> {
        let mut x = Vec::with_capacity(idx.len() * self.per);
        for &i in idx {
            x.extend_from_slice(&self.data[i * self.per..(i + 1) * self.per]);
        }
        let t = Tensor::from_vec(x, (idx.len(), 1, cfg.n_channels, cfg.n_times), &Device::Cpu)?;
        Ok((t, idx.iter().map(|&i| self.labels[i]).collect()))
    }
}

fn check_epochs(e: &Epochs, reference: &Epochs) -> Result<(), DecoderError> {
    let per = e.channels.len() * e.n_times;
    let n = e.labels.len();
    if e.data.len() != n * per || e.trial.len() != n {
        return Err(DecoderError::Data(format!("subject {}: epochs arrays disagree in length", e.subject)));
    }
    if e.channels != reference.channels || e.n_times != reference.n_times || e.sfreq != reference.sfreq {
        return Err(DecoderError::Data(format!(
            "subject {} has a different montage or epoch length than subject {} ({} ch x {} @ {} Hz vs {} ch x {} @ {} Hz)",
            e.subject,
            reference.subject,
            e.channels.len(),
            e.n_times,
            e.sfreq,
            reference.channels.len(),
            reference.n_times,
            reference.sfreq
        )));
    }
    if let Some(l) = e.labels.iter().find(|&&l| l > 1) {
        return Err(DecoderError::Data(format!("subject {}: label {l} is not 0 or 1", e.subject)));
    }
    if let Some(v) = e.data.iter().find(|v| !v.is_finite()) {
        return Err(DecoderError::Data(format!("subject {}: non-finite sample {v}", e.subject)));
    }
    Ok(())
}

/// Host-side evaluation of a set of epochs: p_error, class-weighted loss.
fn evaluate(net: &EegNet, data: &[f32], labels: &[u8], cw: &[f32; 2]) -> Result<(Vec<f32>, f64), DecoderError> {
    let n = labels.len();
    let per = net.cfg.n_channels * net.cfg.n_times;
    let mut p_error = Vec::with_capacity(n);
    let mut loss = 0f64;
    let bs = 256;
    let mut i = 0;
    while i < n {
        let b = bs.min(n - i);
        let x = Tensor::from_slice(
            &data[i * per..(i + b) * per],
            (b, 1, net.cfg.n_channels, net.cfg.n_times),
            &Device::Cpu,
        )?;
        let (logits, _) = net.forward(&x, None)?;
        let l = logits.to_vec2::<f32>()?;
        for (row, &y) in l.iter().zip(&labels[i..i + b]) {
            let m = row.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
            let lse = row.iter().map(|&v| (v as f64 - m).exp()).sum::<f64>().ln() + m;
            loss += cw[y as usize] as f64 * (lse - row[y as usize] as f64);
        }
        p_error.extend(softmax_rows(&l).iter().map(|r| r[1]));
        i += b;
    }
    Ok((p_error, if n > 0 { loss / n as f64 } else { f64::NAN }))
}

/// One optimisation step on a batch: forward with dropout, class-weighted cross-entropy,
/// backward, Adam, max-norm, then the batch-norm running statistics. Returns the batch's
/// loss. Benchmarks call it too, so they time exactly what training does.
pub fn train_step(
    net: &mut EegNet,
    adam: &mut Adam,
    x: &Tensor,
    y: &[u8],
    class_weight: &[f32; 2],
    mut dropout: Dropout,
) -> Result<Tensor, DecoderError> {
    let (logits, stats) = net.forward(x, Some(&mut dropout))?;
    let loss = weighted_cross_entropy(&logits, y, class_weight)?;
    let grads = loss.backward()?;
    adam.step(&net.vars(), &grads)?;
    net.apply_max_norm()?;
    net.update_running_stats(&stats)?;
    Ok(loss)
}

/// One pass over the training split (shuffled), then the validation forward: (train loss,
/// seconds of the optimisation, validation p_error, validation loss).
#[allow(clippy::too_many_arguments)]
pub(crate) fn run_epoch(
    net: &mut EegNet,
    adam: &mut Adam,
    order: &mut [usize],
    train_rng: &mut ChaCha8Rng,
    pool: &Pool,
    cfg: &EegNetConfig,
    cw: &[f32; 2],
    p: &DecoderParams,
    va_data: &[f32],
    va_labels: &[u8],
) -> Result<(f64, f64, Vec<f32>, f64), DecoderError> {
    let t0 = Instant::now();
    shuffle(order, train_rng);
    let mut loss_sum = 0f64;
    for chunk in order.chunks(p.batch_size) {
        let (x, y) = pool.batch(chunk, cfg)?;
        let drop = Dropout { rate: p.dropout, rng: train_rng };
        let loss = train_step(net, adam, &x, &y, cw, drop)?;
        loss_sum += loss.to_scalar::<f32>()? as f64 * chunk.len() as f64;
    }
    let train_loss = loss_sum / order.len().max(1) as f64;
    let secs = t0.elapsed().as_secs_f64();
    let (pv, val_loss) = evaluate(net, va_data, va_labels, cw)?;
    Ok((train_loss, secs, pv, val_loss))
}

/// Keras' "balanced" class weights, n / (classes * n_c), of `n0` correct and `n1` error epochs.
pub(crate) fn balanced_class_weights(n0: usize, n1: usize) -> [f32; 2] {
    let n = (n0 + n1) as f64;
    [(n / (2.0 * n0 as f64)) as f32, (n / (2.0 * n1 as f64)) as f32]
}

pub(crate) fn train_fold_inner(
    train: &[Epochs],
    heldout: &Epochs,
    p: &DecoderParams,
    progress: &mut dyn FnMut(usize, usize),
    exec: &mut dyn FnMut(&mut (dyn FnMut() + Send)),
) -> Result<LosoOutput, DecoderError> {
    let started = Instant::now();
    check_epochs(heldout, heldout)?;
    for e in train {
        check_epochs(e, heldout)?;
        if e.subject == heldout.subject {
            return Err(DecoderError::Data(format!("held-out subject {} is among the training subjects", e.subject)));
        }
    }
    let cfg = EegNetConfig::published(heldout.channels.len(), heldout.n_times, heldout.sfreq)?;
    let per = cfg.n_channels * cfg.n_times;

    // Pool the training subjects; split each subject's epochs of each class (stratified).
    let mut pool = Pool { data: Vec::new(), labels: Vec::new(), per };
    let mut split_rng = rng(p.seed, STREAM_SPLIT);
    let (mut tr_idx, mut va_idx) = (Vec::new(), Vec::new());
    for e in train {
        let base = pool.labels.len();
        pool.data.extend_from_slice(&e.data);
        pool.labels.extend_from_slice(&e.labels);
        for class in 0..2u8 {
            let mut idx: Vec<usize> = (0..e.labels.len()).filter(|&i| e.labels[i] == class).map(|i| base + i).collect();
            shuffle(&mut idx, &mut split_rng);
            let n_val = (idx.len() as f64 * p.validation_fraction).round() as usize;
            va_idx.extend_from_slice(&idx[..n_val]);
            tr_idx.extend_from_slice(&idx[n_val..]);
        }
    }
    va_idx.sort_unstable();
    tr_idx.sort_unstable();
    let count = |idx: &[usize], c: u8| idx.iter().filter(|&&i| pool.labels[i] == c).count();
    let (n0, n1) = (count(&tr_idx, 0), count(&tr_idx, 1));
    if n0 == 0 || n1 == 0 || va_idx.is_empty() {
        return Err(DecoderError::Data(format!(
            "the training split needs both classes and a non-empty validation split (correct {n0}, error {n1}, validation {})",
            va_idx.len()
        )));
    }
    let cw = if p.class_weights { balanced_class_weights(n0, n1) } else { [1.0, 1.0] };
    let (va_data, va_labels) = {
        let mut d = Vec::with_capacity(va_idx.len() * per);
        for &i in &va_idx {
            d.extend_from_slice(&pool.data[i * per..(i + 1) * per]);
        }
        (d, va_idx.iter().map(|&i| pool.labels[i]).collect::<Vec<u8>>())
    };

    let mut init_rng = rng(p.seed, STREAM_INIT);
    let mut net = EegNet::new(cfg, init_rng.random::<u64>())?;
    let mut adam = Adam::new(p.learning_rate, &net.vars());
    let mut train_rng = rng(p.seed, STREAM_TRAIN);
    let mut curve: Vec<CurveRow> = Vec::new();
    let (mut best_loss, mut best_epoch, mut wait) = (f64::INFINITY, 0usize, 0usize);
    let mut best_weights = net.to_safetensors()?;
    let mut order = tr_idx.clone();
    let mut epoch_seconds = Vec::new();
    for epoch in 0..p.max_epochs {
        let mut out = None;
        exec(&mut || {
            out = Some(run_epoch(
                &mut net,
                &mut adam,
                &mut order,
                &mut train_rng,
                &pool,
                &cfg,
                &cw,
                p,
                &va_data,
                &va_labels,
            ));
        });
        let (train_loss, secs, pv, val_loss) =
            out.unwrap_or_else(|| Err(DecoderError::Threads("the training epoch did not run".into())))?;
        epoch_seconds.push(secs);
        let vb = Confusion::from_scores(&va_labels, &pv, 0.5).balanced_accuracy().unwrap_or(f64::NAN);
        let va = auc(&va_labels, &pv).unwrap_or(f64::NAN);
        let best = val_loss < best_loss;
        if best {
            best_loss = val_loss;
            best_epoch = epoch + 1;
            best_weights = net.to_safetensors()?;
            wait = 0;
        } else {
            wait += 1;
        }
        curve.push(CurveRow {
            epoch: (epoch + 1) as u32,
            train_loss,
            val_loss,
            val_balanced_accuracy: vb,
            val_auc: va,
            best,
        });
        progress(epoch + 1, p.max_epochs);
        if !train_loss.is_finite() {
            return Err(DecoderError::Data(format!("training diverged at epoch {} (loss {train_loss})", epoch + 1)));
        }
        if wait >= p.patience {
            break;
        }
    }
    // Only the row of the kept epoch is marked best.
    for r in curve.iter_mut() {
        r.best = r.epoch as usize == best_epoch;
    }

    let net = EegNet::from_safetensors(cfg, &best_weights)?;
    let mut out = None;
    exec(&mut || out = Some(net.predict_error_proba(&heldout.data, heldout.labels.len(), 256)));
    let pv = out.unwrap_or_else(|| Err(DecoderError::Threads("the evaluation did not run".into())))?;
    let conf = Confusion::from_scores(&heldout.labels, &pv, 0.5);
    let bank = FeedbackBank {
        subject: heldout.subject.clone(),
        train_subjects: train.iter().map(|e| e.subject.clone()).collect(),
        epoch: (0..heldout.labels.len() as u32).collect(),
        trial: heldout.trial.clone(),
        label: heldout.labels.clone(),
        p_error: pv.clone(),
    };
    let best_row = curve.iter().find(|r| r.best).copied();
    let metrics = HeldOutMetrics {
        subject: heldout.subject.clone(),
        train_subjects: bank.train_subjects.clone(),
        n_epochs: heldout.labels.len(),
        n_error: heldout.labels.iter().filter(|&&l| l == 1).count(),
        n_correct: heldout.labels.iter().filter(|&&l| l == 0).count(),
        threshold: 0.5,
        confusion: conf,
        tpr: conf.tpr(),
        tnr: conf.tnr(),
        balanced_accuracy: conf.balanced_accuracy(),
        auc: auc(&heldout.labels, &pv),
        best_epoch,
        epochs_trained: curve.len(),
        best_val_loss: best_row.map(|r| r.val_loss),
        best_val_balanced_accuracy: best_row.map(|r| r.val_balanced_accuracy),
        n_train: tr_idx.len(),
        n_val: va_idx.len(),
        class_weight: cw,
    };
    Ok(LosoOutput {
        config: cfg,
        weights: best_weights,
        curve,
        metrics,
        bank,
        epoch_seconds,
        total_seconds: started.elapsed().as_secs_f64(),
    })
}
