//! The actor's tanh-squashed diagonal Gaussian (SB3's `SquashedDiagGaussianDistribution`),
//! forward and hand-written backward.
//!
//! The actor's last layer has `2 A` outputs per row: the mean `mu` (columns `0..A`), then
//! the raw log standard deviation (columns `A..2A`), clamped to `[log_std_min, log_std_max]`
//! as SB3 does. With noise `eps ~ N(0, 1)`: `u = mu + exp(ls) eps`, `a = tanh(u)`, and
//!
//! `log pi(a) = sum_j [ -eps_j^2 / 2 - ls_j - ln(2 pi) / 2 - ln(1 - a_j^2) ]`
//!
//! (the Gaussian density of `u`, written with `(u - mu) / std = eps`, and the change of
//! variables of the tanh, computed as [`SquashCorrection`] says).

use serde::{Deserialize, Serialize};

use crate::AgentError;

/// How the tanh's change of variables `ln(1 - tanh(u)^2)` is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SquashCorrection {
    /// SB3's `ln(1 - tanh(u)^2 + 1e-6)`. Where tanh rounds to +-1 in f32 (|u| beyond about
    /// 9) its gradient is zero: an action pushed into saturation cannot be pulled back by the
    /// entropy term, its log-probability stays about 13.8 too high, and the entropy
    /// coefficient grows without bound chasing a target the policy cannot reach.
    #[default]
    Epsilon,
    /// `2 (ln 2 - u - softplus(-2 u))`, exact in every range (SpinningUp's form). Its
    /// derivative, `-2 tanh(u)`, never vanishes, so the entropy term always pulls a
    /// saturated action back.
    Exact,
}

impl SquashCorrection {
    /// `ln(1 - tanh(u)^2)` of the pre-squash value `u` whose tanh is `t`.
    fn ln_one_minus_tanh_sq(self, u: f32, t: f32) -> f32 {
        match self {
            SquashCorrection::Epsilon => (1.0 - t * t + SQUASH_EPS).ln(),
            SquashCorrection::Exact => 2.0 * (std::f32::consts::LN_2 - u - softplus(-2.0 * u)),
        }
    }

    /// The derivative of `-ln(1 - tanh(u)^2)` with respect to `u`, given `t = tanh(u)`.
    fn d_neg_correction(self, t: f32) -> f32 {
        match self {
            SquashCorrection::Epsilon => {
                let one_m = 1.0 - t * t;
                2.0 * t * one_m / (one_m + SQUASH_EPS)
            }
            SquashCorrection::Exact => 2.0 * t,
        }
    }
}

/// `ln(1 + e^x)` without overflow.
fn softplus(x: f32) -> f32 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

/// `ln(2 pi) / 2`.
const HALF_LN_2PI: f32 = 0.918_938_5;
/// SB3's epsilon in `ln(1 - tanh(u)^2 + eps)`.
const SQUASH_EPS: f32 = 1e-6;

/// The squashed Gaussian of an `act_dim`-dimensional action with clamped log std.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Squash {
    pub act_dim: usize,
    pub log_std_min: f32,
    pub log_std_max: f32,
    pub correction: SquashCorrection,
}

impl Squash {
    fn check(&self, head: &[f32], eps: &[f32], rows: usize, outs: &[(usize, usize)]) -> Result<(), AgentError> {
        let a = self.act_dim;
        let mut ok = self.log_std_min <= self.log_std_max;
        ok &= head.len() >= rows * 2 * a && eps.len() >= rows * a;
        ok &= outs.iter().all(|&(len, per)| len >= rows * per);
        if ok {
            Ok(())
        } else {
            Err(AgentError::Input(format!(
                "squashed Gaussian: need log_std_min <= log_std_max and buffers for {rows} rows of {a} actions"
            )))
        }
    }

    /// Samples `rows` actions from `head` (`[rows, 2A]`) with noise `eps` (`[rows, A]`):
    /// actions `[rows, A]` in [-1, 1] and their log-probabilities `[rows]`.
    pub fn sample(
        &self,
        head: &[f32],
        eps: &[f32],
        rows: usize,
        actions: &mut [f32],
        logp: &mut [f32],
    ) -> Result<(), AgentError> {
        self.check(head, eps, rows, &[(actions.len(), self.act_dim), (logp.len(), 1)])?;
        let a = self.act_dim;
        for r in 0..rows {
            let (mu, ls) = head[r * 2 * a..(r + 1) * 2 * a].split_at(a);
            let (e, act) = (&eps[r * a..(r + 1) * a], &mut actions[r * a..(r + 1) * a]);
            let (mut gauss, mut squash) = (0f32, 0f32);
            for j in 0..a {
                let ls = ls[j].clamp(self.log_std_min, self.log_std_max);
                let u = mu[j] + ls.exp() * e[j];
                let t = u.tanh();
                act[j] = t;
                gauss += -0.5 * e[j] * e[j] - ls - HALF_LN_2PI;
                squash += self.correction.ln_one_minus_tanh_sq(u, t);
            }
            logp[r] = gauss - squash;
        }
        Ok(())
    }

    /// The gradient with respect to `head` of `sum_r [ sum_j dact[r, j] a[r, j] + dlogp
    /// log pi(a_r) ]`, given the forward's `actions`: writes `dhead` (`[rows, 2A]`). The
    /// clamp passes the gradient where `log_std_min <= ls <= log_std_max` (PyTorch's
    /// `clamp`), zero elsewhere.
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        &self,
        head: &[f32],
        eps: &[f32],
        actions: &[f32],
        rows: usize,
        dact: &[f32],
        dlogp: f32,
        dhead: &mut [f32],
    ) -> Result<(), AgentError> {
        let a = self.act_dim;
        self.check(head, eps, rows, &[(actions.len(), a), (dact.len(), a), (dhead.len(), 2 * a)])?;
        for r in 0..rows {
            let (mu_g, ls_g) = dhead[r * 2 * a..(r + 1) * 2 * a].split_at_mut(a);
            let ls_raw = &head[r * 2 * a + a..(r + 1) * 2 * a];
            for j in 0..a {
                let i = r * a + j;
                let t = actions[i];
                // d/du of a and of -ln(1 - a^2)
                let gu = dact[i] * (1.0 - t * t) + dlogp * self.correction.d_neg_correction(t);
                mu_g[j] = gu;
                let inside = ls_raw[j] >= self.log_std_min && ls_raw[j] <= self.log_std_max;
                let ls = ls_raw[j].clamp(self.log_std_min, self.log_std_max);
                // u depends on ls through exp(ls) eps; the Gaussian term contributes -1.
                ls_g[j] = if inside { gu * ls.exp() * eps[i] - dlogp } else { 0.0 };
            }
        }
        Ok(())
    }

    /// The deterministic policy `tanh(mu)` of `rows` rows of `head` into `actions`.
    pub fn mean_action(&self, head: &[f32], rows: usize, actions: &mut [f32]) -> Result<(), AgentError> {
        let a = self.act_dim;
        if head.len() < rows * 2 * a || actions.len() < rows * a {
            return Err(AgentError::Input(format!("mean action: buffers too short for {rows} rows")));
        }
        for r in 0..rows {
            for j in 0..a {
                actions[r * a + j] = head[r * 2 * a + j].tanh();
            }
        }
        Ok(())
    }
}
