//! The statistics against scipy 1.17.1 (values printed by scipy.special.betainc,
//! scipy.stats.t.cdf / t.ppf, ttest_rel and wilcoxon(method="exact")).

use report::stats::*;

fn close(a: f64, b: f64, tol: f64) {
    assert!((a - b).abs() <= tol * b.abs().max(1e-300), "{a} vs {b} (rel tol {tol})");
}

#[test]
fn incomplete_beta_matches_scipy() {
    let cases = [
        (0.5, 0.5, 0.3, 0.36901011956554536),
        (2.0, 3.0, 0.4, 0.5247999999999999),
        (5.5, 0.5, 0.9, 0.2925184553957732),
        (10.0, 20.0, 0.25, 0.16630494959787945),
        (0.1, 7.0, 0.01, 0.7961237717987596),
    ];
    for (a, b, x, want) in cases {
        close(beta_inc(a, b, x), want, 1e-12);
    }
    assert_eq!(beta_inc(2.0, 3.0, 0.0), 0.0);
    assert_eq!(beta_inc(2.0, 3.0, 1.0), 1.0);
}

#[test]
fn student_t_matches_scipy() {
    for (t, df, want) in [
        (0.5, 3.0, 0.6742760175759245),
        (-1.7, 7.0, 0.0664644483912776),
        (2.2, 11.0, 0.9749569445090979),
        (4.0, 2.0, 0.9714045207910317),
        (0.0, 5.0, 0.5),
    ] {
        close(t_cdf(t, df), want, 1e-12);
    }
    for (p, df, want) in [
        (0.975, 1.0, 12.706204736174694),
        (0.975, 4.0, 2.7764451051977934),
        (0.975, 11.0, 2.200985160091639),
        (0.9, 30.0, 1.3104150253913955),
    ] {
        close(t_quantile(p, df), want, 1e-10);
    }
}

#[test]
fn paired_t_matches_scipy_ttest_rel() {
    let x = [0.613, 0.551, 0.724, 0.482, 0.668, 0.597, 0.703, 0.529, 0.636, 0.585, 0.694, 0.571];
    let y = [0.520, 0.507, 0.601, 0.493, 0.555, 0.574, 0.588, 0.502, 0.619, 0.512, 0.606, 0.596];
    let r = paired_t(&x, &y).unwrap();
    close(r.t, 3.853741462272886, 1e-10);
    close(r.p, 0.002682120218885462, 1e-9);
    assert_eq!((r.n, r.df), (12, 11.0));
    let r = paired_t(&[1.3, 2.1, 0.4, 3.3, 1.9, 2.8, 0.7], &[1.1, 2.5, 0.1, 2.0, 1.2, 2.9, 0.2]).unwrap();
    close(r.t, 1.7076354009329509, 1e-10);
    close(r.p, 0.1385710257487916, 1e-9);
    let r = paired_t(&[0.2, -0.5, 0.33, -0.41, 0.07, -0.12, 0.9, -0.66, 0.25, -0.01], &[0.0; 10]).unwrap();
    close(r.p, 0.973258984994065, 1e-9);
    assert!(paired_t(&[1.0], &[0.0]).is_none(), "one pair: no test");
    assert!(paired_t(&[1.0, 2.0], &[0.0, 1.0]).is_none(), "constant differences: t undefined");
}

#[test]
fn wilcoxon_matches_scipy_exact() {
    let x = [0.613, 0.551, 0.724, 0.482, 0.668, 0.597, 0.703, 0.529, 0.636, 0.585, 0.694, 0.571];
    let y = [0.520, 0.507, 0.601, 0.493, 0.555, 0.574, 0.588, 0.502, 0.619, 0.512, 0.606, 0.596];
    let w = wilcoxon_exact(&x, &y).unwrap();
    assert_eq!((w.statistic, w.n, w.ties), (5.0, 12, false));
    close(w.p, 0.0048828125, 1e-12);
    let w = wilcoxon_exact(&[1.3, 2.1, 0.4, 3.3, 1.9, 2.8, 0.7], &[1.1, 2.5, 0.1, 2.0, 1.2, 2.9, 0.2]).unwrap();
    assert_eq!(w.statistic, 5.0);
    close(w.p, 0.15625, 1e-12);
    let w = wilcoxon_exact(&[5.0, 6.0, 7.0, 8.0, 9.0], &[4.0, 4.5, 5.5, 6.0, 6.5]).unwrap();
    assert_eq!(w.statistic, 0.0);
    close(w.p, 0.0625, 1e-12);
    // The centre of the distribution: p = 1.
    let w = wilcoxon_exact(&[0.2, -0.5, 0.33, -0.41, 0.07, -0.12, 0.9, -0.66, 0.25, -0.01], &[0.0; 10]).unwrap();
    assert_eq!(w.statistic, 27.0);
    close(w.p, 1.0, 1e-12);
}

