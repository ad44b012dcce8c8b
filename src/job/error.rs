//! The one error type of the job layer; the server maps each variant to one status code.

use thiserror::Error;

/// What can go wrong submitting, running, watching or querying jobs.
#[derive(Debug, Error)]
pub enum JobError {
    /// A field of a request is malformed or out of range.
    #[error("{field}: {message}")]
    InvalidArgument {
        /// Path of the field, e.g. `spec.hyperparams.batch_size`.
        field: String,
        /// What was wrong and what is allowed.
        message: String,
    },
    /// No job has this id.
    #[error("no job {0:?}")]
    NotFound(String),
    /// The job's state does not allow the request.
    #[error("{0}")]
    FailedPrecondition(String),
    /// A client `request_id` was already used for a different request.
    #[error("{0}")]
    AlreadyExists(String),
    /// The request would exceed a limit of the server (memory, queue length).
    #[error("{0}")]
    ResourceExhausted(String),
    /// The SQLite store failed.
    #[error("store: {0}")]
    Store(#[from] rusqlite::Error),
    /// A file in the data directory could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The learner failed (diverged, bad checkpoint, ...).
    #[error(transparent)]
    Learn(#[from] crate::algo::LearnError),
    /// A job's checkpoint file could not be restored (corrupt, malformed, from an older dojo).
    #[error("{path}: {source}")]
    Restore {
        /// The checkpoint file.
        path: String,
        /// Why the learner could not be rebuilt from it.
        source: crate::algo::LearnError,
    },
    /// The server is shutting down; the stream can be resumed (with its last sequence
    /// number) once it is back.
    #[error("the server is shutting down; resume with after_sequence = {last_sequence}")]
    ShuttingDown {
        /// The last sequence number sent on the stream.
        last_sequence: u64,
    },
    /// The store refused to record a job's events (a full disk); the job ended FAILED in
    /// memory and is recorded so once the store takes writes again.
    #[error("{0}")]
    Unrecorded(String),
    /// A bug: a learner panicked, a worker task died.
    #[error("internal error: {0}")]
    Internal(String),
    /// Stored data that does not decode.
    #[error("corrupt store data: {0}")]
    Corrupt(String),
}

impl JobError {
    /// An [`JobError::InvalidArgument`] for `field`.
    pub fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::InvalidArgument {
            field: field.into(),
            message: message.into(),
        }
    }

    /// An [`JobError::Io`] naming `path`.
    pub fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.display().to_string(),
            source,
        }
    }
}
