//! Parameters as candle tensors, updated in place.
//!
//! Every network's parameters are one flat 1-D f32 CPU [`Tensor`] (layout of [`Mlp`]). The
//! passes read its storage in place (no copy), and the optimiser and the Polyak average
//! write it in place through candle's in-place custom ops ([`InplaceOp1`], [`InplaceOp2`]),
//! so a training step allocates no tensor at all.

use crate::AgentError;
use crate::kernels::{AdamScalars, adam, polyak};
use crate::mlp::Mlp;
use candle_core::{CpuStorage, Device, InplaceOp1, InplaceOp2, Layout, Storage, Tensor, bail};
use rand::Rng;
use std::cell::RefCell;

/// A flat parameter tensor holding `values`.
pub(crate) fn tensor(values: Vec<f32>) -> Result<Tensor, AgentError> {
    let n = values.len();
    Ok(Tensor::from_vec(values, n, &Device::Cpu)?)
}

fn cpu_f32<'a>(s: &'a CpuStorage, l: &Layout, op: &str) -> candle_core::Result<&'a [f32]> {
    let CpuStorage::F32(v) = s else { bail!("{op}: only f32 tensors are supported") };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => bail!("{op}: tensor must be contiguous"),
    }
}

fn cpu_f32_mut<'a>(s: &'a mut CpuStorage, l: &Layout, op: &str) -> candle_core::Result<&'a mut [f32]> {
    let CpuStorage::F32(v) = s else { bail!("{op}: only f32 tensors are supported") };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&mut v[a..b]),
        None => bail!("{op}: tensor must be contiguous"),
    }
}

/// Runs `f` on the tensor's data in place (a read lock on its storage, no copy).
pub(crate) fn read<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Result<R, AgentError> {
    let (s, l) = t.storage_and_layout();
    match &*s {
        Storage::Cpu(c) => Ok(f(cpu_f32(c, l, "read")?)),
        _ => Err(AgentError::Input("parameters must live on the CPU".into())),
    }
}

/// A copy of the tensor's data.
pub(crate) fn to_vec(t: &Tensor) -> Result<Vec<f32>, AgentError> {
    read(t, |v| v.to_vec())
}

/// PyTorch's `nn.Linear` default initialisation of every layer, in order: weight then bias,
/// each uniform in `+-1 / sqrt(fan_in)` (kaiming-uniform with a = sqrt(5) gives exactly this
/// bound for the weight).
pub(crate) fn init_mlp(mlp: &Mlp, rng: &mut impl Rng) -> Vec<f32> {
    let mut p = vec![0f32; mlp.n_params()];
    for l in mlp.layers() {
        let bound = 1.0 / (l.fan_in as f64).sqrt();
        for v in &mut p[l.weight..l.bias + l.fan_out] {
            *v = (bound * (2.0 * unit_f64(rng) - 1.0)) as f32;
        }
    }
    p
}

/// Uniform in [0, 1) with 53 random bits.
pub(crate) fn unit_f64(rng: &mut impl Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// `torch.optim.Adam` (betas 0.9 / 0.999, eps 1e-8, no weight decay) over one flat tensor:
/// the moments and the step count, with a fused in-place step.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Adam {
    pub lr: f64,
    pub t: u64,
    pub m: Vec<f32>,
    pub v: Vec<f32>,
}

pub(crate) const BETA1: f64 = 0.9;
pub(crate) const BETA2: f64 = 0.999;
pub(crate) const ADAM_EPS: f64 = 1e-8;

impl Adam {
    pub fn new(n: usize, lr: f64) -> Adam {
        Adam { lr, t: 0, m: vec![0.0; n], v: vec![0.0; n] }
    }

    /// One step of `param` along `grad`. Bias corrections are computed in f64 from the step
    /// count (as PyTorch does in Python floats), then used as f32 scalars.
    pub fn step(&mut self, param: &Tensor, grad: &[f32]) -> Result<(), AgentError> {
        if grad.len() != self.m.len() || param.elem_count() != self.m.len() {
            return Err(AgentError::Input("Adam: gradient and parameter sizes differ".into()));
        }
        self.t += 1;
        let t = self.t.min(i32::MAX as u64) as i32;
        let s = AdamScalars {
            beta1: BETA1 as f32,
            beta2: BETA2 as f32,
            step_size: (self.lr / (1.0 - BETA1.powi(t))) as f32,
            bc2_sqrt: (1.0 - BETA2.powi(t)).sqrt() as f32,
            eps: ADAM_EPS as f32,
        };
        let op = AdamOp { grad, m: RefCell::new(&mut self.m), v: RefCell::new(&mut self.v), s };
        param.inplace_op1(&op)?;
        Ok(())
    }
}

/// The in-place op of [`Adam::step`]; the moments are borrowed mutably for its duration.
struct AdamOp<'a> {
    grad: &'a [f32],
    m: RefCell<&'a mut Vec<f32>>,
    v: RefCell<&'a mut Vec<f32>>,
    s: AdamScalars,
}

impl InplaceOp1 for AdamOp<'_> {
    fn name(&self) -> &'static str {
        "sac-adam"
    }

    fn cpu_fwd(&self, storage: &mut CpuStorage, layout: &Layout) -> candle_core::Result<()> {
        let p = cpu_f32_mut(storage, layout, "sac-adam")?;
        let (mut m, mut v) = (self.m.borrow_mut(), self.v.borrow_mut());
        if p.len() != self.grad.len() || m.len() != p.len() || v.len() != p.len() {
            bail!("sac-adam: size mismatch");
        }
        adam(p, self.grad, &mut m[..], &mut v[..], self.s);
        Ok(())
    }
}

/// `target = (1 - tau) target + tau online`, in place on `target`.
pub(crate) fn polyak_update(target: &Tensor, online: &Tensor, tau: f64) -> Result<(), AgentError> {
    if target.elem_count() != online.elem_count() {
        return Err(AgentError::Input("Polyak: target and online sizes differ".into()));
    }
    target.inplace_op2(online, &PolyakOp { tau: tau as f32 })?;
    Ok(())
}

struct PolyakOp {
    tau: f32,
}

impl InplaceOp2 for PolyakOp {
    fn name(&self) -> &'static str {
        "sac-polyak"
    }

    fn cpu_fwd(&self, s1: &mut CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> candle_core::Result<()> {
        let online = cpu_f32(s2, l2, "sac-polyak")?;
        let target = cpu_f32_mut(s1, l1, "sac-polyak")?;
        if target.len() != online.len() {
            bail!("sac-polyak: size mismatch");
        }
        polyak(target, online, self.tau);
        Ok(())
    }
}
