//! Each custom op against candle's stock ops on the same input (values and gradients) and
//! against central finite differences.

use candle_core::{D, Device, Tensor, Var};
use decoder::ops::{BatchNorm, ChannelMix, TemporalConv};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn randn(rng: &mut ChaCha8Rng, dims: &[usize]) -> Tensor {
    let n: usize = dims.iter().product();
    let v: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect();
    Tensor::from_vec(v, dims, &Device::Cpu).unwrap()
}

fn vec(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

/// max |a - b| / (1 + max |b|)
fn rel_err(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    let scale = 1.0 + b.iter().fold(0f32, |m, v| m.max(v.abs()));
    a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs())) / scale
}

/// Stock reference of TemporalConv: zero-pad Keras' way, then a grouped conv2d.
fn stock_temporal(x: &Tensor, w: &Tensor) -> Tensor {
    let (_, g, _, _) = x.dims4().unwrap();
    let (f, k) = w.dims2().unwrap();
    let pl = (k - 1) / 2;
    let xp = x.pad_with_zeros(3, pl, k - 1 - pl).unwrap();
    xp.conv2d(&w.reshape((f, 1, 1, k)).unwrap(), 0, 1, 1, g).unwrap()
}

/// Stock reference of ChannelMix: a grouped conv2d with an (H, 1) kernel.
fn stock_mix(x: &Tensor, w: &Tensor) -> Tensor {
    let (_, g, h, _) = x.dims4().unwrap();
    let (o, _) = w.dims2().unwrap();
    x.conv2d(&w.reshape((o, 1, h, 1)).unwrap(), 0, 1, 1, g).unwrap()
}

fn stock_bn(x: &Tensor, gamma: &Tensor, beta: &Tensor, eps: f64) -> Tensor {
    let f = gamma.dims1().unwrap();
    let mean = x.mean_keepdim(0).unwrap().mean_keepdim(2).unwrap().mean_keepdim(3).unwrap();
    let xc = x.broadcast_sub(&mean).unwrap();
    let var = xc.sqr().unwrap().mean_keepdim(0).unwrap().mean_keepdim(2).unwrap().mean_keepdim(3).unwrap();
    let xn = xc.broadcast_div(&(var + eps).unwrap().sqrt().unwrap()).unwrap();
    xn.broadcast_mul(&gamma.reshape((1, f, 1, 1)).unwrap())
        .unwrap()
        .broadcast_add(&beta.reshape((1, f, 1, 1)).unwrap())
        .unwrap()
}

/// Runs `op` on vars made from `inputs`, with loss = sum(out * r); returns out and the grads.
fn run(inputs: &[Tensor], r_seed: u64, op: &dyn Fn(&[Tensor]) -> Tensor) -> (Vec<f32>, Vec<Option<Vec<f32>>>) {
    let vars: Vec<Var> = inputs.iter().map(|t| Var::from_tensor(t).unwrap()).collect();
    let ts: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
    let out = op(&ts);
    let mut rng = ChaCha8Rng::seed_from_u64(r_seed);
    let r = randn(&mut rng, out.dims());
    let loss = (&out * &r).unwrap().sum_all().unwrap();
    let grads = loss.backward().unwrap();
    (vec(&out), ts.iter().map(|t| grads.get(t).map(vec)).collect())
}

/// Central differences of loss = sum(op(inputs) * r) with respect to a few entries of input `which`.
fn finite_diff(
    inputs: &[Tensor],
    which: usize,
    r_seed: u64,
    op: &dyn Fn(&[Tensor]) -> Tensor,
    entries: &[usize],
    h: f32,
) -> Vec<f32> {
    let loss = |ins: &[Tensor]| -> f64 {
        let out = op(ins);
        let mut rng = ChaCha8Rng::seed_from_u64(r_seed);
        let r = randn(&mut rng, out.dims());
        vec(&out).iter().zip(vec(&r)).map(|(a, b)| *a as f64 * b as f64).sum()
    };
    entries
        .iter()
        .map(|&e| {
            let mut plus = vec(&inputs[which]);
            let mut minus = plus.clone();
            plus[e] += h;
            minus[e] -= h;
            let mut a = inputs.to_vec();
            a[which] = Tensor::from_vec(plus, inputs[which].dims(), &Device::Cpu).unwrap();
            let lp = loss(&a);
            a[which] = Tensor::from_vec(minus, inputs[which].dims(), &Device::Cpu).unwrap();
            let lm = loss(&a);
            ((lp - lm) / (2.0 * h as f64)) as f32
        })
        .collect()
}

