//! Whether each run's critic stayed within what its rewards can pay.
//!
//! SAC's Q-value estimates a discounted sum of rewards plus the entropy bonus
//! `-alpha log pi`. Its Bellman targets are built only from rewards the run saw, so a critic
//! fed by rewards of at most `R` and bonuses of at most `alpha_t H_t` (the entropy coefficient
//! times the batch entropy, both logged at each training row `t`) can never honestly estimate
//! more than `B_t = (R + max over earlier rows of alpha H) / (1 - gamma)`. A batch-mean Q above
//! `B_t` is value that no sequence of the run's rewards could give: the critic has diverged,
//! and the run's learning curve shows the divergence rather than the reward it was given.
//!
//! The bound takes the largest bonus of any earlier row because a critic forgets its early
//! optimism slowly (at `alpha` near 1 the bonus alone is worth tens of return units), so the
//! check is conservative: it never flags a healthy run, and it misses divergences that have
//! not yet outgrown the early bonus. The peak mean Q is reported beside it for that reason.

use polars::prelude::DataFrame;

/// One run's critic, as its training scalars (`train.parquet`) show it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CriticHealth {
    /// Largest batch-mean Q of any training row; `None` without training scalars.
    pub peak_mean_q: Option<f64>,
    /// Largest entropy coefficient of any training row.
    pub peak_entropy_coef: Option<f64>,
    /// The first row whose mean Q exceeded the bound: (timestep, mean Q, bound there).
    pub diverged: Option<Divergence>,
}

/// Where a critic first estimated more than its rewards can pay.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Divergence {
    pub timestep: u64,
    pub mean_q: f64,
    pub bound: f64,
}

/// One logged training row: timestep, mean Q, entropy coefficient, batch entropy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainRow {
    pub timestep: u64,
    pub mean_q: f64,
    pub entropy_coef: f64,
    pub entropy: f64,
}

impl CriticHealth {
    /// The health of a critic trained with discount `gamma` on rewards of at most
    /// `max_reward`, from its training rows in timestep order. Without a reward (a run with
    /// no steps) nothing can be bounded: only the peaks are given.
    pub fn new(rows: &[TrainRow], max_reward: Option<f64>, gamma: f64) -> CriticHealth {
        let peak = |f: fn(&TrainRow) -> f64| rows.iter().map(f).filter(|v| v.is_finite()).reduce(f64::max);
        let mut health = CriticHealth {
            peak_mean_q: peak(|r| r.mean_q),
            peak_entropy_coef: peak(|r| r.entropy_coef),
            diverged: None,
        };
        let Some(reward) = max_reward.filter(|r| r.is_finite()) else { return health };
        if !(0.0..1.0).contains(&gamma) {
            return health;
        }
        let mut bonus = 0.0f64;
        for r in rows {
            bonus = bonus.max(r.entropy_coef * r.entropy);
            let bound = (reward + bonus) / (1.0 - gamma);
            if r.mean_q > bound {
                health.diverged = Some(Divergence { timestep: r.timestep, mean_q: r.mean_q, bound });
                break;
            }
        }
        health
    }
}

/// The rows of a `train` table that have every scalar (rows before the first update have
/// none), in timestep order.
pub fn train_rows(train: &DataFrame) -> polars::error::PolarsResult<Vec<TrainRow>> {
    let f = |name: &str| -> polars::error::PolarsResult<Vec<Option<f64>>> {
        Ok(train.column(name)?.f64()?.iter().collect())
    };
    let timestep: Vec<Option<u64>> = train.column("timestep")?.u64()?.iter().collect();
    let (q, coef, entropy) = (f("mean_q")?, f("entropy_coef")?, f("entropy")?);
    let mut rows: Vec<TrainRow> = (0..timestep.len())
        .filter_map(|i| {
            Some(TrainRow { timestep: timestep[i]?, mean_q: q[i]?, entropy_coef: coef[i]?, entropy: entropy[i]? })
        })
        .collect();
    rows.sort_by_key(|r| r.timestep);
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(timestep: u64, mean_q: f64, entropy_coef: f64, entropy: f64) -> TrainRow {
        TrainRow { timestep, mean_q, entropy_coef, entropy }
    }

    #[test]
    fn a_critic_within_its_rewards_and_bonus_is_healthy() {
        // Early optimism from alpha = 1 (bonus 4.8: bound 580), then decay toward the rewards.
        let rows = [row(1000, 48.0, 1.0, 4.8), row(50_000, 30.0, 0.01, -7.0), row(100_000, 9.0, 0.001, -7.0)];
        let h = CriticHealth::new(&rows, Some(1.0), 0.99);
        assert_eq!(h.diverged, None);
        assert_eq!(h.peak_mean_q, Some(48.0));
        assert_eq!(h.peak_entropy_coef, Some(1.0));
    }

    #[test]
    fn a_critic_above_every_return_its_rewards_allow_has_diverged() {
        let rows = [row(1000, 48.0, 1.0, 4.8), row(100_000, 400.0, 0.01, -7.0), row(150_000, 1700.0, 0.9, -7.0)];
        let h = CriticHealth::new(&rows, Some(1.0), 0.99);
        let d = h.diverged.expect("1700 exceeds (1 + 4.8) / 0.01");
        assert_eq!(d.timestep, 150_000);
        assert!((d.bound - 580.0).abs() < 1e-9, "{d:?}");
        assert_eq!(h.peak_mean_q, Some(1700.0));
    }

    #[test]
    fn the_discount_scales_the_bound() {
        let rows = [row(10, 15.0, 0.0, 0.0)];
        assert!(CriticHealth::new(&rows, Some(1.0), 0.9).diverged.is_some(), "bound 10");
        assert!(CriticHealth::new(&rows, Some(1.0), 0.99).diverged.is_none(), "bound 100");
    }

    #[test]
    fn without_rewards_or_a_valid_discount_only_the_peaks_are_given() {
        let rows = [row(10, 1e9, 0.5, 1.0)];
        for (reward, gamma) in [(None, 0.99), (Some(1.0), 1.0), (Some(f64::NAN), 0.99)] {
            let h = CriticHealth::new(&rows, reward, gamma);
            assert_eq!((h.diverged, h.peak_mean_q), (None, Some(1e9)), "{reward:?} {gamma}");
        }
        assert_eq!(CriticHealth::new(&[], Some(1.0), 0.99), CriticHealth::default());
    }
}
