//! The categorical distribution of the discrete-action policies (REINFORCE, A2C): a softmax over
//! the policy network's logits, with its sample, log-probability, entropy and their gradients
//! with respect to the logits, and the policy-gradient loss both learners minimise.
//!
//! Everything works on the log-probabilities `log softmax(z)`, computed with the log-sum-exp
//! shift (`z_j - max z - log sum exp(z - max z)`), so large logits neither overflow nor lose the
//! small probabilities. With `p = softmax(z)` and `H = -sum_j p_j log p_j`:
//!
//! - `d log p_a / d z_j = 1[j = a] - p_j`,
//! - `d H / d z_j = -p_j (log p_j + H)`.
//!
//! An action is an index stored as one `f32` (0.0, 1.0, ...), as dojo's discrete spaces take it.

use rand::RngExt;

use crate::buffer::RolloutBatch;
use crate::nn::{Mlp, MlpCache};

use super::noise::LearnRng;

/// Writes `log softmax(logits)` into `log_probs` (same length), stable for any finite logits.
pub fn log_softmax(logits: &[f32], log_probs: &mut [f32]) {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let sum: f32 = logits.iter().map(|&z| (z - max).exp()).sum();
    // Shift first, then subtract the (small) log of the sum: `z - (max + log sum)` would round
    // the result to the precision of the largest logit.
    let log_sum = sum.ln();
    for (l, &z) in log_probs.iter_mut().zip(logits) {
        *l = (z - max) - log_sum;
    }
}

/// The entropy `-sum p log p` of the distribution with log-probabilities `log_probs`.
pub fn entropy(log_probs: &[f32]) -> f32 {
    -log_probs.iter().map(|&l| l.exp() * l).sum::<f32>()
}

/// Draws an index with probabilities `exp(log_probs)` (inverse CDF of one uniform draw).
pub fn sample(log_probs: &[f32], rng: &mut LearnRng) -> usize {
    let u: f32 = rng.random();
    let mut cumulative = 0.0f32;
    for (j, &l) in log_probs.iter().enumerate() {
        cumulative += l.exp();
        if u < cumulative {
            return j;
        }
    }
    // Rounding can leave the cumulative sum a hair below 1.
    log_probs.len() - 1
}

/// The deterministic action, the most probable index: [`Policy`](super::policy::Policy)'s own
/// argmax, so training, evaluation and serving pick the same action.
pub use super::policy::argmax;

/// The index an action value holds (0.0, 1.0, ...), clamped into `[0, n)`.
pub fn action_index(action: f32, n: usize) -> usize {
    (action.max(0.0) as usize).min(n - 1)
}

/// The gradient with respect to the logits of `d_log_prob * log p_action + d_entropy * H`, into
/// `d_logits`, from the log-probabilities of one row.
pub fn backward(
    log_probs: &[f32],
    action: usize,
    d_log_prob: f32,
    d_entropy: f32,
    d_logits: &mut [f32],
) {
    let h = entropy(log_probs);
    for (j, (d, &l)) in d_logits.iter_mut().zip(log_probs).enumerate() {
        let p = l.exp();
        let one_hot = if j == action { 1.0 } else { 0.0 };
        *d = d_log_prob * (one_hot - p) - d_entropy * p * (l + h);
    }
}

/// Work buffers of [`policy_gradient_backward`] for up to `batch` rows of `n` actions.
#[derive(Debug, Clone)]
pub struct PgScratch {
    log_probs: Vec<f32>,
    d_logits: Vec<f32>,
}

impl PgScratch {
    /// Buffers for `batch` rows of `n` logits.
    pub fn new(batch: usize, n: usize) -> Self {
        Self {
            log_probs: vec![0.0; batch * n],
            d_logits: vec![0.0; batch * n],
        }
    }

    /// Bytes these buffers take.
    pub fn bytes_for(batch: usize, n: usize) -> u64 {
        8 * (batch * n) as u64
    }
}

/// What [`policy_gradient_backward`] computed, in f64.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PgLoss {
    /// The differentiated quantity, `policy_loss - ent_coef * entropy`.
    pub loss: f64,
    /// `-mean(A log pi(a|s))` (SB3's `policy_loss`).
    pub policy_loss: f64,
    /// Mean entropy of the rows' distributions.
    pub entropy: f64,
}

