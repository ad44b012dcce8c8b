//! The checkpoint file: one safetensors file holding every array of a learner (networks,
//! optimiser moments, replay buffer) as tensors and every small piece of state (config,
//! counters, generator state) as JSON in the safetensors metadata.
//!
//! safetensors is readable from Python (`safetensors.numpy.load_file`) and needs no custom
//! parser; JSON keeps the small state inspectable with a text editor.
//!
//! The format sits below both `algo` and `buffer` (the learners and their replay buffers write
//! into it) and knows neither.

mod error;

use std::collections::{BTreeMap, HashMap};

use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::Serialize;
use serde::de::DeserializeOwned;

pub use error::CheckpointError;

/// The metadata entry naming how network weights are laid out in the parameter tensors.
const WEIGHT_LAYOUT_KEY: &str = "weight_layout";

/// The layout this build writes and reads: the panel form of [`crate::nn::Dense`]. Checkpoints
/// from before it (row-major weights, no entry) would load into scrambled networks, so they
/// are refused.
const WEIGHT_LAYOUT: &str = "panels32";

/// Metadata names the format writes itself.
const RESERVED: [&str; 1] = [WEIGHT_LAYOUT_KEY];

/// Collects tensors and metadata, then writes them as safetensors bytes.
#[derive(Default)]
pub struct CheckpointWriter {
    tensors: BTreeMap<String, (Dtype, Vec<u8>, usize)>,
    meta: HashMap<String, String>,
}

impl CheckpointWriter {
    /// An empty checkpoint.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a 1-D f32 tensor.
    pub fn f32(&mut self, name: &str, values: &[f32]) {
        let bytes = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.tensors
            .insert(name.to_owned(), (Dtype::F32, bytes, values.len()));
    }

    /// Adds a 1-D tensor of flags (stored as u8).
    pub fn flags(&mut self, name: &str, values: &[bool]) {
        let bytes = values.iter().map(|&b| u8::from(b)).collect();
        self.tensors
            .insert(name.to_owned(), (Dtype::U8, bytes, values.len()));
    }

    /// Adds a 1-D u32 tensor.
    pub fn u32s(&mut self, name: &str, values: &[u32]) {
        let bytes = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.tensors
            .insert(name.to_owned(), (Dtype::U32, bytes, values.len()));
    }

    /// Adds a JSON metadata entry.
    pub fn meta<T: Serialize + ?Sized>(
        &mut self,
        name: &str,
        value: &T,
    ) -> Result<(), CheckpointError> {
        if RESERVED.contains(&name) {
            return Err(CheckpointError::Reserved(name.to_owned()));
        }
        let json = serde_json::to_string(value).map_err(|source| CheckpointError::Json {
            name: name.to_owned(),
            source,
        })?;
        self.meta.insert(name.to_owned(), json);
        Ok(())
    }

