//! Emulated human feedback: the error oracle picks the class, the held-out subject's
//! feedback bank supplies how that subject's decoder actually scored an epoch of that class.
//!
//! Draws are seeded, without replacement within a class, and cycle (a fresh seeded
//! permutation) when a class is exhausted, so every epoch of the bank is used equally often
//! and the feedback is exactly as noisy as the decoder was on that subject.

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::AgentError;

/// The decoder's probability of "error" for every epoch of one subject, with the epoch's
/// true class (0 = correct, 1 = error).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FeedbackBank {
    pub subject: String,
    pub label: Vec<u8>,
    pub p_error: Vec<f32>,
}

impl FeedbackBank {
    /// Checks that both classes are present and every probability is in [0, 1].
    pub fn validate(&self) -> Result<(), AgentError> {
        let bad = |m: String| Err(AgentError::Config(format!("feedback bank of {}: {m}", self.subject)));
        if self.label.len() != self.p_error.len() {
            return bad(format!("{} labels but {} probabilities", self.label.len(), self.p_error.len()));
        }
        for class in [0u8, 1] {
            if !self.label.contains(&class) {
                return bad(format!("no epoch of class {class}: cannot emulate that feedback"));
            }
        }
        if let Some(i) = self.label.iter().position(|&l| l > 1) {
            return bad(format!("row {i}: label {} (expected 0 or 1)", self.label[i]));
        }
        if let Some(i) = self.p_error.iter().position(|p| !(0.0..=1.0).contains(p)) {
            return bad(format!("row {i}: p_error {} outside [0, 1]", self.p_error[i]));
        }
        Ok(())
    }
}

/// Draws `p_t` for oracle flags from a bank.
#[derive(Debug, Clone)]
pub struct FeedbackSampler {
    pools: [ClassPool; 2],
}

#[derive(Debug, Clone)]
struct ClassPool {
    values: Vec<f32>,
    order: Vec<usize>,
    next: usize,
    rng: ChaCha8Rng,
}

impl ClassPool {
    fn new(values: Vec<f32>, seed: u64) -> ClassPool {
        let mut pool =
            ClassPool { order: (0..values.len()).collect(), values, next: 0, rng: ChaCha8Rng::seed_from_u64(seed) };
        pool.order.shuffle(&mut pool.rng);
        pool
    }

    fn state(&self) -> PoolState {
        PoolState { order: self.order.clone(), next: self.next, rng: RngState::of(&self.rng) }
    }

    fn restore(&mut self, state: &PoolState) -> Result<(), String> {
        let n = self.values.len();
        let mut seen = vec![false; n];
        for &i in &state.order {
            if i >= n || std::mem::replace(&mut seen[i], true) {
                return Err(format!("the draw order is not a permutation of the class's {n} epochs"));
            }
        }
        if state.order.len() != n || state.next > n {
            return Err(format!(
                "draw order of {} (position {}) for a class of {n} epochs",
                state.order.len(),
                state.next
            ));
        }
        self.order.clone_from(&state.order);
        self.next = state.next;
        self.rng = state.rng.generator()?;
        Ok(())
    }

    fn draw(&mut self) -> f32 {
        if self.next == self.order.len() {
            self.order.shuffle(&mut self.rng);
            self.next = 0;
        }
        let v = self.values[self.order[self.next]];
        self.next += 1;
        v
    }
}

impl FeedbackSampler {
    pub fn new(bank: &FeedbackBank, seed: u64) -> Result<FeedbackSampler, AgentError> {
        bank.validate()?;
        let class =
            |c: u8| bank.label.iter().zip(&bank.p_error).filter(|(l, _)| **l == c).map(|(_, p)| *p).collect::<Vec<_>>();
        Ok(FeedbackSampler {
            pools: [ClassPool::new(class(0), seed ^ 0xC0FF_EE00), ClassPool::new(class(1), seed ^ 0xE440_0001)],
        })
    }

    /// `p_t` for a step the oracle called erroneous (`true`) or correct.
    pub fn draw(&mut self, erroneous: bool) -> f32 {
        self.pools[erroneous as usize].draw()
    }

    /// Where the draws stand, for a rollout checkpoint.
    pub fn state(&self) -> SamplerState {
        SamplerState { correct: self.pools[0].state(), error: self.pools[1].state() }
    }

    /// Continues from `state` (taken from a sampler over the same bank): the next draws are
    /// those the saved sampler would have made. A state that does not fit the bank is refused.
    pub fn restore(&mut self, state: &SamplerState) -> Result<(), String> {
        self.pools[0].restore(&state.correct).map_err(|e| format!("correct class: {e}"))?;
        self.pools[1].restore(&state.error).map_err(|e| format!("error class: {e}"))
    }
}

