//! Errors of the learning layer.

use thiserror::Error;

/// What can go wrong building, running or restoring a learner.
#[derive(Debug, Error)]
pub enum LearnError {
    /// The algorithm name is not one dojo has.
    #[error("unknown algorithm {name:?}; available: {available}")]
    UnknownAlgo {
        /// The name given.
        name: String,
        /// Comma-separated algorithm names.
        available: String,
    },
    /// A hyperparameter name the algorithm does not have.
    #[error("{algo} has no hyperparameter {name:?}; its hyperparameters are: {allowed}")]
    UnknownHyperparameter {
        /// Algorithm.
        algo: &'static str,
        /// The unknown name.
        name: String,
        /// Comma-separated names.
        allowed: String,
    },
    /// A hyperparameter with a value of the wrong type or out of range.
    #[error("{algo}: hyperparameter {name} = {value} is invalid; allowed: {allowed}")]
    InvalidHyperparameter {
        /// Algorithm.
        algo: &'static str,
        /// Name.
        name: String,
        /// The value given.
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
    /// A checkpoint that cannot be read: malformed, corrupt, or not fitting the learner.
    #[error("bad checkpoint: {0}")]
    Checkpoint(#[from] crate::checkpoint::CheckpointError),
    /// An observation of the wrong size or with non-finite values.
    #[error("observation has {got} values, expected {expected} finite values")]
    Observation {
        /// Values given.
        got: usize,
        /// Values expected.
        expected: usize,
    },
}

impl LearnError {
    /// A [`LearnError::Checkpoint`] for contents that parse but do not fit the learner.
    pub fn bad_checkpoint(msg: impl Into<String>) -> Self {
        Self::Checkpoint(crate::checkpoint::CheckpointError::Invalid(msg.into()))
    }
}
