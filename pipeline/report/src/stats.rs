//! The statistics the report needs, implemented here rather than pulled in: a few dozen lines
//! each, checked against scipy in the tests. Student's t distribution goes through the
//! regularised incomplete beta function, the Wilcoxon signed-rank test is exact (the full
//! permutation distribution of the rank sum), as scipy computes it for small samples; so is the
//! sign test (the binomial at 1/2).

/// Arithmetic mean; `None` for no values.
pub fn mean(x: &[f64]) -> Option<f64> {
    (!x.is_empty()).then(|| x.iter().sum::<f64>() / x.len() as f64)
}

/// Median (the mean of the middle two for an even count); `None` for no values.
pub fn median(x: &[f64]) -> Option<f64> {
    let mut v = x.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(v[n / 2]),
        _ => Some((v[n / 2 - 1] + v[n / 2]) / 2.0),
    }
}

/// Standard deviation with `ddof` delta degrees of freedom (0: population, 1: sample);
/// `None` when there are not more than `ddof` values.
pub fn std_dev(x: &[f64], ddof: usize) -> Option<f64> {
    if x.len() <= ddof {
        return None;
    }
    let m = mean(x)?;
    let ss: f64 = x.iter().map(|v| (v - m) * (v - m)).sum();
    Some((ss / (x.len() - ddof) as f64).sqrt())
}

/// ln Γ(x) for x > 0 (Lanczos, g = 7, 9 terms; relative error ~1e-15).
pub fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    // The published Lanczos coefficients, digits as printed.
    #[allow(clippy::excessive_precision)]
    const C: [f64; 9] = [
        0.999_999_999_999_809_93,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_13,
        -176.615_029_162_140_59,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_571_6e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection: Γ(x) Γ(1 - x) = π / sin(πx).
        return (std::f64::consts::PI / (std::f64::consts::PI * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + G + 0.5;
    for (i, c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// Continued fraction of the incomplete beta function (modified Lentz).
fn beta_cf(a: f64, b: f64, x: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let (qab, qap, qam) = (a + b, a + 1.0, a - 1.0);
    let mut c = 1.0;
    let mut d = 1.0 - qab * x / qap;
    if d.abs() < TINY {
        d = TINY;
    }
    d = 1.0 / d;
    let mut h = d;
    for m in 1..=1000 {
        let m = m as f64;
        let m2 = 2.0 * m;
        let aa = m * (b - m) * x / ((qam + m2) * (a + m2));
        d = 1.0 + aa * d;
        d = if d.abs() < TINY { TINY } else { d };
        c = 1.0 + aa / c;
        c = if c.abs() < TINY { TINY } else { c };
        d = 1.0 / d;
        h *= d * c;
        let aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2));
        d = 1.0 + aa * d;
        d = if d.abs() < TINY { TINY } else { d };
        c = 1.0 + aa / c;
        c = if c.abs() < TINY { TINY } else { c };
        d = 1.0 / d;
        let del = d * c;
        h *= del;
        if (del - 1.0).abs() < 1e-16 {
            break;
        }
    }
    h
}

/// The regularised incomplete beta function I_x(a, b), for a, b > 0 and x in [0, 1].
pub fn beta_inc(a: f64, b: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let ln_front = ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln();
    let front = ln_front.exp();
    if x < (a + 1.0) / (a + b + 2.0) { front * beta_cf(a, b, x) / a } else { 1.0 - front * beta_cf(b, a, 1.0 - x) / b }
}

/// CDF of Student's t distribution with `df` degrees of freedom.
pub fn t_cdf(t: f64, df: f64) -> f64 {
    let tail = 0.5 * beta_inc(df / 2.0, 0.5, df / (df + t * t));
    if t > 0.0 { 1.0 - tail } else { tail }
}

/// Two-sided p-value of a t statistic: P(|T| >= |t|).
pub fn t_two_sided_p(t: f64, df: f64) -> f64 {
    beta_inc(df / 2.0, 0.5, df / (df + t * t))
}

/// Quantile of Student's t (inverse CDF) for p in (0, 1), by bisection on [`t_cdf`].
pub fn t_quantile(p: f64, df: f64) -> f64 {
    if p == 0.5 {
        return 0.0;
    }
    if p < 0.5 {
        return -t_quantile(1.0 - p, df);
    }
    let mut hi = 1.0;
    while t_cdf(hi, df) < p && hi < 1e12 {
        hi *= 2.0;
    }
    let mut lo = 0.0;
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if t_cdf(mid, df) < p { lo = mid } else { hi = mid }
    }
    0.5 * (lo + hi)
}

/// Mean with a t-based confidence interval: (mean, low, high); the interval is `None` with
/// fewer than two values.
pub fn mean_ci(x: &[f64], level: f64) -> Option<(f64, Option<(f64, f64)>)> {
    let m = mean(x)?;
    let interval = std_dev(x, 1).map(|sd| {
        let q = t_quantile(0.5 + level / 2.0, (x.len() - 1) as f64);
        let half = q * sd / (x.len() as f64).sqrt();
        (m - half, m + half)
    });
    Some((m, interval))
}

/// Result of a paired t-test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairedT {
    pub n: usize,
    pub mean_diff: f64,
    pub t: f64,
    pub df: f64,
    /// Two-sided p-value.
    pub p: f64,
}

