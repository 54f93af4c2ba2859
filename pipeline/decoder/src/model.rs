//! EEGNet-8,2 (Lawhern et al. 2018, the reference Keras code) as a plain struct with a
//! `forward`, on candle tensors, with the hot layers as the custom ops of [`crate::ops`].

use crate::DecoderError;
use crate::ops::{BatchNorm, BnStats, ChannelMix, TemporalConv};
use candle_core::{DType, Device, Tensor, Var};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// Keras' BatchNormalization defaults used by EEGNet.
pub const BN_EPS: f64 = 1e-3;
pub const BN_MOMENTUM: f64 = 0.99;
/// max-norm of each depthwise spatial filter and of each dense unit's weights.
pub const SPATIAL_MAX_NORM: f32 = 1.0;
pub const DENSE_MAX_NORM: f32 = 0.25;
/// Keras' `max_norm` adds this to the norm before dividing.
const MAX_NORM_EPS: f32 = 1e-7;

/// The architecture's sizes. [`EegNetConfig::published`] is EEGNet-8,2 at a given montage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EegNetConfig {
    pub n_channels: usize,
    pub n_times: usize,
    pub n_classes: usize,
    pub f1: usize,
    pub d: usize,
    pub f2: usize,
    /// Temporal kernel length: half the sampling rate (64 at 128 Hz).
    pub kern_length: usize,
    /// The separable conv's temporal kernel (16).
    pub sep_length: usize,
    pub pool1: usize,
    pub pool2: usize,
}

impl EegNetConfig {
    /// F1 = 8, D = 2, F2 = 16, kernel = sfreq / 2, separable (1, 16), pools 4 and 8, 2 classes.
    pub fn published(n_channels: usize, n_times: usize, sfreq: f64) -> Result<EegNetConfig, DecoderError> {
        let kern = (sfreq / 2.0).round();
        if !(1.0..4096.0).contains(&kern) {
            return Err(DecoderError::Data(format!("sampling rate {sfreq} Hz gives no usable temporal kernel")));
        }
        let c = EegNetConfig {
            n_channels,
            n_times,
            n_classes: 2,
            f1: 8,
            d: 2,
            f2: 16,
            kern_length: kern as usize,
            sep_length: 16,
            pool1: 4,
            pool2: 8,
        };
        c.check()?;
        Ok(c)
    }

    pub fn check(&self) -> Result<(), DecoderError> {
        let p = self.pool1 * self.pool2;
        if self.n_channels == 0 || self.n_times == 0 || !self.n_times.is_multiple_of(p) {
            return Err(DecoderError::Data(format!(
                "EEGNet needs at least one channel and a number of samples divisible by {p} (got {} x {})",
                self.n_channels, self.n_times
            )));
        }
        if self.f1 == 0 || self.d == 0 || self.f2 == 0 || self.n_classes < 2 {
            return Err(DecoderError::Data("EEGNet sizes must be positive".into()));
        }
        Ok(())
    }

    /// Inputs of the dense layer: F2 maps x (n_times / 32) steps.
    pub fn n_features(&self) -> usize {
        self.f2 * (self.n_times / (self.pool1 * self.pool2))
    }
}

/// Batch-norm state: trainable scale and shift, Keras-style running averages.
#[derive(Debug, Clone)]
pub struct BatchNormLayer {
    pub gamma: Var,
    pub beta: Var,
    pub running_mean: Vec<f32>,
    pub running_var: Vec<f32>,
}

impl BatchNormLayer {
    fn new(f: usize) -> Result<Self, DecoderError> {
        Ok(BatchNormLayer {
            gamma: Var::from_vec(vec![1f32; f], f, &Device::Cpu)?,
            beta: Var::from_vec(vec![0f32; f], f, &Device::Cpu)?,
            running_mean: vec![0.0; f],
            running_var: vec![1.0; f],
        })
    }