/// The policy-gradient loss `-mean(A log pi(a|s)) - ent_coef * mean(H(pi(.|s)))` over the
/// `batch.len` rows of `batch` (its `advantages`, normalised or not as the caller chose, taken
/// as constants): forward pass of `policy` (outputs `n` logits), gradient into its grads (zeroed
/// first). SB3's A2C policy and entropy terms; REINFORCE's loss with `A` the return (or the
/// return minus the baseline).
pub fn policy_gradient_backward(
    policy: &mut Mlp,
    cache: &mut MlpCache,
    batch: &RolloutBatch,
    n: usize,
    ent_coef: f32,
    s: &mut PgScratch,
) -> PgLoss {
    let b = batch.len;
    let inv_b = 1.0 / b as f32;
    let logits = policy.forward(cache, &batch.observations, b);
    let (mut surrogate, mut entropy_sum) = (0.0f64, 0.0f64);
    for i in 0..b {
        let row = i * n..(i + 1) * n;
        let log_probs = &mut s.log_probs[row.clone()];
        log_softmax(&logits[row.clone()], log_probs);
        let a = action_index(batch.actions[i], n);
        let adv = batch.advantages[i];
        surrogate -= f64::from(adv * log_probs[a]);
        entropy_sum += f64::from(entropy(log_probs));
        backward(
            log_probs,
            a,
            -adv * inv_b,
            -ent_coef * inv_b,
            &mut s.d_logits[row],
        );
    }
    policy.backward_fresh(cache, &s.d_logits[..b * n]);
    let policy_loss = surrogate / b as f64;
    let entropy = entropy_sum / b as f64;
    PgLoss {
        loss: policy_loss - f64::from(ent_coef) * entropy,
        policy_loss,
        entropy,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn log_softmax_is_stable_and_normalised() {
        let mut out = [0.0f32; 3];
        log_softmax(&[1000.0, 1000.0, -1000.0], &mut out);
        assert!((out[0] - (0.5f32).ln()).abs() < 1e-6, "{out:?}");
        assert!(out[2].is_finite() && out[2] < -1000.0);
        log_softmax(&[0.3, -1.2, 2.0], &mut out);
        let total: f32 = out.iter().map(|l| l.exp()).sum();
        assert!((total - 1.0).abs() < 1e-6);
        // Uniform: entropy log n.
        let mut uniform = [0.0f32; 4];
        log_softmax(&[5.0; 4], &mut uniform);
        assert!((entropy(&uniform) - 4.0f32.ln()).abs() < 1e-6);
    }

    #[test]
    fn samples_follow_the_probabilities() {
        let mut lp = [0.0f32; 3];
        log_softmax(&[0.0, (2.0f32).ln(), (5.0f32).ln()], &mut lp); // 1/8, 2/8, 5/8
        let mut rng = LearnRng::seed_from_u64(5);
        let mut counts = [0usize; 3];
        for _ in 0..40_000 {
            counts[sample(&lp, &mut rng)] += 1;
        }
        for (c, p) in counts.iter().zip([0.125, 0.25, 0.625]) {
            let freq = *c as f64 / 40_000.0;
            assert!((freq - p).abs() < 0.01, "{counts:?}");
        }
        assert_eq!(argmax(&[0.1, 3.0, 3.0]), 1);
    }

    #[test]
    fn gradients_match_finite_differences() {
        let z = [0.4f32, -0.7, 1.1, 0.05];
        let (a, w_lp, w_h) = (2, 0.8f32, -0.3f32);
        let f = |z: &[f32]| {
            let mut lp = [0.0f32; 4];
            log_softmax(z, &mut lp);
            f64::from(w_lp * lp[a] + w_h * entropy(&lp))
        };
        let mut lp = [0.0f32; 4];
        log_softmax(&z, &mut lp);
        let mut d = [0.0f32; 4];
        backward(&lp, a, w_lp, w_h, &mut d);
        for j in 0..4 {
            let (mut up, mut down) = (z, z);
            up[j] += 1e-3;
            down[j] -= 1e-3;
            let numeric = (f(&up) - f(&down)) / 2e-3;
            assert!(
                (f64::from(d[j]) - numeric).abs() < 1e-3,
                "{j}: {} vs {numeric}",
                d[j]
            );
        }
    }
}
