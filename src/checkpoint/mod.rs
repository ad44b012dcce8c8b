//! The checkpoint file: one safetensors file holding every array of a learner (networks,
//! optimiser moments, replay buffer) as tensors and every small piece of state (config,
//! counters, generator state) as JSON in the safetensors metadata.
//!
//! safetensors is readable from Python (`safetensors.numpy.load_file`) and needs no custom
//! parser; JSON keeps the small state inspectable with a text editor.
//!
//! The metadata also records a CRC32C of the whole file ([`seal`], [`verify`]), so a file
//! changed on disk after it was written is refused rather than resumed. Files written before
//! dojo recorded it have no checksum and are read unverified ([`Checkpoint::integrity`]).
//!
//! The format sits below both `algo` and `buffer` (the learners and their replay buffers write
//! into it) and knows neither; `job::policy_file` seals its own header the same way.

mod checksum;
mod error;

use std::collections::{BTreeMap, HashMap};
use std::ops::Range;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::Serialize;
use serde::de::DeserializeOwned;

pub use checksum::{
    CHECKSUM_KEY, CHECKSUM_KIND, CHECKSUM_KIND_KEY, CHECKSUM_PLACEHOLDER, Integrity, seal, verify,
};
pub use error::CheckpointError;

/// The metadata entry naming how network weights are laid out in the parameter tensors.
const WEIGHT_LAYOUT_KEY: &str = "weight_layout";

/// The layout this build writes and reads: the panel form of [`crate::nn::Dense`]. Checkpoints
/// from before it (row-major weights, no entry) would load into scrambled networks, so they
/// are refused.
const WEIGHT_LAYOUT: &str = "panels32";

/// Metadata names the format writes itself.
const RESERVED: [&str; 3] = [WEIGHT_LAYOUT_KEY, CHECKSUM_KIND_KEY, CHECKSUM_KEY];