/// A [`FeedbackSampler`]'s position, serialisable.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SamplerState {
    correct: PoolState,
    error: PoolState,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PoolState {
    order: Vec<usize>,
    next: usize,
    rng: RngState,
}

/// A ChaCha8 generator's exact position: key (hex), stream, word position (a u128, decimal).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RngState {
    pub(crate) seed: String,
    pub(crate) stream: u64,
    pub(crate) word_pos: String,
}

impl RngState {
    pub fn of(rng: &ChaCha8Rng) -> RngState {
        RngState {
            seed: rng.get_seed().iter().map(|b| format!("{b:02x}")).collect(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos().to_string(),
        }
    }

    pub fn generator(&self) -> Result<ChaCha8Rng, String> {
        let bad = || format!("bad generator state (seed {:?}, word position {:?})", self.seed, self.word_pos);
        if self.seed.len() != 64 || !self.seed.is_ascii() {
            return Err(bad());
        }
        let mut seed = [0u8; 32];
        for (i, b) in seed.iter_mut().enumerate() {
            *b = u8::from_str_radix(&self.seed[2 * i..2 * i + 2], 16).map_err(|_| bad())?;
        }
        let word_pos: u128 = self.word_pos.parse().map_err(|_| bad())?;
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(word_pos);
        Ok(rng)
    }
}

/// The RLIHF shaping term: `alpha * (0.5 - p_t)`.
pub fn shaping(alpha: f64, p_t: f32) -> f32 {
    (alpha * (0.5 - p_t as f64)) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bank() -> FeedbackBank {
        FeedbackBank { subject: "s99".into(), label: vec![0, 1, 0, 1, 1], p_error: vec![0.1, 0.9, 0.2, 0.8, 0.7] }
    }

    #[test]
    fn each_class_is_drawn_without_replacement_then_cycles() {
        let mut s = FeedbackSampler::new(&bank(), 7).unwrap();
        let mut first: Vec<f32> = (0..3).map(|_| s.draw(true)).collect();
        first.sort_by(f32::total_cmp);
        assert_eq!(first, vec![0.7, 0.8, 0.9]);
        let mut second: Vec<f32> = (0..3).map(|_| s.draw(true)).collect();
        second.sort_by(f32::total_cmp);
        assert_eq!(second, vec![0.7, 0.8, 0.9]);
        let mut correct: Vec<f32> = (0..2).map(|_| s.draw(false)).collect();
        correct.sort_by(f32::total_cmp);
        assert_eq!(correct, vec![0.1, 0.2]);
    }

    #[test]
    fn same_seed_same_draws_and_seeds_differ() {
        let draws = |seed| {
            let mut s = FeedbackSampler::new(&bank(), seed).unwrap();
            (0..30).map(|i| s.draw(i % 3 == 0)).collect::<Vec<_>>()
        };
        assert_eq!(draws(1), draws(1));
        assert!((0..20).any(|seed| draws(seed) != draws(1)));
    }

    #[test]
    fn a_restored_sampler_continues_the_saved_draws() {
        let mut a = FeedbackSampler::new(&bank(), 3).unwrap();
        for i in 0..7 {
            a.draw(i % 2 == 0);
        }
        let state: SamplerState = serde_json::from_str(&serde_json::to_string(&a.state()).unwrap()).unwrap();
        let mut b = FeedbackSampler::new(&bank(), 3).unwrap();
        b.restore(&state).unwrap();
        let next = |s: &mut FeedbackSampler| (0..20).map(|i| s.draw(i % 3 != 0)).collect::<Vec<_>>();
        assert_eq!(next(&mut a), next(&mut b));
        let mut bad = state.clone();
        bad.error.order[0] = bad.error.order[1];
        assert!(b.restore(&bad).unwrap_err().contains("not a permutation"));
    }

    #[test]
    fn a_bank_without_one_class_or_with_bad_probabilities_is_refused() {
        let mut b = bank();
        b.label = vec![0; 5];
        assert!(FeedbackSampler::new(&b, 0).unwrap_err().to_string().contains("no epoch of class 1"));
        let mut b = bank();
        b.p_error[2] = 1.5;
        assert!(FeedbackSampler::new(&b, 0).unwrap_err().to_string().contains("row 2"));
    }

    #[test]
    fn shaping_rewards_confident_correct_feedback() {
        assert!((shaping(0.3, 0.1) - 0.12).abs() < 1e-7);
        assert!((shaping(0.3, 0.9) + 0.12).abs() < 1e-7);
        assert_eq!(shaping(0.0, 0.9), 0.0);
    }
}
