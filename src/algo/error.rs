//! Errors of the learning layer.

use dojo_envs::shorten;
use thiserror::Error;

/// What can go wrong building, running or restoring a learner.
#[derive(Debug, Error)]
pub enum LearnError {
    /// The algorithm name is not one dojo has.
    #[error("unknown algorithm {:?}; available: {available}", shorten(.name))]
    UnknownAlgo {
        /// The name given.
        name: String,
        /// Comma-separated algorithm names.
        available: String,
    },
    /// A hyperparameter name the algorithm does not have.
    #[error(
        "{algo} has no hyperparameter {:?}; its hyperparameters are: {allowed}",
        shorten(.name)
    )]
    UnknownHyperparameter {
        /// Algorithm.
        algo: &'static str,
        /// The unknown name.
        name: String,
        /// Comma-separated names.
        allowed: String,
    },
    /// A hyperparameter that cannot change during a run (UpdateJob), or no hyperparameter at
    /// all; the message lists those that can change.
    #[error("{}", unchangeable(.algo, .name, *.known, .changeable))]
    Unchangeable {
        /// Algorithm.
        algo: &'static str,
        /// The name given.
        name: String,
        /// Whether it is a hyperparameter of the algorithm at all.
        known: bool,
        /// Comma-separated names of those that can change.
        changeable: String,
    },
    /// A hyperparameter with a value of the wrong type or out of range.
    #[error("{algo}: hyperparameter {name} = {value} is invalid; allowed: {allowed}")]
    InvalidHyperparameter {
        /// Algorithm.
        algo: &'static str,
        /// Name.
        name: String,
        /// The value given, as JSON (cut by [`dojo_envs::shorten`]).
        value: String,
        /// What would be accepted.
        allowed: String,
    },
    /// The algorithm cannot run on this environment.
    #[error("{algo} cannot run on {env}: {reason}")]
    Incompatible {
        /// Algorithm.
        algo: &'static str,
        /// Environment id.
        env: String,
        /// Why.
        reason: String,
    },
    /// A spec that cannot start from a checkpoint (StartJob's `init_from`): it differs from
    /// the run that wrote it in something the checkpoint's state depends on.
    #[error("cannot start from this checkpoint: {reason}")]
    CannotInherit {
        /// What differs, with both values.
        reason: String,
    },
    /// The environment layer refused something.
    #[error(transparent)]
    Env(#[from] dojo_envs::EnvError),
    /// A network operation failed (shapes, files).
    #[error(transparent)]
    Nn(#[from] crate::nn::NnError),
    /// Training produced a non-finite loss or weight.
    #[error("training diverged: {what} is {value} at step {step}")]
    Diverged {
        /// Which quantity.
        what: &'static str,
        /// Its value.
        value: f64,
        /// Environment step.
        step: u64,
    },
    /// The unit in progress was abandoned at an [`crate::algo::Interrupt`] request; the
    /// learner is partway through it and must be dropped (an evaluation leaves it untouched).
    #[error("interrupted: the unit in progress was abandoned")]
    Interrupted,
    /// A checkpoint that cannot be read: malformed, corrupt, or not fitting the learner.
    #[error("bad checkpoint: {0}")]
    Checkpoint(#[from] crate::checkpoint::CheckpointError),
    /// An observation of the wrong size.
    #[error("observation has {got} values; the observation space has {expected}")]
    Observation {
        /// Values given.
        got: usize,
        /// Values expected.
        expected: usize,
    },
    /// An observation containing NaN or an infinity.
    #[error("observation[{index}] is {value}, not a finite number")]
    NonFiniteObservation {
        /// Index of the first offending value.
        index: usize,
        /// The value.
        value: f32,
    },
}

/// The message of [`LearnError::Unchangeable`].
fn unchangeable(algo: &str, name: &str, known: bool, changeable: &str) -> String {
    if known {
        format!(
            "{algo}: hyperparameter {} cannot change during a run; those that can: {changeable}",
            shorten(name)
        )
    } else {
        format!(
            "{algo} has no hyperparameter {:?}; those that can change during a run: {changeable}",
            shorten(name)
        )
    }
}

impl LearnError {
    /// A [`LearnError::Checkpoint`] for contents that parse but do not fit the learner.
    pub fn bad_checkpoint(msg: impl Into<String>) -> Self {
        Self::Checkpoint(crate::checkpoint::CheckpointError::Invalid(msg.into()))
    }
}