    fn forward(&self, x: &Tensor, train: bool, saved: &mut Vec<Arc<Mutex<BnStats>>>) -> candle_core::Result<Tensor> {
        if train {
            let (op, st) = BatchNorm::train(BN_EPS);
            saved.push(st);
            op.apply(x, self.gamma.as_tensor(), self.beta.as_tensor())
        } else {
            BatchNorm::eval(BN_EPS, self.running_mean.clone(), self.running_var.clone()).apply(
                x,
                self.gamma.as_tensor(),
                self.beta.as_tensor(),
            )
        }
    }

    /// Keras' moving averages: `moving = momentum * moving + (1 - momentum) * batch`.
    fn update_running(&mut self, st: &BnStats) {
        for c in 0..self.running_mean.len().min(st.mean.len()) {
            self.running_mean[c] =
                (BN_MOMENTUM * self.running_mean[c] as f64 + (1.0 - BN_MOMENTUM) * st.mean[c]) as f32;
            self.running_var[c] = (BN_MOMENTUM * self.running_var[c] as f64 + (1.0 - BN_MOMENTUM) * st.var[c]) as f32;
        }
    }
}

/// Dropout masks for one training forward, drawn from a seeded stream.
pub struct Dropout<'a> {
    pub rate: f64,
    pub rng: &'a mut ChaCha8Rng,
}

impl Dropout<'_> {
    /// Inverted dropout as Keras: zero with probability `rate`, scale the rest by 1/(1-rate).
    fn apply(&mut self, x: &Tensor) -> candle_core::Result<Tensor> {
        if self.rate <= 0.0 {
            return Ok(x.clone());
        }
        let keep = 1.0 / (1.0 - self.rate);
        let mask: Vec<f32> =
            (0..x.elem_count()).map(|_| if self.rng.random::<f64>() < self.rate { 0.0 } else { keep as f32 }).collect();
        x.mul(&Tensor::from_vec(mask, x.dims(), x.device())?)
    }
}

/// EEGNet-8,2. Parameters are candle `Var`s (trainable); the running batch-norm statistics
/// are host vectors updated after each training step.
#[derive(Debug, Clone)]
pub struct EegNet {
    pub cfg: EegNetConfig,
    /// (F1, K): the temporal filters.
    pub temporal: Var,
    pub bn1: BatchNormLayer,
    /// (F1 * D, C): the depthwise spatial filters, max-norm 1 each.
    pub spatial: Var,
    pub bn2: BatchNormLayer,
    /// (F1 * D, 16): the separable conv's depthwise temporal filters.
    pub sep_depth: Var,
    /// (F2, F1 * D): the separable conv's pointwise filters.
    pub sep_point: Var,
    pub bn3: BatchNormLayer,
    /// (classes, F2 * T / 32), rows max-norm 0.25; inputs flattened channel-major (PyTorch's
    /// order: feature = map * (T / 32) + step).
    pub dense_w: Var,
    pub dense_b: Var,
    /// Training forwards done (PyTorch's `num_batches_tracked`).
    pub steps: i64,
}

/// Glorot-uniform values (Keras' default initialiser) for a kernel with these fans.
fn glorot(rng: &mut ChaCha8Rng, n: usize, fan_in: usize, fan_out: usize) -> Vec<f32> {
    let limit = (6.0 / (fan_in + fan_out) as f64).sqrt();
    (0..n).map(|_| rng.random_range(-limit..limit) as f32).collect()
}