#[test]
fn temporal_conv_matches_stock_conv2d_and_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    // The first layer's shape (G = 1, 8 filters of 64 taps over 5 rows) and the separable
    // conv's (G = F = 4, K = 16), plus an odd kernel that takes the generic path.
    for (n, g, h, t, f, k, input_grad) in [
        (3, 1, 5, 128, 8, 64, false),
        (2, 4, 1, 32, 4, 16, true),
        (2, 2, 3, 20, 4, 7, true),
        (1, 1, 2, 12, 2, 64, true),
    ] {
        let x = randn(&mut rng, &[n, g, h, t]);
        let w = randn(&mut rng, &[f, k]);
        let ours = move |a: &[Tensor]| TemporalConv { input_grad }.apply(&a[0], &a[1]).unwrap();
        let (yo, go) = run(&[x.clone(), w.clone()], 7, &ours);
        let (ys, gs) = run(&[x.clone(), w.clone()], 7, &|a: &[Tensor]| stock_temporal(&a[0], &a[1]));
        assert!(rel_err(&yo, &ys) < 1e-5, "forward differs for {:?}", (n, g, h, t, f, k));
        assert!(rel_err(go[1].as_ref().unwrap(), gs[1].as_ref().unwrap()) < 1e-5, "weight grad");
        if input_grad {
            assert!(rel_err(go[0].as_ref().unwrap(), gs[0].as_ref().unwrap()) < 1e-5, "input grad");
            let entries = [0, x.elem_count() / 2, x.elem_count() - 1];
            let fd = finite_diff(&[x.clone(), w.clone()], 0, 7, &ours, &entries, 1e-2);
            let an: Vec<f32> = entries.iter().map(|&e| go[0].as_ref().unwrap()[e]).collect();
            assert!(rel_err(&an, &fd) < 2e-3, "input grad vs finite differences: {an:?} {fd:?}");
        } else {
            assert!(go[0].is_none(), "the first layer must not compute an input gradient");
        }
        let entries = [0, k / 2, f * k - 1];
        let fd = finite_diff(&[x.clone(), w.clone()], 1, 7, &ours, &entries, 1e-2);
        let an: Vec<f32> = entries.iter().map(|&e| go[1].as_ref().unwrap()[e]).collect();
        assert!(rel_err(&an, &fd) < 2e-3, "weight grad vs finite differences: {an:?} {fd:?}");
    }
}

#[test]
fn keras_same_padding_is_asymmetric() {
    // A delta at t = 0 with a 4-tap kernel [1, 2, 3, 4]: Keras pads 1 left, 2 right, so
    // out[0] = w[1] * x[0] = 2 and out[t] = 0 for t > 0 ... and a delta at the end gives w[2].
    let mut x = vec![0f32; 8];
    x[0] = 1.0;
    x[7] = 1.0;
    let x = Tensor::from_vec(x, (1, 1, 1, 8), &Device::Cpu).unwrap();
    let w = Tensor::from_vec(vec![1f32, 2.0, 3.0, 4.0], (1, 4), &Device::Cpu).unwrap();
    let y = vec(&TemporalConv { input_grad: false }.apply(&x, &w).unwrap());
    // out[t] = sum_j w[j] x[t + j - 1]: out[0] = w1, out[7] = w0 (x[6]=0) + w1 x[7]... computed:
    let expected: Vec<f32> = (0..8i32)
        .map(|t| {
            (0..4i32)
                .map(|j| {
                    let s = t + j - 1;
                    if (0..8).contains(&s) && (s == 0 || s == 7) { (j + 1) as f32 } else { 0.0 }
                })
                .sum()
        })
        .collect();
    assert_eq!(y, expected);
    assert_eq!(y[0], 2.0);
    assert_eq!(y[6], 3.0);
    assert_eq!(y[7], 2.0);
}

#[test]
fn channel_mix_matches_stock_conv2d_and_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    // Depthwise spatial (G = F1, D = 2, H = electrodes) and the pointwise conv (G = 1).
    for (n, g, h, t, o) in [(3, 4, 9, 128, 8), (2, 1, 16, 32, 16), (2, 3, 5, 13, 3)] {
        let x = randn(&mut rng, &[n, g, h, t]);
        let w = randn(&mut rng, &[o, h]);
        let ours = |a: &[Tensor]| ChannelMix { input_grad: true }.apply(&a[0], &a[1]).unwrap();
        let (yo, go) = run(&[x.clone(), w.clone()], 9, &ours);
        let (ys, gs) = run(&[x.clone(), w.clone()], 9, &|a: &[Tensor]| stock_mix(&a[0], &a[1]));
        assert!(rel_err(&yo, &ys) < 1e-5);
        assert!(rel_err(go[0].as_ref().unwrap(), gs[0].as_ref().unwrap()) < 1e-5);
        assert!(rel_err(go[1].as_ref().unwrap(), gs[1].as_ref().unwrap()) < 1e-5);
        for (which, len) in [(0, x.elem_count()), (1, w.elem_count())] {
            let entries = [0, len / 3, len - 1];
            let fd = finite_diff(&[x.clone(), w.clone()], which, 9, &ours, &entries, 1e-2);
            let an: Vec<f32> = entries.iter().map(|&e| go[which].as_ref().unwrap()[e]).collect();
            assert!(rel_err(&an, &fd) < 2e-3, "{which}: {an:?} vs {fd:?}");
        }
    }
}

