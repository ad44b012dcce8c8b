//! The error type of the checkpoint format.

use safetensors::Dtype;
use thiserror::Error;

/// What can go wrong writing or reading a checkpoint (or another file sealed with a checksum).
#[derive(Debug, Error)]
pub enum CheckpointError {
    /// The bytes are not a safetensors file (truncated, malformed header or offsets).
    #[error("not a readable safetensors file: {0}")]
    Format(#[from] safetensors::SafeTensorError),
    /// The checksum recorded in the file does not match its contents, or the entries that
    /// hold it are damaged: the file changed after it was written.
    #[error("the file is corrupt: {0}")]
    Corrupt(String),
    /// The weights are in a layout this build does not read.
    #[error(
        "weights are laid out as {found}, this dojo reads {expected:?}; \
         the checkpoint was written by an older dojo and cannot be resumed"
    )]
    WeightLayout {
        /// The layout the file names, or a description of its absence.
        found: String,
        /// The layout this build reads.
        expected: &'static str,
    },
    /// A tensor or metadata entry the reader needs is absent.
    #[error("missing {what} {name}")]
    Missing {
        /// "tensor" or "entry".
        what: &'static str,
        /// Its name.
        name: String,
    },
    /// A metadata entry that does not convert to or from JSON.
    #[error("{name}: {source}")]
    Json {
        /// The entry.
        name: String,
        /// The cause.
        source: serde_json::Error,
    },
    /// A tensor of another element type than the reader expects.
    #[error("{name} is {found:?}, expected {expected:?}")]
    Dtype {
        /// The tensor.
        name: String,
        /// Its element type in the file.
        found: Dtype,
        /// The element type the reader needs.
        expected: Dtype,
    },
    /// A tensor of another length than the reader expects.
    #[error("{name} has {found} values, expected {expected}")]
    Length {
        /// The tensor.
        name: String,
        /// Its length in the file.
        found: usize,
        /// The length the reader needs.
        expected: usize,
    },
    /// A metadata name the format keeps for itself.
    #[error("metadata entry {0:?} is reserved by the checkpoint format")]
    Reserved(String),
    /// Contents that parse but do not fit what reads them (shapes, counters, configurations).
    #[error("{0}")]
    Invalid(String),
}