impl EegNet {
    /// Fresh weights from a seeded stream: Glorot-uniform kernels with Keras' fans, zero dense
    /// bias, batch norms at gamma 1, beta 0, running mean 0 and variance 1.
    pub fn new(cfg: EegNetConfig, seed: u64) -> Result<EegNet, DecoderError> {
        cfg.check()?;
        let dev = Device::Cpu;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (c, k, f1, fd, f2, s) = (cfg.n_channels, cfg.kern_length, cfg.f1, cfg.f1 * cfg.d, cfg.f2, cfg.sep_length);
        let nf = cfg.n_features();
        // Keras fans of a conv kernel (kh, kw, in, out): receptive field x in / x out.
        let temporal = glorot(&mut rng, f1 * k, k, k * f1);
        let spatial = glorot(&mut rng, fd * c, c * f1, c * cfg.d);
        let sep_depth = glorot(&mut rng, fd * s, s * fd, s);
        let sep_point = glorot(&mut rng, f2 * fd, fd, f2);
        let dense = glorot(&mut rng, cfg.n_classes * nf, nf, cfg.n_classes);
        let mut net = EegNet {
            cfg,
            temporal: Var::from_vec(temporal, (f1, k), &dev)?,
            bn1: BatchNormLayer::new(f1)?,
            spatial: Var::from_vec(spatial, (fd, c), &dev)?,
            bn2: BatchNormLayer::new(fd)?,
            sep_depth: Var::from_vec(sep_depth, (fd, s), &dev)?,
            sep_point: Var::from_vec(sep_point, (f2, fd), &dev)?,
            bn3: BatchNormLayer::new(f2)?,
            dense_w: Var::from_vec(dense, (cfg.n_classes, nf), &dev)?,
            dense_b: Var::from_vec(vec![0f32; cfg.n_classes], cfg.n_classes, &dev)?,
            steps: 0,
        };
        net.apply_max_norm()?;
        Ok(net)
    }

    /// The trainable parameters, in a fixed order (the optimiser's order).
    pub fn vars(&self) -> Vec<&Var> {
        vec![
            &self.temporal,
            &self.bn1.gamma,
            &self.bn1.beta,
            &self.spatial,
            &self.bn2.gamma,
            &self.bn2.beta,
            &self.sep_depth,
            &self.sep_point,
            &self.bn3.gamma,
            &self.bn3.beta,
            &self.dense_w,
            &self.dense_b,
        ]
    }

    /// Logits (N, classes) for `x` of shape (N, 1, C, T). With `dropout` the network is in
    /// training mode: batch statistics (returned, for [`EegNet::update_running_stats`]) and
    /// dropout masks; without, inference with the running statistics.
    pub fn forward(
        &self,
        x: &Tensor,
        dropout: Option<&mut Dropout>,
    ) -> Result<(Tensor, Vec<SavedStats>), DecoderError> {
        let cfg = self.cfg;
        let (n, one, c, t) = x.dims4()?;
        if one != 1 || c != cfg.n_channels || t != cfg.n_times {
            return Err(DecoderError::Data(format!(
                "input is {:?}, the network expects (N, 1, {}, {})",
                x.dims(),
                cfg.n_channels,
                cfg.n_times
            )));
        }
        let train = dropout.is_some();
        let mut dropout = dropout;
        let mut saved = Vec::new();
        // Block 1: temporal conv (no input gradient: x is data), BN, depthwise spatial conv.
        let h = TemporalConv { input_grad: false }.apply(x, self.temporal.as_tensor())?;
        let h = self.bn1.forward(&h, train, &mut saved)?;
        let h = ChannelMix { input_grad: true }.apply(&h, self.spatial.as_tensor())?;
        let h = self.bn2.forward(&h, train, &mut saved)?;
        let h = h.elu(1.0)?.avg_pool2d((1, cfg.pool1))?;
        let h = match dropout.as_mut() {
            Some(d) => d.apply(&h)?,
            None => h,
        };
        // Block 2: separable conv = depthwise temporal (1, 16) then pointwise 1 x 1.
        let h = TemporalConv { input_grad: true }.apply(&h, self.sep_depth.as_tensor())?;
        let fd = cfg.f1 * cfg.d;
        let t1 = t / cfg.pool1;
        let h = ChannelMix { input_grad: true }.apply(&h.reshape((n, 1, fd, t1))?, self.sep_point.as_tensor())?;
        let h = self.bn3.forward(&h, train, &mut saved)?;
        let h = h.elu(1.0)?.avg_pool2d((1, cfg.pool2))?;
        let h = match dropout.as_mut() {
            Some(d) => d.apply(&h)?,
            None => h,
        };
        let h = h.flatten_from(1)?;
        let logits = h.matmul(&self.dense_w.as_tensor().t()?)?.broadcast_add(self.dense_b.as_tensor())?;
        Ok((logits, saved))
    }

