//! A ReLU multilayer perceptron whose forward and backward passes are written by hand over a
//! flat `f32` parameter vector and reused buffers.
//!
//! Why by hand: an SAC update is ~20 small matrix products (batch 256, width 256); candle's
//! stock ops allocate a tensor per op and per gradient and compute gradients nobody needs
//! (the critic's parameter gradients in the actor loss, every input gradient of data), which
//! makes candle 2-3x slower than PyTorch there (ANCHORS.md). Here every product goes straight
//! to `gemm` into a preallocated buffer, and the backward computes exactly the gradients
//! asked for: parameter gradients and/or a column range of the input gradient.
//!
//! Parameter layout (PyTorch's `nn.Linear`): for each layer, the weight `[out, in]` row-major,
//! then the bias `[out]`; layers in order. Activations are row-major `[rows, width]`.

use crate::AgentError;
use crate::kernels::{Mat, Then, col_sums, matmul, parallelism};
use std::ops::Range;

/// The shape of an MLP: `sizes[0]` inputs, hidden widths, `sizes[last]` linear outputs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mlp {
    sizes: Vec<usize>,
}

/// Where one layer's parameters sit in the flat vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layer {
    /// Offset of the weight `[fan_out, fan_in]`.
    pub weight: usize,
    /// Offset of the bias `[fan_out]`.
    pub bias: usize,
    pub fan_in: usize,
    pub fan_out: usize,
}

/// The saved outputs of every layer (post-ReLU for hidden layers, linear for the last), as
/// the backward needs them. Sized once for a maximum number of rows.
#[derive(Debug, Clone)]
pub struct Acts {
    h: Vec<Vec<f32>>,
    rows: usize,
}

/// Two ping-pong buffers for the backward's layer gradients, sized once.
#[derive(Debug, Clone, Default)]
pub struct Scratch {
    a: Vec<f32>,
    b: Vec<f32>,
}

/// What a backward pass should produce.
pub struct Wanted<'a> {
    /// Parameter gradients (same layout as the parameters), overwritten.
    pub grads: Option<&'a mut [f32]>,
    /// The gradient of the input columns `cols` (`[rows, cols.len()]`), overwritten.
    pub dx: Option<(&'a mut [f32], Range<usize>)>,
}

impl Mlp {
    /// `inputs -> hidden[0] -> ... -> outputs`, ReLU after every hidden layer.
    pub fn new(inputs: usize, hidden: &[usize], outputs: usize) -> Mlp {
        let mut sizes = Vec::with_capacity(hidden.len() + 2);
        sizes.push(inputs);
        sizes.extend_from_slice(hidden);
        sizes.push(outputs);
        Mlp { sizes }
    }

    pub fn inputs(&self) -> usize {
        self.sizes[0]
    }

    pub fn outputs(&self) -> usize {
        self.sizes[self.sizes.len() - 1]
    }

    /// The widest layer input or output (the scratch row width).
    pub fn max_width(&self) -> usize {
        self.sizes.iter().copied().max().unwrap_or(0)
    }

    /// The layers in order, with their parameter offsets.
    pub fn layers(&self) -> Vec<Layer> {
        let mut off = 0;
        self.sizes
            .windows(2)
            .map(|w| {
                let l = Layer { weight: off, bias: off + w[0] * w[1], fan_in: w[0], fan_out: w[1] };
                off = l.bias + w[1];
                l
            })
            .collect()
    }

    /// Length of the flat parameter vector.
    pub fn n_params(&self) -> usize {
        self.sizes.windows(2).map(|w| w[0] * w[1] + w[1]).sum()
    }

    /// Buffers for the activations of up to `rows` rows.
    pub fn acts(&self, rows: usize) -> Acts {
        Acts { h: self.sizes[1..].iter().map(|&w| vec![0.0; rows * w]).collect(), rows }
    }

    /// Backward buffers for up to `rows` rows.
    pub fn scratch(&self, rows: usize) -> Scratch {
        let n = rows * self.max_width();
        Scratch { a: vec![0.0; n], b: vec![0.0; n] }
    }

    /// Forward pass of `rows` rows of `x` (`[rows, inputs]`) into `acts`; the output is
    /// [`Acts::output`]. `threads` > 1 lets the products that run on `gemm` use that many
    /// rayon threads (the bits do not change).
    pub fn forward(
        &self,
        threads: usize,
        p: &[f32],
        x: &[f32],
        rows: usize,
        acts: &mut Acts,
    ) -> Result<(), AgentError> {
        self.check(p, x, rows, acts)?;
        let par = parallelism(threads);
        let layers = self.layers();
        let last = layers.len() - 1;
        for (l, ly) in layers.iter().enumerate() {
            let (done, rest) = acts.h.split_at_mut(l);
            let input = if l == 0 { &x[..rows * ly.fan_in] } else { &done[l - 1][..rows * ly.fan_in] };
            let out = &mut rest[0][..rows * ly.fan_out];
            let w = Mat::trans(&p[ly.weight..ly.bias], ly.fan_in);
            let then = Then::BiasAct { bias: &p[ly.bias..ly.bias + ly.fan_out], relu: l < last };
            matmul(par, (rows, ly.fan_out, ly.fan_in), out, Mat::rows(input, ly.fan_in), w, then);
        }
        Ok(())
    }

