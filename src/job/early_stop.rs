//! Early stopping on the evaluation mean return (`JobSpec::patience`), as Stable-Baselines3's
//! `StopTrainingOnNoModelImprovement` and Keras' `EarlyStopping(min_delta, patience)`.
//!
//! The first evaluation sets the reference mean. A later one improves when its mean exceeds
//! the reference by more than `min_delta`, and becomes the reference; one that does not adds
//! one to the count of evaluations without improvement, unless it is among the first
//! `warmup_evals`. The job ends when the count reaches `patience`: with no improvement at all,
//! at evaluation `patience + 1` (or `warmup_evals + patience`, when that is later). The
//! reference moves only on an improvement, so a run creeping up by less than `min_delta` an
//! evaluation still stops, while one whose gains add up past `min_delta` goes on.
//!
//! The state is part of the job's record and is saved with each evaluation event, in its
//! transaction, rather than recomputed from the evaluation events at a restart: it then always
//! describes exactly the evaluations recorded (a resumed learner does not redo them), and a
//! rule changed later (UpdateJob) applies from the next evaluation on instead of rewriting
//! the past.

use serde::{Deserialize, Serialize};

/// The rule a spec asks for (`JobSpec::early_stop`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EarlyStop {
    /// Evaluations in a row without improvement that end the job (at least 1).
    pub patience: u32,
    /// How much an evaluation mean must exceed the reference by to improve (>= 0).
    pub min_delta: f64,
    /// Evaluations at the start that never count against the patience.
    pub warmup_evals: u32,
}

/// An evaluation mean and the training step it was measured at.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScoredStep {
    /// Environment step of the evaluation.
    pub step: u64,
    /// Its mean return.
    pub mean: f64,
}

/// Early stopping's count over a job's recorded evaluations.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EarlyStopState {
    /// Evaluations counted (the warm-up included).
    pub evaluations: u64,
    /// Evaluations in a row, since the reference, that did not improve on it.
    pub without_improvement: u32,
    /// The evaluation of the last improvement (the first evaluation to begin with).
    pub reference: Option<ScoredStep>,
    /// Step of the latest evaluation counted.
    pub last_step: u64,
}

impl EarlyStopState {
    /// Counts the evaluation at `step` with mean `mean` under `rule`.
    pub fn observe(&mut self, rule: &EarlyStop, step: u64, mean: f64) {
        self.evaluations += 1;
        self.last_step = step;
        let improved = self
            .reference
            .is_none_or(|r| mean - r.mean > rule.min_delta);
        if improved {
            self.reference = Some(ScoredStep { step, mean });
            self.without_improvement = 0;
        } else if self.evaluations > u64::from(rule.warmup_evals) {
            self.without_improvement = self.without_improvement.saturating_add(1);
        }
    }

    /// Why the job ends at step `t` under `rule`, if its patience ran out at or before `t`.
    /// After a restart the learner may resume before the evaluation that used it up (the
    /// evaluation is recorded, the checkpoint older): it then trains on to that step and
    /// ends there, where an uninterrupted run ended.
    pub fn exhausted(&self, rule: &EarlyStop, t: u64) -> Option<String> {
        if self.without_improvement < rule.patience || t < self.last_step {
            return None;
        }
        let reference = self.reference?;
        let n = rule.patience;
        let plural = if n == 1 { "" } else { "s" };
        let detail = if rule.min_delta > 0.0 {
            format!(
                "none beat {:.2}, the evaluation mean at step {}, by more than {}",
                reference.mean, reference.step, rule.min_delta
            )
        } else {
            format!(
                "best evaluation mean {:.2} at step {}",
                reference.mean, reference.step
            )
        };
        Some(format!(
            "no improvement in {n} evaluation{plural} ({detail})"
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rule(patience: u32, min_delta: f64, warmup_evals: u32) -> EarlyStop {
        EarlyStop {
            patience,
            min_delta,
            warmup_evals,
        }
    }

    /// Runs `means` (evaluations every 1000 steps) and says at which evaluation (1-based) the
    /// job ends, if any.
    fn stops_at(rule: &EarlyStop, means: &[f64]) -> Option<usize> {
        let mut state = EarlyStopState::default();
        means.iter().enumerate().find_map(|(i, &m)| {
            let step = 1000 * (i as u64 + 1);
            state.observe(rule, step, m);
            state.exhausted(rule, step).map(|_| i + 1)
        })
    }

    #[test]
    fn without_any_improvement_the_job_ends_at_evaluation_patience_plus_one() {
        let flat = [-100.0; 10];
        assert_eq!(stops_at(&rule(1, 0.0, 0), &flat), Some(2));
        assert_eq!(stops_at(&rule(3, 0.0, 0), &flat), Some(4));
        // The first evaluation only sets the reference, so a warm-up of 1 changes nothing;
        // a longer one delays the count.
        assert_eq!(stops_at(&rule(3, 0.0, 1), &flat), Some(4));
        assert_eq!(stops_at(&rule(3, 0.0, 5), &flat), Some(8));
        assert_eq!(stops_at(&rule(20, 0.0, 0), &flat), None);
    }

    #[test]
    fn an_improvement_of_more_than_min_delta_resets_the_count() {
        // Strictly better resets with min_delta 0; an equal mean does not.
        let means = [-100.0, -100.0, -99.0, -99.0, -99.0];
        assert_eq!(stops_at(&rule(2, 0.0, 0), &means), Some(5));
        // With min_delta 5, +1 an evaluation is no improvement until the gains add up past
        // 5 over the reference (-100 -> -94.5 at the sixth), which resets the count.
        let creeping = [-100.0, -99.0, -98.0, -97.0, -96.0, -94.5, -94.0, -93.5];
        assert_eq!(stops_at(&rule(5, 5.0, 0), &creeping), None);
        assert_eq!(stops_at(&rule(3, 5.0, 0), &creeping), Some(4));
        // Exactly min_delta is not more than it.
        assert_eq!(stops_at(&rule(1, 1.0, 0), &[-10.0, -9.0]), Some(2));
        assert_eq!(stops_at(&rule(1, 1.0, 0), &[-10.0, -8.5]), None);
    }

    #[test]
    fn the_reason_names_the_patience_and_the_reference() {
        let r = rule(2, 0.0, 0);
        let mut state = EarlyStopState::default();
        for (step, mean) in [
            (1000, -150.0),
            (2000, -120.25),
            (3000, -130.0),
            (4000, -121.0),
        ] {
            state.observe(&r, step, mean);
        }
        assert_eq!(
            state.exhausted(&r, 4000).as_deref(),
            Some("no improvement in 2 evaluations (best evaluation mean -120.25 at step 2000)")
        );
        // A learner resumed at an older checkpoint trains on to the evaluation's step.
        assert_eq!(state.exhausted(&r, 3500), None);
        let r = rule(1, 1e9, 0);
        let mut state = EarlyStopState::default();
        state.observe(&r, 500, -3.0);
        state.observe(&r, 1000, 2.0);
        assert_eq!(
            state.exhausted(&r, 1000).as_deref(),
            Some(
                "no improvement in 1 evaluation (none beat -3.00, the evaluation mean at step \
                 500, by more than 1000000000)"
            )
        );
    }
}