    /// Folds one training forward's batch statistics into the running averages.
    pub fn update_running_stats(&mut self, saved: &[Arc<Mutex<BnStats>>]) -> Result<(), DecoderError> {
        if saved.len() != 3 {
            return Err(DecoderError::Data("expected the statistics of three batch norms".into()));
        }
        let get = |i: usize| saved[i].lock().map(|s| s.clone()).map_err(|_| DecoderError::Data("poisoned".into()));
        let (a, b, c) = (get(0)?, get(1)?, get(2)?);
        self.bn1.update_running(&a);
        self.bn2.update_running(&b);
        self.bn3.update_running(&c);
        self.steps += 1;
        Ok(())
    }

    /// Keras' `max_norm` constraints, applied after every optimiser step: each spatial
    /// filter (a row of `spatial`, over the electrodes) to norm <= 1, each dense unit's
    /// weights (a row of `dense_w`) to norm <= 0.25.
    pub fn apply_max_norm(&mut self) -> Result<(), DecoderError> {
        max_norm_rows(&self.spatial, SPATIAL_MAX_NORM)?;
        max_norm_rows(&self.dense_w, DENSE_MAX_NORM)?;
        Ok(())
    }

    /// Probabilities of the error class (class 1) for `x` (N, 1, C, T), in inference mode,
    /// computed in batches of `batch`.
    pub fn predict_error_proba(&self, x: &[f32], n: usize, batch: usize) -> Result<Vec<f32>, DecoderError> {
        let per = self.cfg.n_channels * self.cfg.n_times;
        if x.len() != n * per {
            return Err(DecoderError::Data("input length does not match N x C x T".into()));
        }
        let mut out = Vec::with_capacity(n);
        let batch = batch.max(1);
        let mut i = 0;
        while i < n {
            let b = batch.min(n - i);
            let xt = Tensor::from_slice(
                &x[i * per..(i + b) * per],
                (b, 1, self.cfg.n_channels, self.cfg.n_times),
                &Device::Cpu,
            )?;
            let (logits, _) = self.forward(&xt, None)?;
            let p = softmax_rows(&logits.to_vec2::<f32>()?);
            out.extend(p.iter().map(|r| r[1]));
            i += b;
        }
        Ok(out)
    }

    /// The weights as named tensors (PyTorch layouts, see the crate docs), in a sorted map.
    pub fn named_tensors(&self) -> Result<Vec<(String, Vec<usize>, NamedData)>, DecoderError> {
        let cfg = self.cfg;
        let fd = cfg.f1 * cfg.d;
        let v = |t: &Var| -> Result<Vec<f32>, DecoderError> { Ok(t.as_tensor().flatten_all()?.to_vec1::<f32>()?) };
        let mut out: Vec<(String, Vec<usize>, NamedData)> = vec![
            ("conv_temporal.weight".into(), vec![cfg.f1, 1, 1, cfg.kern_length], NamedData::F32(v(&self.temporal)?)),
            ("conv_spatial.weight".into(), vec![fd, 1, cfg.n_channels, 1], NamedData::F32(v(&self.spatial)?)),
            ("conv_separable_depth.weight".into(), vec![fd, 1, 1, cfg.sep_length], NamedData::F32(v(&self.sep_depth)?)),
            ("conv_separable_point.weight".into(), vec![cfg.f2, fd, 1, 1], NamedData::F32(v(&self.sep_point)?)),
            ("classifier.weight".into(), vec![cfg.n_classes, cfg.n_features()], NamedData::F32(v(&self.dense_w)?)),
            ("classifier.bias".into(), vec![cfg.n_classes], NamedData::F32(v(&self.dense_b)?)),
        ];
        for (name, bn) in [("bn1", &self.bn1), ("bn2", &self.bn2), ("bn3", &self.bn3)] {
            let f = bn.running_mean.len();
            out.push((format!("{name}.weight"), vec![f], NamedData::F32(v(&bn.gamma)?)));
            out.push((format!("{name}.bias"), vec![f], NamedData::F32(v(&bn.beta)?)));
            out.push((format!("{name}.running_mean"), vec![f], NamedData::F32(bn.running_mean.clone())));
            out.push((format!("{name}.running_var"), vec![f], NamedData::F32(bn.running_var.clone())));
            out.push((format!("{name}.num_batches_tracked"), vec![], NamedData::I64(self.steps)));
        }
        out.sort_by(|a, b| a.0.cmp(&b.0));
        Ok(out)
    }

