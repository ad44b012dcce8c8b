//! Proportional prioritised replay (Schaul et al. 2016, the handbook's chapter 5.5) over the
//! slots of a replay ring buffer: which slots a minibatch takes and the importance weights
//! of their losses. The transitions themselves stay in [`crate::buffer::ReplayBuffer`]; this
//! holds one priority per slot in a [`SumTree`].
//!
//! - A slot's priority is `(|delta| + eps)^alpha` after its TD error `delta` was computed;
//!   a newly written slot gets the largest `(|delta| + eps)` seen so far (1 at first), raised
//!   to `alpha`, so every transition is replayed at least once soon after it arrives.
//! - Sampling is stratified, as in the paper and the handbook: the total priority is cut into
//!   `batch` equal segments and one slot is drawn uniformly by mass within each.
//! - The importance weight of slot `i` is `w_i = (N P(i))^-beta / max_j w_j` with
//!   `P(i) = p_i / sum p` over the `N` filled slots. The maximum is over the whole buffer
//!   (the weight of the smallest priority), as OpenAI Baselines and Stable-Baselines do, not
//!   over the minibatch: weights then mean the same from one minibatch to the next, and the
//!   largest is 1, so the step size is never raised. The handbook's listing folds the weights
//!   into the priorities instead and never weights the loss (its erratum); this is the
//!   standard form.

use rand::{Rng, RngExt};

use super::sum_tree::SumTree;
use crate::checkpoint::{Checkpoint, CheckpointError, CheckpointWriter};

/// Priorities of a replay buffer's slots and the sampling they drive.
#[derive(Debug, Clone, PartialEq)]
pub struct Prioritized {
    tree: SumTree,
    /// How strongly priorities shape sampling: 0 is uniform, 1 fully proportional.
    alpha: f64,
    /// Added to `|delta|`, so no transition's probability becomes 0.
    eps: f64,
    /// The largest `|delta| + eps` so far: new slots start at it.
    max_error: f64,
}

impl Prioritized {
    /// Priorities for `capacity` slots, none filled yet.
    pub fn new(capacity: usize, alpha: f64, eps: f64) -> Self {
        Self {
            tree: SumTree::new(capacity),
            alpha,
            eps,
            max_error: 1.0,
        }
    }

    /// Slot `i` was just written: it gets the largest priority so far.
    pub fn insert(&mut self, i: usize) {
        self.tree.set(i, self.max_error.powf(self.alpha));
    }

    /// The TD errors of a minibatch's slots were computed: their priorities become
    /// `(|delta| + eps)^alpha`. A slot listed twice keeps its last error.
    pub fn update(&mut self, slots: &[usize], td_errors: &[f32]) {
        for (&i, &delta) in slots.iter().zip(td_errors) {
            let error = f64::from(delta).abs() + self.eps;
            // A non-finite error (a diverging critic, which the learner reports) must not
            // poison the tree: the slot keeps the largest finite priority.
            let error = if error.is_finite() {
                error
            } else {
                self.max_error
            };
            self.max_error = self.max_error.max(error);
            self.tree.set(i, error.powf(self.alpha));
        }
    }

    /// Writes the priorities of the first `filled` slots (the stored transitions) and the
    /// largest error so far under `prefix`. The f64 priorities go as their bit patterns, two
    /// u32 each (low half first), so a restored tree is the saved one bit for bit.
    pub fn save(
        &self,
        prefix: &str,
        w: &mut CheckpointWriter,
        filled: usize,
    ) -> Result<(), CheckpointError> {
        let bits: Vec<u32> = (0..filled)
            .flat_map(|i| {
                let b = self.tree.get(i).to_bits();
                [b as u32, (b >> 32) as u32]
            })
            .collect();
        w.u32s(&format!("{prefix}.priorities"), &bits);
        w.meta(&format!("{prefix}.max_error"), &self.max_error)
    }

    /// Restores what [`Prioritized::save`] wrote into these fresh priorities, for a buffer
    /// holding `filled` transitions.
    pub fn load(
        &mut self,
        prefix: &str,
        c: &Checkpoint,
        filled: usize,
    ) -> Result<(), CheckpointError> {
        let bits = c.u32s(&format!("{prefix}.priorities"))?;
        if bits.len() != 2 * filled || filled > self.tree.capacity() {
            return Err(CheckpointError::Invalid(format!(
                "{prefix}.priorities holds {} values, expected two per stored transition ({filled})",
                bits.len()
            )));
        }
        for (i, pair) in bits.chunks_exact(2).enumerate() {
            let p = f64::from_bits(u64::from(pair[0]) | (u64::from(pair[1]) << 32));
            if !(p.is_finite() && p > 0.0) {
                return Err(CheckpointError::Invalid(format!(
                    "{prefix}.priorities: slot {i} has priority {p}"
                )));
            }
            self.tree.set(i, p);
        }
        let max_error: f64 = c.meta(&format!("{prefix}.max_error"))?;
        if !(max_error.is_finite() && max_error > 0.0) {
            return Err(CheckpointError::Invalid(format!(
                "{prefix}.max_error is {max_error}"
            )));
        }
        self.max_error = max_error;
        Ok(())
    }