/// The byte range of a safetensors file's JSON header, from its length prefix.
fn header_range(bytes: &[u8]) -> Option<Range<usize>> {
    let n: [u8; 8] = bytes.get(..8)?.try_into().ok()?;
    let end = usize::try_from(u64::from_le_bytes(n))
        .ok()?
        .checked_add(8)?;
    (end <= bytes.len()).then_some(8..end)
}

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

    /// The safetensors bytes, sealed with their checksum.
    pub fn into_bytes(mut self) -> Result<Vec<u8>, CheckpointError> {
        for (key, value) in [
            (WEIGHT_LAYOUT_KEY, WEIGHT_LAYOUT),
            (CHECKSUM_KIND_KEY, CHECKSUM_KIND),
            (CHECKSUM_KEY, CHECKSUM_PLACEHOLDER),
        ] {
            self.meta.insert(key.to_owned(), value.to_owned());
        }
        let views = self
            .tensors
            .iter()
            .map(|(name, (dtype, bytes, len))| {
                TensorView::new(*dtype, vec![*len], bytes).map(|v| (name.clone(), v))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let mut bytes = safetensors::serialize(views, Some(self.meta))?;
        let header = header_range(&bytes)
            .ok_or_else(|| CheckpointError::Invalid("safetensors wrote no header".into()))?;
        seal(&mut bytes, header)?;
        Ok(bytes)
    }
}

/// A parsed checkpoint.
#[derive(Debug, PartialEq)]
pub struct Checkpoint {
    tensors: HashMap<String, (Dtype, Vec<u8>)>,
    /// The metadata without the checksum entries, which describe the file, not the state.
    meta: HashMap<String, String>,
    integrity: Integrity,
}

impl Checkpoint {
    /// Parses safetensors bytes after checking their checksum; any malformation or corruption
    /// is an error, never a panic.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, CheckpointError> {
        // Before parsing, so that any damage to a sealed file reads as corruption.
        let integrity = match header_range(bytes) {
            Some(header) => verify(bytes, header)?,
            None => Integrity::Unverified,
        };
        let (_, header) = SafeTensors::read_metadata(bytes)?;
        let mut meta = header.metadata().clone().unwrap_or_default();
        let kind = meta.remove(CHECKSUM_KIND_KEY);
        let sum = meta.remove(CHECKSUM_KEY);
        if integrity == Integrity::Unverified && (kind.is_some() || sum.is_some()) {
            return Err(CheckpointError::Corrupt(
                "its checksum entries are not in the form dojo writes them".into(),
            ));
        }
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
        Ok(Self {
            tensors,
            meta,
            integrity,
        })
    }

    /// Whether the file's checksum was verified, or it is from before dojo recorded one.
    pub fn integrity(&self) -> Integrity {
        self.integrity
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

    /// Whether the checkpoint holds a tensor called `name`.
    pub fn has_tensor(&self, name: &str) -> bool {
        self.tensors.contains_key(name)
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

    /// A small checkpoint with every kind of tensor and a metadata entry.
    fn sample() -> Vec<u8> {
        let mut w = CheckpointWriter::new();
        let params: Vec<f32> = (0..64).map(|i| i as f32 * 0.25 - 3.0).collect();
        w.f32("actor.params", &params);
        w.flags("buffer.terminated", &[true, false, true]);
        w.u32s("her.episode_start", &[0, 7, 9]);
        w.meta("progress", &[1234_u64, 6]).expect("meta");
        w.into_bytes().expect("serialise")
    }

    fn data_start(bytes: &[u8]) -> usize {
        header_range(bytes).expect("header").end
    }

    #[test]
    fn a_round_trip_is_verified_and_gives_back_what_was_written() {
        let bytes = sample();
        let c = Checkpoint::from_bytes(&bytes).expect("parse");
        assert_eq!(c.integrity(), Integrity::Verified);
        assert_eq!(c.f32("actor.params").expect("f32")[..2], [-3.0, -2.75]);
        assert_eq!(
            c.flags("buffer.terminated").expect("flags"),
            [true, false, true]
        );
        assert_eq!(c.u32s("her.episode_start").expect("u32"), [0, 7, 9]);
        assert_eq!(c.meta::<[u64; 2]>("progress").expect("meta"), [1234, 6]);
        // The checksum describes the file, not the state: it is not an entry to compare.
        assert!(c.meta::<String>(CHECKSUM_KEY).is_err());
        assert!(
            c.differences(&Checkpoint::from_bytes(&sample()).expect("parse"))
                .is_empty()
        );
        // Still a plain safetensors file, with the checksum in its metadata.
        let (_, header) = SafeTensors::read_metadata(&bytes).expect("safetensors");
        let meta = header.metadata().clone().unwrap_or_default();
        assert_eq!(
            meta.get(CHECKSUM_KIND_KEY).map(String::as_str),
            Some("crc32c")
        );
        let sum = meta.get(CHECKSUM_KEY).expect("checksum entry");
        assert!(sum.len() == 8 && sum != CHECKSUM_PLACEHOLDER, "{sum}");
    }

    #[test]
    fn every_single_bit_flip_is_refused() {
        let bytes = sample();
        let data = data_start(&bytes);
        assert!(bytes.len() - data > 256, "the sample has a data section");
        // Every bit of the file: the length prefix, the header (its checksum entries
        // included) and the tensor data, up to the last byte.
        for i in 0..bytes.len() {
            for bit in 0..8 {
                let mut damaged = bytes.clone();
                damaged[i] ^= 1 << bit;
                let err = Checkpoint::from_bytes(&damaged)
                    .expect_err(&format!("flipping bit {bit} of byte {i} is refused"));
                // Past the length prefix every flip is found by the checksum, so it reads as
                // corruption, not as some other malformation.
                if i >= 8 {
                    assert!(
                        matches!(err, CheckpointError::Corrupt(_)),
                        "byte {i} bit {bit}: {err}"
                    );
                }
                if i >= data {
                    let msg = err.to_string();
                    assert!(msg.contains("corrupt") && msg.contains("checksum"), "{msg}");
                }
            }
        }
    }

    #[test]
    fn overwriting_200_bytes_of_data_is_refused() {
        let bytes = sample();
        let data = data_start(&bytes);
        for at in [data, bytes.len() - 200] {
            let mut damaged = bytes.clone();
            damaged[at..at + 200].fill(0xa5);
            let err = Checkpoint::from_bytes(&damaged).expect_err("200 bytes overwritten");
            assert!(matches!(err, CheckpointError::Corrupt(_)), "{err}");
        }
    }

    #[test]
    fn a_file_without_checksum_entries_is_read_unverified() {
        // What this dojo wrote before it recorded checksums: panel weights, no entries.
        let values = [1.0_f32, 2.0];
        let raw: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let view = TensorView::new(Dtype::F32, vec![2], &raw).expect("view");
        let meta = HashMap::from([(WEIGHT_LAYOUT_KEY.to_owned(), WEIGHT_LAYOUT.to_owned())]);
        let legacy = safetensors::serialize([("actor.params", view)], Some(meta)).expect("st");
        let c = Checkpoint::from_bytes(&legacy).expect("an unsealed file is read");
        assert_eq!(c.integrity(), Integrity::Unverified);
        assert_eq!(c.f32("actor.params").expect("tensor"), values);
    }

    #[test]
    fn reserved_metadata_names_are_refused() {
        let mut w = CheckpointWriter::new();
        let err = w.meta(CHECKSUM_KEY, "0").expect_err("reserved");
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