#[test]
fn wilcoxon_drops_zeros_and_limits_n() {
    let w = wilcoxon_exact(&[1.0, 2.0, 3.0], &[1.0, 1.0, 1.0]).unwrap();
    assert_eq!(w.n, 2);
    assert!(wilcoxon_exact(&[1.0, 2.0], &[1.0, 2.0]).is_none());
    let big: Vec<f64> = (0..26).map(|i| i as f64 + 1.0).collect();
    assert!(wilcoxon_exact(&big, &vec![0.0; 26]).is_none());
    assert!(wilcoxon_exact(&big[..25], &[0.0; 25]).is_some());
}

#[test]
fn descriptive_statistics() {
    assert_eq!(mean(&[]), None);
    close(std_dev(&[1.0, 2.0, 3.0, 4.0], 0).unwrap(), 1.118033988749895, 1e-14);
    close(std_dev(&[1.0, 2.0, 3.0, 4.0], 1).unwrap(), 1.2909944487358056, 1e-14);
    let (m, ci) = mean_ci(&[1.0, 2.0, 3.0, 4.0], 0.95).unwrap();
    let half = 3.1824463052837078 * 1.2909944487358056 / 2.0; // t.ppf(0.975, 3)
    assert_eq!(m, 2.5);
    let (lo, hi) = ci.unwrap();
    close(lo, 2.5 - half, 1e-9);
    close(hi, 2.5 + half, 1e-9);
    assert_eq!(mean_ci(&[1.0], 0.95), Some((1.0, None)));
    close(trapezoid(&[0.0, 1.0, 3.0], &[0.0, 2.0, 2.0]), 5.0, 1e-15);
}

#[test]
fn power_quantiles_and_mean_test_match_scipy() {
    for (df, want) in
        [(1.0, 1.3763819204711738), (2.0, 1.0606601717798214), (4.0, 0.9409645772351816), (11.0, 0.8755299780738819)]
    {
        close(t_quantile(0.8, df), want, 1e-10);
    }
    let d = [0.12, -0.03, 0.25, 0.08, 0.19];
    let r = mean_test(&d, 0.95).unwrap();
    close(r.t.unwrap(), 2.547200456510936, 1e-10);
    close(r.p.unwrap(), 0.06349369806753093, 1e-9);
    let (lo, hi) = r.ci.unwrap();
    close(lo, -0.010979837518601099, 1e-9);
    close(hi, 0.2549798375186011, 1e-9);
    let one = mean_test(&[0.4], 0.95).unwrap();
    assert_eq!((one.n, one.sd, one.ci, one.t, one.p), (1, None, None, None, None));
    let flat = mean_test(&[0.2, 0.2, 0.2], 0.95).unwrap();
    assert_eq!((flat.t, flat.p), (None, None), "equal values: t undefined");
    assert!(mean_test(&[], 0.95).is_none());
}

#[test]
fn minimum_detectable_difference_is_the_t_sum_times_the_standard_error() {
    // (t.ppf(0.975, n-1) + t.ppf(0.8, n-1)) * sd / sqrt(n), scipy; the exact noncentral-t power
    // at the n = 5 value is 0.791 (scipy.stats.nct), the approximation's known shortfall.
    let sd = std_dev(&[0.12, -0.03, 0.25, 0.08, 0.19], 1).unwrap();
    close(min_detectable_difference(sd, 5, 0.05, 0.8).unwrap(), 0.1780480134955864, 1e-9);
    close(min_detectable_difference(1.0, 2, 0.05, 0.8).unwrap(), 9.957892521561483, 1e-9);
    close(min_detectable_difference(1.0, 3, 0.05, 0.8).unwrap(), 3.096510147446125, 1e-9);
    assert!(min_detectable_difference(1.0, 1, 0.05, 0.8).is_none());
}

#[test]
fn sign_test_matches_scipy_binomtest() {
    for (k, n, want) in [
        (10, 12, 0.03857421875),
        (9, 12, 0.14599609375),
        (6, 6, 0.03125),
        (5, 5, 0.0625),
        (3, 7, 1.0),
        (0, 8, 0.0078125),
        (4, 8, 1.0),
        (11, 12, 0.00634765625),
    ] {
        close(binomial_half_two_sided(k, n), want, 1e-10);
    }
    let s = sign_test(&[0.3, -0.1, 0.0, 0.2, 0.5, 0.1, 0.4, 0.2]).unwrap();
    assert_eq!((s.n, s.positive, s.negative), (7, 6, 1), "the zero is dropped");
    close(s.p, 0.125, 1e-10);
    assert!(sign_test(&[0.0, 0.0]).is_none());
    // The fewest positives of n that reach p < 0.05 (scipy: smallest k > n/2 with binomtest < 0.05).
    for (n, want) in [(5, None), (6, Some(6)), (8, Some(8)), (12, Some(10)), (20, Some(15))] {
        assert_eq!(sign_test_min_positive(n, 0.05), want, "n = {n}");
    }
}

#[test]
fn least_squares_slope_matches_scipy_linregress() {
    let x = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5];
    let y = [2.5, 3.0, 3.7, 2.4, 3.4, 1.9];
    close(ols_slope(&x, &y).unwrap(), -0.8857142857142859, 1e-10);
    assert!(ols_slope(&[0.3, 0.3], &[1.0, 2.0]).is_none(), "one distinct x: no slope");
}