/// Paired two-sided t-test of x - y (scipy.stats.ttest_rel); `None` with fewer than two pairs
/// or when all differences are equal (t undefined).
pub fn paired_t(x: &[f64], y: &[f64]) -> Option<PairedT> {
    let d: Vec<f64> = x.iter().zip(y).map(|(a, b)| a - b).collect();
    let sd = std_dev(&d, 1)?;
    if sd == 0.0 {
        return None;
    }
    let m = mean(&d)?;
    let n = d.len();
    let t = m / (sd / (n as f64).sqrt());
    let df = (n - 1) as f64;
    Some(PairedT { n, mean_diff: m, t, df, p: t_two_sided_p(t, df) })
}

/// Result of a Wilcoxon signed-rank test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wilcoxon {
    /// Pairs with a non-zero difference (zeros are dropped, scipy's `zero_method="wilcox"`).
    pub n: usize,
    /// Rank sum of the positive differences.
    pub w_plus: f64,
    /// min(W+, W-), what scipy reports as the statistic.
    pub statistic: f64,
    /// Exact two-sided p-value.
    pub p: f64,
    /// Whether |differences| had ties (the exact distribution is then conditional on the
    /// mid-ranks; scipy would switch to the normal approximation).
    pub ties: bool,
}

/// Largest number of non-zero pairs the exact test enumerates.
pub const WILCOXON_MAX_N: usize = 25;

/// Mid-ranks (1-based, ties averaged) of `v`, doubled so they are integers.
fn doubled_ranks(v: &[f64]) -> (Vec<u64>, bool) {
    let mut idx: Vec<usize> = (0..v.len()).collect();
    idx.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut ranks = vec![0u64; v.len()];
    let mut ties = false;
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && v[idx[j + 1]] == v[idx[i]] {
            j += 1;
        }
        ties |= j > i;
        // Ranks i+1 ..= j+1 averaged, doubled: (i + 1 + j + 1).
        for &k in &idx[i..=j] {
            ranks[k] = (i + j + 2) as u64;
        }
        i = j + 1;
    }
    (ranks, ties)
}

/// Exact two-sided Wilcoxon signed-rank test of x - y (scipy.stats.wilcoxon, method="exact");
/// `None` without non-zero differences or with more than [`WILCOXON_MAX_N`] of them.
pub fn wilcoxon_exact(x: &[f64], y: &[f64]) -> Option<Wilcoxon> {
    let d: Vec<f64> = x.iter().zip(y).map(|(a, b)| a - b).filter(|d| *d != 0.0).collect();
    let n = d.len();
    if n == 0 || n > WILCOXON_MAX_N {
        return None;
    }
    let abs: Vec<f64> = d.iter().map(|v| v.abs()).collect();
    let (ranks, ties) = doubled_ranks(&abs);
    let total: u64 = ranks.iter().sum();
    // counts[s]: subsets of ranks whose doubled sum is s (the null distribution of 2 W+).
    let mut counts = vec![0f64; total as usize + 1];
    counts[0] = 1.0;
    for &r in &ranks {
        for s in (r as usize..=total as usize).rev() {
            counts[s] += counts[s - r as usize];
        }
    }
    let w2: u64 = d.iter().zip(&ranks).filter(|(v, _)| **v > 0.0).map(|(_, r)| *r).sum();
    let all = 2f64.powi(n as i32);
    let p_less: f64 = counts[..=w2 as usize].iter().sum::<f64>() / all;
    let p_greater: f64 = counts[w2 as usize..].iter().sum::<f64>() / all;
    let p = (2.0 * p_less.min(p_greater)).min(1.0);
    let w_plus = w2 as f64 / 2.0;
    let w_minus = (total - w2) as f64 / 2.0;
    Some(Wilcoxon { n, w_plus, statistic: w_plus.min(w_minus), p, ties })
}