    /// Slot `i`'s priority `p_i` (already raised to `alpha`).
    pub fn priority(&self, i: usize) -> f64 {
        self.tree.get(i)
    }

    /// Draws `slots.len()` slots by stratified proportional sampling among those inserted and
    /// writes each one's importance weight for `beta` into `weights`. Allocates nothing.
    ///
    /// # Panics
    ///
    /// If no slot has been inserted, or the two outputs differ in length.
    pub fn sample<R: Rng + ?Sized>(
        &self,
        beta: f64,
        rng: &mut R,
        slots: &mut [usize],
        weights: &mut [f32],
    ) {
        assert_eq!(slots.len(), weights.len(), "one weight per slot");
        let total = self.tree.total();
        let segment = total / slots.len() as f64;
        for (j, slot) in slots.iter_mut().enumerate() {
            let u: f64 = rng.random();
            *slot = self.tree.find((j as f64 + u) * segment);
        }
        // w_i / w_max = (N p_i / total)^-beta / (N p_min / total)^-beta = (p_i / p_min)^-beta:
        // the number of filled slots N cancels.
        let p_min = self.tree.min();
        for (w, &i) in weights.iter_mut().zip(slots.iter()) {
            *w = (self.tree.get(i) / p_min).powf(-beta) as f32;
        }
    }
}

