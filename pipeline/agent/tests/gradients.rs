//! The hand-written backward passes against finite differences of independent f64 forwards:
//! the MLP (parameter and input gradients, all shapes of the matrix kernels) and the
//! squashed Gaussian (log-prob correction, clamp).
//!
//! Tolerances: the crate computes in f32 (relative rounding ~6e-8 per operation, sums of a
//! few hundred terms), the references in f64 with central differences at h = 1e-6 (error
//! ~h^2 plus 1e-16 / h ~ 1e-10), so agreement to ~1e-5 of the gradient's scale is what f32
//! allows; the bounds below leave a factor of 10-100 over the errors measured.

mod common;

use agent::mlp::{Mlp, Wanted};
use agent::policy::{Squash, SquashCorrection};
use common::*;

/// Gradients of `L = sum(out * dout)` from the crate's passes: parameters and input columns.
fn ours(
    sizes: &[usize],
    p: &[f32],
    x: &[f32],
    rows: usize,
    dout: &[f32],
    cols: std::ops::Range<usize>,
    threads: usize,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let mlp = Mlp::new(sizes[0], &sizes[1..sizes.len() - 1], sizes[sizes.len() - 1]);
    let mut acts = mlp.acts(rows + 3); // more capacity than rows: passes use the first rows
    let mut scratch = mlp.scratch(rows);
    mlp.forward(threads, p, x, rows, &mut acts).unwrap();
    let out = acts.output()[..rows * mlp.outputs()].to_vec();
    let mut grads = vec![f32::NAN; p.len()];
    let mut dx = vec![f32::NAN; rows * cols.len()];
    let want = Wanted { grads: Some(&mut grads), dx: Some((&mut dx, cols)) };
    mlp.backward(threads, p, x, rows, &acts, dout, &mut scratch, want).unwrap();
    (out, grads, dx)
}

fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0f64, |a, x| a.max(x.abs()))
}

fn assert_close(name: &str, ours: &[f32], reference: &[f64], rel: f64) {
    assert_eq!(ours.len(), reference.len(), "{name}: length");
    let scale = max_abs(reference).max(1e-12);
    let worst = ours.iter().zip(reference).map(|(&a, &b)| (a as f64 - b).abs()).fold(0f64, f64::max);
    println!("{name}: max |error| / scale = {:.2e} (scale {scale:.3})", worst / scale);
    assert!(worst <= rel * scale, "{name}: max error {worst:e} > {rel:e} x {scale}");
}

#[test]
fn mlp_gradients_match_finite_differences() {
    // hidden widths >= 16 take the AVX-512 kernel (where present), the 3 outputs and the
    // 5 inputs the gemm crate: both paths are checked.
    let sizes = [5, 20, 33, 3];
    let rows = 14;
    let mut rng = TestRng(1);
    let p = rng.vec(n_params(&sizes), 0.4);
    let x = rng.vec(rows * sizes[0], 1.0);
    let dout = rng.vec(rows * 3, 1.0);
    let loss = |p: &[f64], x: &[f64]| -> f64 {
        mlp_out(&sizes, p, x, rows).iter().zip(&f64s(&dout)).map(|(o, d)| o * d).sum()
    };
    let (pd, xd) = (f64s(&p), f64s(&x));
    let fd_p = fd_grad(&pd, 1e-6, |q| loss(q, &xd));
    let fd_x = fd_grad(&xd, 1e-6, |y| loss(&pd, y));
    // the f64 analytic backward (used for the large shapes below) is itself right
    let (ap, ax) = mlp_backward(&sizes, &pd, &xd, rows, &f64s(&dout));
    assert!(ap.iter().zip(&fd_p).all(|(a, b)| (a - b).abs() < 1e-7 * (1.0 + b.abs())));
    assert!(ax.iter().zip(&fd_x).all(|(a, b)| (a - b).abs() < 1e-7 * (1.0 + b.abs())));

    let (out, grads, dx) = ours(&sizes, &p, &x, rows, &dout, 0..5, 1);
    assert_close("output", &out, &mlp_out(&sizes, &pd, &xd, rows), 1e-5);
    assert_close("parameter gradient", &grads, &fd_p, 1e-5);
    assert_close("input gradient", &dx, &fd_x, 1e-5);
    // a column range of the input gradient (the critic's action columns)
    let (_, _, dx_cols) = ours(&sizes, &p, &x, rows, &dout, 2..4, 1);
    let want: Vec<f64> = (0..rows).flat_map(|r| fd_x[r * 5 + 2..r * 5 + 4].to_vec()).collect();
    assert_close("input gradient, columns 2..4", &dx_cols, &want, 1e-5);
}