    /// Serialises the weights to safetensors bytes (deterministic: sorted names, one metadata
    /// entry, so no hash-map order leaks into the header).
    pub fn to_safetensors(&self) -> Result<Vec<u8>, DecoderError> {
        let named = self.named_tensors()?;
        let bytes: Vec<(String, Vec<usize>, safetensors::Dtype, Vec<u8>)> = named
            .into_iter()
            .map(|(n, s, d)| match d {
                NamedData::F32(v) => (n, s, safetensors::Dtype::F32, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
                NamedData::I64(i) => (n, s, safetensors::Dtype::I64, i.to_le_bytes().to_vec()),
            })
            .collect();
        let views = bytes
            .iter()
            .map(|(n, s, dt, b)| safetensors::tensor::TensorView::new(*dt, s.clone(), b).map(|v| (n.clone(), v)))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| DecoderError::Weights(e.to_string()))?;
        let cfg = self.cfg;
        let meta = format!(
            r#"{{"model":"EEGNet-{},{}","f2":{},"n_channels":{},"n_times":{},"kern_length":{},"sep_length":{},"pool1":{},"pool2":{},"n_classes":{},"padding":"keras-same","bn_eps":{},"bn_momentum_keras":{}}}"#,
            cfg.f1,
            cfg.d,
            cfg.f2,
            cfg.n_channels,
            cfg.n_times,
            cfg.kern_length,
            cfg.sep_length,
            cfg.pool1,
            cfg.pool2,
            cfg.n_classes,
            BN_EPS,
            BN_MOMENTUM
        );
        let mut md = HashMap::new();
        md.insert("eegnet".to_string(), meta);
        safetensors::serialize(views, Some(md)).map_err(|e| DecoderError::Weights(e.to_string()))
    }

    /// Loads weights written by [`EegNet::to_safetensors`] into a network of this config.
    pub fn from_safetensors(cfg: EegNetConfig, bytes: &[u8]) -> Result<EegNet, DecoderError> {
        let st = safetensors::SafeTensors::deserialize(bytes).map_err(|e| DecoderError::Weights(e.to_string()))?;
        let mut net = EegNet::new(cfg, 0)?;
        let expected = net.named_tensors()?;
        let dev = Device::Cpu;
        let mut f32s: HashMap<String, Vec<f32>> = HashMap::new();
        for (name, shape, data) in expected {
            let view = st.tensor(&name).map_err(|e| DecoderError::Weights(format!("{name}: {e}")))?;
            if view.shape() != shape.as_slice() {
                return Err(DecoderError::Weights(format!("{name}: shape {:?}, expected {shape:?}", view.shape())));
            }
            match data {
                NamedData::F32(_) if view.dtype() == safetensors::Dtype::F32 => {
                    f32s.insert(
                        name,
                        view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect(),
                    );
                }
                NamedData::I64(_) if view.dtype() == safetensors::Dtype::I64 => {
                    let b = view.data();
                    if b.len() == 8 {
                        net.steps = i64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]);
                    }
                }
                _ => {
                    return Err(DecoderError::Weights(format!("{name}: unexpected dtype {:?}", view.dtype())));
                }
            }
        }
        let mut take = |n: &str| f32s.remove(n).ok_or_else(|| DecoderError::Weights(format!("{n} missing")));
        let set = |v: &Var, data: Vec<f32>| -> Result<(), DecoderError> {
            v.set(&Tensor::from_vec(data, v.dims(), &dev)?)?;
            Ok(())
        };
        set(&net.temporal, take("conv_temporal.weight")?)?;
        set(&net.spatial, take("conv_spatial.weight")?)?;
        set(&net.sep_depth, take("conv_separable_depth.weight")?)?;
        set(&net.sep_point, take("conv_separable_point.weight")?)?;
        set(&net.dense_w, take("classifier.weight")?)?;
        set(&net.dense_b, take("classifier.bias")?)?;
        for (name, bn) in [("bn1", &mut net.bn1), ("bn2", &mut net.bn2), ("bn3", &mut net.bn3)] {
            set(&bn.gamma, take(&format!("{name}.weight"))?)?;
            set(&bn.beta, take(&format!("{name}.bias"))?)?;
            bn.running_mean = take(&format!("{name}.running_mean"))?;
            bn.running_var = take(&format!("{name}.running_var"))?;
        }
        Ok(net)
    }
}