    /// Backward pass of the first `rows` rows of the last forward, from `dout` (the gradient
    /// of the output, `[rows, outputs]`), computing only what `want` asks for.
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        &self,
        threads: usize,
        p: &[f32],
        x: &[f32],
        rows: usize,
        acts: &Acts,
        dout: &[f32],
        scratch: &mut Scratch,
        mut want: Wanted<'_>,
    ) -> Result<(), AgentError> {
        self.check(p, x, rows, acts)?;
        self.check_backward(rows, dout, scratch, &want)?;
        let par = parallelism(threads);
        let layers = self.layers();
        let Scratch { a: g, b: next } = scratch;
        g[..rows * self.outputs()].copy_from_slice(&dout[..rows * self.outputs()]);
        for (l, ly) in layers.iter().enumerate().rev() {
            let input = if l == 0 { &x[..rows * ly.fan_in] } else { &acts.h[l - 1][..rows * ly.fan_in] };
            let gl = &g[..rows * ly.fan_out];
            if let Some(grads) = want.grads.as_deref_mut() {
                let (dw, db) = grads[ly.weight..ly.bias + ly.fan_out].split_at_mut(ly.bias - ly.weight);
                let gt = Mat::trans(gl, ly.fan_out);
                matmul(par, (ly.fan_out, ly.fan_in, rows), dw, gt, Mat::rows(input, ly.fan_in), Then::Store);
                col_sums(gl, db);
            }
            let w = &p[ly.weight..ly.bias];
            if l > 0 {
                let dh = &mut next[..rows * ly.fan_in];
                let (g_mat, w_mat) = (Mat::rows(gl, ly.fan_out), Mat::rows(w, ly.fan_in));
                matmul(par, (rows, ly.fan_in, ly.fan_out), dh, g_mat, w_mat, Then::ReluMask(input));
                std::mem::swap(g, next);
            } else if let Some((dx, cols)) = want.dx.as_mut() {
                // W[:, cols] as a (fan_out x cols.len()) operand.
                let wc = Mat { data: &w[cols.start..], rs: ly.fan_in, cs: 1 };
                let n = cols.len();
                matmul(par, (rows, n, ly.fan_out), &mut dx[..rows * n], Mat::rows(gl, ly.fan_out), wc, Then::Store);
            }
        }
        Ok(())
    }

    fn check(&self, p: &[f32], x: &[f32], rows: usize, acts: &Acts) -> Result<(), AgentError> {
        let bad = |m: String| Err(AgentError::Input(m));
        if p.len() != self.n_params() {
            return bad(format!("MLP needs {} parameters, got {}", self.n_params(), p.len()));
        }
        if x.len() < rows * self.inputs() {
            return bad(format!("MLP input: need {} x {} values, got {}", rows, self.inputs(), x.len()));
        }
        if rows > acts.rows || acts.h.len() + 1 != self.sizes.len() {
            return bad(format!("activation buffers hold {} rows, need {rows}", acts.rows));
        }
        if acts.h.iter().zip(&self.sizes[1..]).any(|(h, &w)| h.len() < acts.rows * w) {
            return bad("activation buffers do not match this MLP".into());
        }
        Ok(())
    }

    fn check_backward(&self, rows: usize, dout: &[f32], s: &Scratch, want: &Wanted<'_>) -> Result<(), AgentError> {
        let bad = |m: String| Err(AgentError::Input(m));
        if dout.len() < rows * self.outputs() {
            return bad(format!("output gradient: need {} values, got {}", rows * self.outputs(), dout.len()));
        }
        let need = rows * self.max_width();
        if s.a.len() < need || s.b.len() < need {
            return bad(format!("scratch buffers hold {} values, need {need}", s.a.len().min(s.b.len())));
        }
        if let Some(g) = &want.grads
            && g.len() != self.n_params()
        {
            return bad(format!("gradient buffer: need {} values, got {}", self.n_params(), g.len()));
        }
        if let Some((dx, cols)) = &want.dx
            && (cols.end > self.inputs() || cols.start > cols.end || dx.len() < rows * cols.len())
        {
            return bad(format!(
                "input gradient columns {cols:?} of {} inputs into {} values",
                self.inputs(),
                dx.len()
            ));
        }
        Ok(())
    }
}

impl Acts {
    /// The rows the buffers were sized for.
    pub fn capacity(&self) -> usize {
        self.rows
    }

    /// Layer `l`'s output of the last forward (`[capacity, width]`; the first `rows` rows
    /// are the forward's).
    pub fn layer(&self, l: usize) -> &[f32] {
        &self.h[l]
    }

    /// Moves rows `rows` of every layer to the front, in order, so that a backward over the
    /// first `rows.len()` rows covers exactly them. `rows` must be strictly increasing and
    /// below the capacity; rows that are not are skipped.
    pub fn compact_rows(&mut self, rows: &[usize]) {
        for h in &mut self.h {
            let width = h.len() / self.rows.max(1);
            for (dst, &src) in rows.iter().enumerate() {
                if dst < src && src < self.rows {
                    h.copy_within(src * width..(src + 1) * width, dst * width);
                }
            }
        }
    }

    /// The network's (linear) output of the last forward.
    pub fn output(&self) -> &[f32] {
        &self.h[self.h.len() - 1]
    }
}