#[test]
fn batch_norm_matches_stock_ops_and_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for (n, f, h, w) in [(4, 3, 2, 16), (3, 2, 1, 9)] {
        let x = (randn(&mut rng, &[n, f, h, w]) * 3.0).unwrap().affine(1.0, 0.5).unwrap();
        let gamma = randn(&mut rng, &[f]).affine(1.0, 1.5).unwrap();
        let beta = randn(&mut rng, &[f]);
        let ours = |a: &[Tensor]| BatchNorm::train(1e-3).0.apply(&a[0], &a[1], &a[2]).unwrap();
        let ins = [x.clone(), gamma.clone(), beta.clone()];
        let (yo, go) = run(&ins, 11, &ours);
        let (ys, gs) = run(&ins, 11, &|a: &[Tensor]| stock_bn(&a[0], &a[1], &a[2], 1e-3));
        assert!(rel_err(&yo, &ys) < 1e-5);
        for (i, (a, b)) in go.iter().zip(&gs).enumerate() {
            assert!(rel_err(a.as_ref().unwrap(), b.as_ref().unwrap()) < 1e-4, "grad {i}");
        }
        let entries = [0, 5, n * f * h * w - 1];
        let fd = finite_diff(&ins, 0, 11, &ours, &entries, 1e-2);
        let an: Vec<f32> = entries.iter().map(|&e| go[0].as_ref().unwrap()[e]).collect();
        assert!(rel_err(&an, &fd) < 5e-3, "{an:?} vs {fd:?}");
        let fd = finite_diff(&ins, 1, 11, &ours, &[0, f - 1], 1e-2);
        assert!(rel_err(&[go[1].as_ref().unwrap()[0], go[1].as_ref().unwrap()[f - 1]], &fd) < 5e-3);
    }
}

#[test]
fn batch_norm_saves_biased_batch_statistics_and_uses_running_ones_in_inference() {
    let x = Tensor::from_vec(vec![1f32, 3.0, 5.0, 7.0, 10.0, 10.0, 10.0, 14.0], (2, 2, 1, 2), &Device::Cpu).unwrap();
    let g = Tensor::ones(2, candle_core::DType::F32, &Device::Cpu).unwrap();
    let b = Tensor::zeros(2, candle_core::DType::F32, &Device::Cpu).unwrap();
    let (op, saved) = BatchNorm::train(1e-3);
    op.apply(&x, &g, &b).unwrap();
    let st = saved.lock().unwrap().clone();
    // channel 0: 1, 3, 10, 10 -> mean 6, biased var (25 + 9 + 16 + 16) / 4 = 16.5
    assert_eq!(st.mean[0], 6.0);
    assert_eq!(st.var[0], 16.5);
    let y = vec(&BatchNorm::eval(1e-3, vec![1.0, 0.0], vec![4.0, 1.0]).apply(&x, &g, &b).unwrap());
    assert!((y[0] - (0.0 / (4.001f32).sqrt())).abs() < 1e-6);
    assert!((y[1] - 2.0 / (4.001f32).sqrt()).abs() < 1e-6);
    let _ = D::Minus1;
}

#[test]
fn filter_pair_kernels_give_the_same_bits_as_one_filter_at_a_time() {
    // With 8 filters per input map the kernels process filters in pairs (shared loads); with
    // one filter per call they take the single-filter path. Sums are in the same order, so
    // outputs and weight gradients must be bit-identical, not merely close.
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for (k, t) in [(64usize, 128usize), (32, 64), (64, 40)] {
        let x = randn(&mut rng, &[3, 1, 4, t]);
        let w = randn(&mut rng, &[8, k]);
        let op = |a: &[Tensor]| TemporalConv { input_grad: false }.apply(&a[0], &a[1]).unwrap();
        let (y_all, g_all) = run(&[x.clone(), w.clone()], 5, &op);
        let r_all = {
            let mut r = ChaCha8Rng::seed_from_u64(5);
            vec(&randn(&mut r, &[3, 8, 4, t]))
        };
        for f in 0..8 {
            let wf = w.narrow(0, f, 1).unwrap();
            let vw = Var::from_tensor(&wf).unwrap();
            let y = TemporalConv { input_grad: false }.apply(&x, vw.as_tensor()).unwrap();
            let yv = vec(&y);
            let per = 4 * t;
            for n in 0..3 {
                assert_eq!(&yv[n * per..(n + 1) * per], &y_all[(n * 8 + f) * per..(n * 8 + f + 1) * per], "filter {f}");
            }
            // Same upstream gradient slice -> the same weight-gradient bits.
            let rf: Vec<f32> = (0..3).flat_map(|n| r_all[(n * 8 + f) * per..(n * 8 + f + 1) * per].to_vec()).collect();
            let rt = Tensor::from_vec(rf, (3, 1, 4, t), &Device::Cpu).unwrap();
            let g = (&y * &rt).unwrap().sum_all().unwrap().backward().unwrap();
            let gw = vec(g.get(vw.as_tensor()).unwrap());
            assert_eq!(&gw[..], &g_all[1].as_ref().unwrap()[f * k..(f + 1) * k], "weight grad of filter {f}");
        }
    }
}