/// The batch statistics a training forward leaves for the running averages.
pub type SavedStats = Arc<Mutex<BnStats>>;

/// Tensor contents for serialisation.
#[derive(Debug, Clone, PartialEq)]
pub enum NamedData {
    F32(Vec<f32>),
    I64(i64),
}

/// Rescales each row of a 2-D var whose L2 norm exceeds `max` (Keras:
/// `w * clip(norm, 0, max) / (eps + norm)`).
fn max_norm_rows(v: &Var, max: f32) -> Result<(), DecoderError> {
    let (r, c) = v.as_tensor().dims2()?;
    let mut w = v.as_tensor().flatten_all()?.to_vec1::<f32>()?;
    for row in w.chunks_mut(c.max(1)).take(r) {
        let norm = row.iter().map(|x| (*x as f64) * (*x as f64)).sum::<f64>().sqrt() as f32;
        let scale = norm.clamp(0.0, max) / (MAX_NORM_EPS + norm);
        for x in row.iter_mut() {
            *x *= scale;
        }
    }
    v.set(&Tensor::from_vec(w, (r, c), &Device::Cpu)?)?;
    Ok(())
}

/// Row-wise softmax in f64 (stable: the row maximum is subtracted first).
pub fn softmax_rows(logits: &[Vec<f32>]) -> Vec<Vec<f32>> {
    logits
        .iter()
        .map(|r| {
            let m = r.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
            let e: Vec<f64> = r.iter().map(|&v| (v as f64 - m).exp()).collect();
            let s: f64 = e.iter().sum();
            e.iter().map(|v| (v / s) as f32).collect()
        })
        .collect()
}

/// Weighted mean cross-entropy of logits (N, classes) against `labels`, as a candle scalar
/// (differentiable). `weights[n]` is the class weight of sample n (Keras' `class_weight`),
/// and the sum is divided by N (Keras' `sum_over_batch_size`).
pub fn weighted_cross_entropy(logits: &Tensor, labels: &[u8], class_weight: &[f32; 2]) -> Result<Tensor, DecoderError> {
    let (n, k) = logits.dims2()?;
    if labels.len() != n || k != 2 {
        return Err(DecoderError::Data("labels do not match the logits".into()));
    }
    let mut tw = vec![0f32; n * k];
    for (i, &l) in labels.iter().enumerate() {
        let l = (l as usize).min(1);
        tw[i * k + l] = class_weight[l] / n as f32;
    }
    let tw = Tensor::from_vec(tw, (n, k), &Device::Cpu)?;
    let m = logits.max_keepdim(1)?.detach();
    let s = logits.broadcast_sub(&m)?;
    let lse = s.exp()?.sum_keepdim(1)?.log()?;
    let logp = s.broadcast_sub(&lse)?;
    Ok((logp.mul(&tw)?.sum_all()?.neg()?).to_dtype(DType::F32)?)
}