/// `beta` annealed linearly from `beta0` at the start of training to 1 at `progress` 1 (the
/// fraction of the budget spent), as the paper does over the run.
pub fn annealed_beta(beta0: f64, progress: f64) -> f64 {
    beta0 + (1.0 - beta0) * progress.clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    type Rng = rand_pcg::Pcg64;

    /// The chi-square statistic of `counts` against `expected` counts.
    fn chi_square(counts: &[u64], expected: &[f64]) -> f64 {
        counts
            .iter()
            .zip(expected)
            .map(|(&c, &e)| (c as f64 - e).powi(2) / e)
            .sum()
    }

    #[test]
    fn slots_are_drawn_in_proportion_to_their_priorities() {
        let (n, batch, rounds) = (32, 64, 2000);
        let mut rng = Rng::seed_from_u64(11);
        let mut per = Prioritized::new(n, 0.6, 1e-6);
        let errors: Vec<f32> = (0..n).map(|_| rng.random_range(0.01f32..3.0)).collect();
        for i in 0..n {
            per.insert(i);
        }
        per.update(&(0..n).collect::<Vec<_>>(), &errors);
        let total: f64 = (0..n).map(|i| per.priority(i)).sum();
        let draws = (batch * rounds) as f64;
        let expected: Vec<f64> = (0..n).map(|i| draws * per.priority(i) / total).collect();
        let mut counts = vec![0u64; n];
        let (mut slots, mut weights) = (vec![0; batch], vec![0.0; batch]);
        for _ in 0..rounds {
            per.sample(0.4, &mut rng, &mut slots, &mut weights);
            for &s in &slots {
                counts[s] += 1;
            }
        }
        // 31 degrees of freedom: P(chi^2 > 61.1) = 0.001 for a sampler that is right.
        let stat = chi_square(&counts, &expected);
        assert!(
            stat < 61.1,
            "chi-square {stat:.1} over 31 degrees of freedom"
        );
        // The control: the same test refuses uniform counts for these unequal priorities.
        let uniform = vec![(draws / n as f64) as u64; n];
        assert!(chi_square(&uniform, &expected) > 61.1);
    }

    #[test]
    fn unfilled_slots_are_never_drawn_and_new_ones_start_at_the_largest_priority() {
        let mut rng = Rng::seed_from_u64(3);
        let mut per = Prioritized::new(8, 1.0, 0.0);
        for i in 0..3 {
            per.insert(i);
        }
        let (mut slots, mut weights) = (vec![0; 256], vec![0.0; 256]);
        per.sample(1.0, &mut rng, &mut slots, &mut weights);
        assert!(slots.iter().all(|&s| s < 3), "{slots:?}");
        per.update(&[0, 1], &[4.0, -0.5]);
        assert_eq!((per.priority(0), per.priority(1)), (4.0, 0.5));
        assert_eq!(
            per.priority(2),
            1.0,
            "inserted before the update at the old maximum"
        );
        // Wrap-around: the ring writes slot 1 again; it starts at the largest error, 4.
        per.insert(1);
        assert_eq!(per.priority(1), 4.0);
        per.update(&[2], &[f32::NAN]);
        assert_eq!(
            per.priority(2),
            4.0,
            "a non-finite error takes the largest priority"
        );
    }

    #[test]
    fn importance_weights_are_normalised_by_the_smallest_priority_of_the_buffer() {
        let mut rng = Rng::seed_from_u64(5);
        let (alpha, beta) = (0.5, 0.4);
        let mut per = Prioritized::new(4, alpha, 0.0);
        for i in 0..4 {
            per.insert(i);
        }
        per.update(&[0, 1, 2, 3], &[1.0, 4.0, 9.0, 16.0]);
        let p: Vec<f64> = [1.0f64, 4.0, 9.0, 16.0]
            .iter()
            .map(|e| e.powf(alpha))
            .collect();
        let total: f64 = p.iter().sum();
        let w = |i: usize| (4.0 * p[i] / total).powf(-beta);
        let w_max = w(0);
        let (mut slots, mut weights) = (vec![0; 64], vec![0.0; 64]);
        per.sample(beta, &mut rng, &mut slots, &mut weights);
        for (&s, &got) in slots.iter().zip(&weights) {
            let want = w(s) / w_max;
            assert!(
                (f64::from(got) - want).abs() < 1e-6,
                "slot {s}: {got} vs {want}"
            );
            assert!(got <= 1.0);
        }
        assert!(slots.contains(&3) && slots.contains(&0));
        // beta = 0: no correction.
        per.sample(0.0, &mut rng, &mut slots, &mut weights);
        assert!(weights.iter().all(|&w| w == 1.0));
    }

    #[test]
    fn a_ring_that_wraps_samples_in_proportion_to_the_priorities_of_what_it_holds() {
        // A buffer of 6 slots (not a power of two: the tree's padding stays empty) written 15
        // times: each write of a slot resets it to the largest priority, the update after it
        // gives it its own; the draws follow the priorities of the 6 slots, whatever they held.
        let (capacity, batch, rounds) = (6, 60, 1000);
        let mut rng = Rng::seed_from_u64(17);
        let mut per = Prioritized::new(capacity, 0.7, 1e-6);
        let mut ring = crate::buffer::ReplayBuffer::new(capacity, 1, 1);
        for k in 0..15 {
            let slot = ring.position();
            ring.add(&[k as f32], &[0.0], 0.0, &[0.0], false, false);
            per.insert(slot);
            assert_eq!(per.priority(slot), per.max_error.powf(0.7), "write {k}");
            let delta = 0.1 + (k % 5) as f32;
            per.update(&[slot], &[delta]);
        }
        assert_eq!(ring.len(), capacity);
        let total: f64 = (0..capacity).map(|i| per.priority(i)).sum();
        let draws = (batch * rounds) as f64;
        let expected: Vec<f64> = (0..capacity)
            .map(|i| draws * per.priority(i) / total)
            .collect();
        let mut counts = vec![0u64; capacity];
        let (mut slots, mut weights) = (vec![0; batch], vec![0.0; batch]);
        for _ in 0..rounds {
            per.sample(0.5, &mut rng, &mut slots, &mut weights);
            for &s in &slots {
                counts[s] += 1;
            }
        }
        // 5 degrees of freedom: P(chi^2 > 20.5) = 0.001 for a sampler that is right.
        let stat = chi_square(&counts, &expected);
        assert!(
            stat < 20.5,
            "chi-square {stat:.1}: {counts:?} vs {expected:?}"
        );
    }

    #[test]
    fn a_checkpoint_restores_the_priorities_bit_for_bit() {
        use crate::checkpoint::{Checkpoint, CheckpointWriter};
        let mut rng = Rng::seed_from_u64(23);
        let mut per = Prioritized::new(10, 0.6, 1e-6);
        for i in 0..7 {
            per.insert(i);
        }
        let errors: Vec<f32> = (0..7).map(|_| rng.random_range(-3.0f32..3.0)).collect();
        per.update(&[0, 1, 2, 3, 4, 5, 6], &errors);
        let mut w = CheckpointWriter::new();
        per.save("per", &mut w, 7).expect("save");
        let c = Checkpoint::from_bytes(&w.into_bytes().expect("bytes")).expect("parse");
        let mut restored = Prioritized::new(10, 0.6, 1e-6);
        restored.load("per", &c, 7).expect("load");
        assert_eq!(restored, per);
        // The same draws follow from the same generator state.
        let (mut a, mut b) = ((vec![0; 32], vec![0.0; 32]), (vec![0; 32], vec![0.0; 32]));
        per.sample(0.4, &mut rng.clone(), &mut a.0, &mut a.1);
        restored.sample(0.4, &mut rng, &mut b.0, &mut b.1);
        assert_eq!(a, b);
        // A count that does not match the buffer is refused.
        let mut wrong = Prioritized::new(10, 0.6, 1e-6);
        assert!(wrong.load("per", &c, 6).is_err());
    }

    #[test]
    fn beta_anneals_to_one_over_the_budget() {
        assert_eq!(annealed_beta(0.4, 0.0), 0.4);
        assert!((annealed_beta(0.4, 0.5) - 0.7).abs() < 1e-12);
        assert_eq!(annealed_beta(0.4, 1.0), 1.0);
        assert_eq!(annealed_beta(0.4, 2.0), 1.0);
    }
}
