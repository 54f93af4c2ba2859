//! Binary classification metrics with the error class (label 1) as positive.

use serde::{Deserialize, Serialize};

/// Confusion counts at a threshold on `p_error` (predicted error when `p >= threshold`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct Confusion {
    pub tp: usize,
    /// Error epochs predicted correct (`fn` in JSON).
    #[serde(rename = "fn")]
    pub fn_: usize,
    pub tn: usize,
    pub fp: usize,
}

impl Confusion {
    pub fn from_scores(labels: &[u8], p_error: &[f32], threshold: f32) -> Confusion {
        let mut c = Confusion::default();
        for (&l, &p) in labels.iter().zip(p_error) {
            match (l != 0, p >= threshold) {
                (true, true) => c.tp += 1,
                (true, false) => c.fn_ += 1,
                (false, false) => c.tn += 1,
                (false, true) => c.fp += 1,
            }
        }
        c
    }
    /// Sensitivity to errors; `None` without any error epoch.
    pub fn tpr(&self) -> Option<f64> {
        let p = self.tp + self.fn_;
        (p > 0).then(|| self.tp as f64 / p as f64)
    }
    /// Specificity; `None` without any correct epoch.
    pub fn tnr(&self) -> Option<f64> {
        let n = self.tn + self.fp;
        (n > 0).then(|| self.tn as f64 / n as f64)
    }
    /// (TPR + TNR) / 2; `None` unless both classes occur.
    pub fn balanced_accuracy(&self) -> Option<f64> {
        Some((self.tpr()? + self.tnr()?) / 2.0)
    }
}

/// Area under the ROC curve as the Mann-Whitney statistic: the probability that a random
/// error epoch scores above a random correct one, ties counting one half (average ranks).
/// `None` unless both classes occur.
pub fn auc(labels: &[u8], scores: &[f32]) -> Option<f64> {
    let n = labels.len().min(scores.len());
    let mut idx: Vec<usize> = (0..n).collect();
    idx.sort_by(|&a, &b| scores[a].total_cmp(&scores[b]).then(a.cmp(&b)));
    let n_pos = labels[..n].iter().filter(|&&l| l != 0).count();
    let n_neg = n - n_pos;
    if n_pos == 0 || n_neg == 0 {
        return None;
    }
    let mut rank_sum_pos = 0f64;
    let mut i = 0;
    while i < n {
        let mut j = i;
        while j + 1 < n && scores[idx[j + 1]] == scores[idx[i]] {
            j += 1;
        }
        let avg_rank = (i + j) as f64 / 2.0 + 1.0;
        for &k in &idx[i..=j] {
            if labels[k] != 0 {
                rank_sum_pos += avg_rank;
            }
        }
        i = j + 1;
    }
    let np = n_pos as f64;
    Some((rank_sum_pos - np * (np + 1.0) / 2.0) / (np * n_neg as f64))
}