#[test]
fn mlp_gradients_at_sac_sizes_match_the_f64_backward() {
    // SAC's shapes (obs 56 + act 7 critic, [256, 256]) at batch 256; 530 rows, so that the
    // weight gradients sum over more than one 512-deep block of the kernel; 600 inputs, so
    // that the first layer's forward does (and applies bias + ReLU after the last block).
    for (sizes, rows) in [([63usize, 256, 256, 1], 256usize), ([56, 256, 256, 14], 530), ([600, 32, 24, 2], 40)] {
        let mut rng = TestRng(rows as u64);
        let p = rng.vec(n_params(&sizes), 1.0 / 16.0);
        let x = rng.vec(rows * sizes[0], 1.0);
        let dout = rng.vec(rows * sizes[3], 1.0);
        let (pd, xd) = (f64s(&p), f64s(&x));
        let (rp, rx) = mlp_backward(&sizes, &pd, &xd, rows, &f64s(&dout));
        let (out, grads, dx) = ours(&sizes, &p, &x, rows, &dout, 0..sizes[0], 1);
        assert_close(&format!("{sizes:?} x {rows}: output"), &out, &mlp_out(&sizes, &pd, &xd, rows), 1e-5);
        assert_close(&format!("{sizes:?} x {rows}: parameter gradient"), &grads, &rp, 1e-5);
        assert_close(&format!("{sizes:?} x {rows}: input gradient"), &dx, &rx, 1e-5);
        // the thread count does not change a bit
        let (out2, grads2, dx2) = ours(&sizes, &p, &x, rows, &dout, 0..sizes[0], 2);
        assert!(out == out2 && grads == grads2 && dx == dx2, "1 vs 2 threads differ");
    }
}

#[test]
fn mlp_rejects_bad_shapes() {
    let mlp = Mlp::new(3, &[4], 2);
    let p = vec![0.0; mlp.n_params()];
    let mut acts = mlp.acts(2);
    assert!(mlp.forward(1, &p[1..], &[0.0; 6], 2, &mut acts).is_err(), "short parameters");
    assert!(mlp.forward(1, &p, &[0.0; 5], 2, &mut acts).is_err(), "short input");
    assert!(mlp.forward(1, &p, &[0.0; 9], 3, &mut acts).is_err(), "more rows than buffers");
    mlp.forward(1, &p, &[0.0; 6], 2, &mut acts).unwrap();
    let mut s = mlp.scratch(2);
    let mut dx = vec![0.0; 2];
    let want = Wanted { grads: None, dx: Some((&mut dx, 2..4)) };
    assert!(mlp.backward(1, &p, &[0.0; 6], 2, &acts, &[0.0; 4], &mut s, want).is_err(), "columns past the inputs");
}

const LO: f64 = -1.5;
const HI: f64 = 0.5;

#[test]
fn squashed_gaussian_matches_finite_differences() {
    squashed_gaussian_matches_finite_differences_with(SquashCorrection::Epsilon);
    squashed_gaussian_matches_finite_differences_with(SquashCorrection::Exact);
}

fn squashed_gaussian_matches_finite_differences_with(correction: SquashCorrection) {
    let epsilon = correction == SquashCorrection::Epsilon;
    let (rows, a) = (9, 3);
    let mut rng = TestRng(3);
    // raw log stds in [-2.5, 1.5]: inside and beyond both clamp bounds, kept 1e-3 away from
    // them (the clamp has no derivative there)
    let mut head = vec![0f32; rows * 2 * a];
    for r in 0..rows {
        for j in 0..a {
            head[r * 2 * a + j] = (1.5 * rng.sym()) as f32;
            let mut ls = -0.5 + 2.0 * rng.sym();
            if (ls - LO).abs() < 1e-3 || (ls - HI).abs() < 1e-3 {
                ls += 0.01;
            }
            head[r * 2 * a + a + j] = ls as f32;
        }
    }
    let eps: Vec<f32> = (0..rows * a).map(|_| rng.normal() as f32).collect();
    let dact = rng.vec(rows * a, 1.0);
    let dlogp = 0.37f32;
    let sq = Squash { act_dim: a, log_std_min: LO as f32, log_std_max: HI as f32, correction };
    let (mut act, mut logp) = (vec![0f32; rows * a], vec![0f32; rows]);
    sq.sample(&head, &eps, rows, &mut act, &mut logp).unwrap();
    let (ra, rl) = squash(&f64s(&head), &f64s(&eps), rows, a, LO, HI, epsilon);
    assert_close("actions", &act, &ra, 1e-6);
    assert_close("log-probabilities", &logp, &rl, 1e-5);
    assert!(act.iter().all(|v| (-1.0..=1.0).contains(v)));

    let loss = |h: &[f64]| {
        let (a2, l2) = squash(h, &f64s(&eps), rows, a, LO, HI, epsilon);
        a2.iter().zip(&dact).map(|(x, &d)| x * d as f64).sum::<f64>() + dlogp as f64 * l2.iter().sum::<f64>()
    };
    let fd = fd_grad(&f64s(&head), 1e-6, loss);
    let mut dhead = vec![f32::NAN; rows * 2 * a];
    sq.backward(&head, &eps, &act, rows, &dact, dlogp, &mut dhead).unwrap();
    assert_close("head gradient", &dhead, &fd, 1e-5);
    // clamped log stds get no gradient
    for r in 0..rows {
        for j in 0..a {
            let ls = head[r * 2 * a + a + j] as f64;
            if !(LO..=HI).contains(&ls) {
                assert_eq!(dhead[r * 2 * a + a + j], 0.0);
            }
        }
    }
    let mut mean = vec![0f32; rows * a];
    sq.mean_action(&head, rows, &mut mean).unwrap();
    assert!((0..rows * a).all(|i| mean[i] == head[(i / a) * 2 * a + i % a].tanh()));
}