/// Trapezoidal area under (x, y), x increasing.
pub fn trapezoid(x: &[f64], y: &[f64]) -> f64 {
    x.windows(2).zip(y.windows(2)).map(|(xs, ys)| (xs[1] - xs[0]) * (ys[0] + ys[1]) / 2.0).sum()
}

/// A mean with its 95 % t-interval and the one-sample t-test of mean = 0: the paired test when
/// `x` holds differences (scipy.stats.ttest_1samp, t.interval).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeanTest {
    pub n: usize,
    pub mean: f64,
    /// Sample SD (ddof = 1); `None` with one value.
    pub sd: Option<f64>,
    /// The t-interval at the requested level; `None` with one value.
    pub ci: Option<(f64, f64)>,
    /// t statistic and two-sided p; `None` with one value or when every value is equal.
    pub t: Option<f64>,
    pub p: Option<f64>,
}

/// Mean, t-interval at `level` and two-sided one-sample t-test of mean = 0; `None` for no values.
pub fn mean_test(x: &[f64], level: f64) -> Option<MeanTest> {
    let (m, ci) = mean_ci(x, level)?;
    let sd = std_dev(x, 1);
    let df = x.len().saturating_sub(1) as f64;
    // Equal values leave rounding noise in the SD (0.2 three times gives ~3e-17): no t then.
    let t = sd.filter(|s| *s > 1e-12 * m.abs()).filter(|s| *s > 0.0).map(|s| m / (s / (x.len() as f64).sqrt()));
    Some(MeanTest { n: x.len(), mean: m, sd, ci, t, p: t.map(|t| t_two_sided_p(t, df)) })
}

/// The smallest true mean difference a paired t-test of `n` pairs with difference SD `sd`
/// detects with probability `power` at two-sided level `alpha`:
/// (t_{1-alpha/2, n-1} + t_{power, n-1}) · sd / √n. The usual shifted-central-t
/// approximation (the exact noncentral-t power at this difference is a little below `power`).
/// `None` with fewer than two pairs.
pub fn min_detectable_difference(sd: f64, n: usize, alpha: f64, power: f64) -> Option<f64> {
    if n < 2 {
        return None;
    }
    let df = (n - 1) as f64;
    Some((t_quantile(1.0 - alpha / 2.0, df) + t_quantile(power, df)) * sd / (n as f64).sqrt())
}

/// Result of an exact sign test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignTest {
    /// Non-zero differences (zeros are dropped).
    pub n: usize,
    pub positive: usize,
    pub negative: usize,
    /// Exact two-sided p (scipy.stats.binomtest(positive, n, 0.5)).
    pub p: f64,
}

/// Two-sided exact binomial p of `k` successes in `n` at probability 1/2:
/// min(1, 2 P(X >= max(k, n - k))); the distribution is symmetric, so this is scipy's rule.
pub fn binomial_half_two_sided(k: usize, n: usize) -> f64 {
    let hi = k.max(n.saturating_sub(k));
    // P(X = j) = C(n, j) / 2^n, summed from the top in logs to stay finite for large n.
    let ln_choose = |j: usize| ln_gamma(n as f64 + 1.0) - ln_gamma(j as f64 + 1.0) - ln_gamma((n - j) as f64 + 1.0);
    let tail: f64 = (hi..=n).map(|j| (ln_choose(j) - n as f64 * std::f64::consts::LN_2).exp()).sum();
    (2.0 * tail).min(1.0)
}

/// Exact two-sided sign test of the differences `d` against zero; `None` without a non-zero one.
pub fn sign_test(d: &[f64]) -> Option<SignTest> {
    let positive = d.iter().filter(|v| **v > 0.0).count();
    let negative = d.iter().filter(|v| **v < 0.0).count();
    let n = positive + negative;
    (n > 0).then(|| SignTest { n, positive, negative, p: binomial_half_two_sided(positive, n) })
}

/// The fewest positive differences out of `n` that make the two-sided sign test significant at
/// `alpha`; `None` when no outcome of `n` can (fewer than 6 at 0.05).
pub fn sign_test_min_positive(n: usize, alpha: f64) -> Option<usize> {
    (n.div_ceil(2)..=n).find(|&k| 2 * k > n && binomial_half_two_sided(k, n) < alpha)
}

/// Least-squares slope of y on x; `None` with fewer than two distinct x.
pub fn ols_slope(x: &[f64], y: &[f64]) -> Option<f64> {
    let (mx, my) = (mean(x)?, mean(y)?);
    let sxx: f64 = x.iter().map(|v| (v - mx) * (v - mx)).sum();
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    (sxx > 0.0).then(|| sxy / sxx)
}