    /// The safetensors bytes.
    pub fn into_bytes(mut self) -> Result<Vec<u8>, CheckpointError> {
        self.meta
            .insert(WEIGHT_LAYOUT_KEY.to_owned(), WEIGHT_LAYOUT.to_owned());
        let views = self
            .tensors
            .iter()
            .map(|(name, (dtype, bytes, len))| {
                TensorView::new(*dtype, vec![*len], bytes).map(|v| (name.clone(), v))
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(safetensors::serialize(views, Some(self.meta))?)
    }
}

/// A parsed checkpoint.
#[derive(Debug, PartialEq)]
pub struct Checkpoint {
    tensors: HashMap<String, (Dtype, Vec<u8>)>,
    meta: HashMap<String, String>,
}

impl Checkpoint {
    /// Parses safetensors bytes; any malformation is an error, never a panic.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, CheckpointError> {
        let (_, header) = SafeTensors::read_metadata(bytes)?;
        let meta = header.metadata().clone().unwrap_or_default();
        match meta.get(WEIGHT_LAYOUT_KEY).map(String::as_str) {
            Some(WEIGHT_LAYOUT) => {}
            found => {
                return Err(CheckpointError::WeightLayout {
                    found: found.map_or("row-major (no weight_layout entry)".to_owned(), |f| {
                        format!("{f:?}")
                    }),
                    expected: WEIGHT_LAYOUT,
                });
            }
        }
        let st = SafeTensors::deserialize(bytes)?;
        let tensors = st
            .tensors()
            .into_iter()
            .map(|(name, view)| (name, (view.dtype(), view.data().to_vec())))
            .collect();
        Ok(Self { tensors, meta })
    }

    /// Names of the tensors and metadata entries that differ from `other`'s (for tests and
    /// diagnostics of resumed runs).
    pub fn differences(&self, other: &Checkpoint) -> Vec<String> {
        let mut names: Vec<String> = self
            .tensors
            .keys()
            .chain(other.tensors.keys())
            .filter(|k| self.tensors.get(*k) != other.tensors.get(*k))
            .chain(
                self.meta
                    .keys()
                    .chain(other.meta.keys())
                    .filter(|k| self.meta.get(*k) != other.meta.get(*k)),
            )
            .cloned()
            .collect();
        names.sort();
        names.dedup();
        names
    }

    /// A JSON metadata entry.
    pub fn meta<T: DeserializeOwned>(&self, name: &str) -> Result<T, CheckpointError> {
        let json = self
            .meta
            .get(name)
            .ok_or_else(|| CheckpointError::Missing {
                what: "entry",
                name: name.to_owned(),
            })?;
        serde_json::from_str(json).map_err(|source| CheckpointError::Json {
            name: name.to_owned(),
            source,
        })
    }

    /// The bytes of tensor `name`, which must be of element type `expected`.
    fn data(&self, name: &str, expected: Dtype) -> Result<&[u8], CheckpointError> {
        match self.tensors.get(name) {
            Some((dtype, bytes)) if *dtype == expected => Ok(bytes),
            Some((dtype, _)) => Err(CheckpointError::Dtype {
                name: name.to_owned(),
                found: *dtype,
                expected,
            }),
            None => Err(CheckpointError::Missing {
                what: "tensor",
                name: name.to_owned(),
            }),
        }
    }

    /// A 1-D f32 tensor.
    pub fn f32(&self, name: &str) -> Result<Vec<f32>, CheckpointError> {
        Ok(self
            .data(name, Dtype::F32)?
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }

    /// A 1-D f32 tensor copied into `out`, which must have the same length.
    pub fn f32_into(&self, name: &str, out: &mut [f32]) -> Result<(), CheckpointError> {
        let values = self.f32(name)?;
        if values.len() != out.len() {
            return Err(CheckpointError::Length {
                name: name.to_owned(),
                found: values.len(),
                expected: out.len(),
            });
        }
        out.copy_from_slice(&values);
        Ok(())
    }

    /// A 1-D u32 tensor.
    pub fn u32s(&self, name: &str) -> Result<Vec<u32>, CheckpointError> {
        Ok(self
            .data(name, Dtype::U32)?
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }

    /// A 1-D flag tensor.
    pub fn flags(&self, name: &str) -> Result<Vec<bool>, CheckpointError> {
        Ok(self
            .data(name, Dtype::U8)?
            .iter()
            .map(|&b| b != 0)
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reserved_metadata_names_are_refused() {
        let mut w = CheckpointWriter::new();
        let err = w.meta(WEIGHT_LAYOUT_KEY, "0").expect_err("reserved");
        assert!(matches!(err, CheckpointError::Reserved(_)), "{err}");
    }

    #[test]
    fn checkpoints_name_their_weight_layout_and_older_ones_are_refused() {
        let mut w = CheckpointWriter::new();
        w.f32("actor.params", &[1.0, 2.0]);
        let bytes = w.into_bytes().expect("serialise");
        let c = Checkpoint::from_bytes(&bytes).expect("parse");
        assert_eq!(c.f32("actor.params").expect("tensor"), [1.0, 2.0]);

        // What a dojo before the panel form wrote: the same file without the entry.
        let view = TensorView::new(Dtype::F32, vec![2], &bytes[bytes.len() - 8..]).expect("view");
        let legacy = safetensors::serialize([("actor.params", view)], None).expect("serialise");
        let err = Checkpoint::from_bytes(&legacy).expect_err("a row-major checkpoint");
        let msg = err.to_string();
        assert!(
            msg.contains("row-major") && msg.contains("older dojo"),
            "{msg}"
        );
    }
}