/// A saturated action (tanh is 1 in f32): SB3's epsilon leaves the entropy term no gradient
/// on the mean, the exact correction pulls it back toward 0 (descending `dlogp log pi`).
#[test]
fn only_the_exact_correction_pulls_a_saturated_mean_back() {
    let head = [12.0f32, -1.0];
    let eps = [0.5f32];
    let grad = |correction| {
        let sq = Squash { act_dim: 1, log_std_min: -20.0, log_std_max: 2.0, correction };
        let (mut act, mut logp) = ([0f32; 1], [0f32; 1]);
        sq.sample(&head, &eps, 1, &mut act, &mut logp).unwrap();
        assert_eq!(act[0], 1.0);
        let mut dhead = [0f32; 2];
        sq.backward(&head, &eps, &act, 1, &[0.0], 1.0, &mut dhead).unwrap();
        (logp[0], dhead[0])
    };
    let (lp_eps, g_eps) = grad(SquashCorrection::Epsilon);
    let (lp_exact, g_exact) = grad(SquashCorrection::Exact);
    assert_eq!(g_eps, 0.0, "SB3's epsilon: no gradient in saturation");
    assert!((g_exact - 2.0).abs() < 1e-6, "exact: d(-ln(1 - tanh^2))/du = 2 tanh(u) = 2, got {g_exact}");
    // u = 12 + 0.5 / e: ln(1 - tanh^2) = 2 (ln 2 - u - softplus(-2u)), the epsilon caps it at ln(1e-6)
    let u = 12.0 + 0.5 * (-1.0f64).exp();
    let exact = 2.0 * (2f64.ln() - u - (-2.0 * u).exp().ln_1p());
    let gauss = -0.125 + 1.0 - 0.918_938_5f64;
    assert!((f64::from(lp_exact) - (gauss - exact)).abs() < 1e-3, "{lp_exact}");
    assert!((f64::from(lp_eps) - (gauss - 1e-6f64.ln())).abs() < 1e-3, "{lp_eps}");
}

#[test]
fn squashed_gaussian_survives_saturation() {
    // |u| large: tanh is +-1 in f32, the log-prob stays finite thanks to SB3's 1e-6
    let sq = Squash { act_dim: 1, log_std_min: -20.0, log_std_max: 2.0, correction: SquashCorrection::Epsilon };
    let head = [40.0f32, 2.0, -40.0, -30.0];
    let eps = [3.0f32, -3.0];
    let (mut act, mut logp) = ([0f32; 2], [0f32; 2]);
    sq.sample(&head, &eps, 2, &mut act, &mut logp).unwrap();
    assert_eq!(act, [1.0, -1.0]);
    assert!(logp.iter().all(|v| v.is_finite()));
    let mut dhead = [0f32; 4];
    sq.backward(&head, &eps, &act, 2, &[1.0, 1.0], 1.0, &mut dhead).unwrap();
    assert!(dhead.iter().all(|v| v.is_finite()));
    let bad = Squash { log_std_min: 1.0, log_std_max: -1.0, ..sq };
    assert!(bad.sample(&head, &eps, 2, &mut act, &mut logp).is_err(), "inverted bounds");
    assert!(sq.sample(&head[..3], &eps, 2, &mut act, &mut logp).is_err(), "short head");
}
