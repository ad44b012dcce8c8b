//! A served policy and its file: `[u64 little-endian JSON length][JSON][safetensors]`, so a
//! finished job's policies answer Act and ExportPolicy after a restart without loading the
//! whole training checkpoint.
//!
//! The JSON header carries a CRC32C of the whole file (`checkpoint::seal`), checked on load: a
//! file changed on disk is an error naming it, not a policy with different weights. Files
//! written before dojo recorded the checksum have none and are loaded unverified.

use std::path::Path;

use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::algo::Algo;
use crate::algo::noise::LearnRng;
use crate::algo::normalize::ObsNormalizer;
use crate::algo::policy::{Policy, PolicyHead};
use crate::checkpoint::{self, CHECKSUM_KIND, CHECKSUM_PLACEHOLDER};
use crate::nn::{Activation, Init, Mlp};
use dojo_envs::ActionSpace;

use super::JobError;
use super::store::write_atomic;

/// A policy and the training step it is from.
#[derive(Debug, Clone)]
pub struct Snapshot {
    /// The policy.
    pub policy: Policy,
    /// Environment steps of training behind it.
    pub step: u64,
}

#[derive(Serialize, Deserialize)]
struct Header {
    algo: Algo,
    env_id: String,
    head: PolicyHead,
    obs_dim: usize,
    /// A box (files from before discrete spaces hold one) or `{n}`.
    action_space: ActionSpace,
    sizes: Vec<usize>,
    hidden: Activation,
    output: Activation,
    step: u64,
    /// Observation statistics of a policy trained on normalised observations.
    #[serde(default)]
    normalizer: Option<ObsNormalizer>,
    /// `checkpoint::CHECKSUM_KIND_KEY`; absent in files from before checksums.
    #[serde(default)]
    checksum_kind: Option<String>,
    /// `checkpoint::CHECKSUM_KEY`: written as the placeholder, then sealed in place.
    #[serde(default)]
    checksum: Option<String>,
}

/// Writes `snapshot` to `path` atomically.
pub fn save(path: &Path, snapshot: &Snapshot) -> Result<(), JobError> {
    write_atomic(path, &encode(snapshot)?)
}

/// The file's bytes, sealed with their checksum.
fn encode(snapshot: &Snapshot) -> Result<Vec<u8>, JobError> {
    let p = &snapshot.policy;
    let layers = p.net.layers();
    let header = Header {
        algo: p.algo,
        env_id: p.env_id.clone(),
        head: p.head,
        obs_dim: p.obs_dim,
        action_space: p.action_space.clone(),
        sizes: p.net.sizes(),
        hidden: layers
            .first()
            .map_or(Activation::Identity, |l| l.activation),
        output: layers.last().map_or(Activation::Identity, |l| l.activation),
        step: snapshot.step,
        normalizer: p.normalizer.clone(),
        checksum_kind: Some(CHECKSUM_KIND.to_owned()),
        checksum: Some(CHECKSUM_PLACEHOLDER.to_owned()),
    };
    let json = serde_json::to_vec(&header).map_err(|e| JobError::Corrupt(e.to_string()))?;
    let weights = p
        .net
        .to_safetensors("")
        .map_err(|e| JobError::Learn(e.into()))?;
    let mut bytes = Vec::with_capacity(8 + json.len() + weights.len());
    bytes.extend_from_slice(&(json.len() as u64).to_le_bytes());
    bytes.extend_from_slice(&json);
    bytes.extend_from_slice(&weights);
    checkpoint::seal(&mut bytes, 8..8 + json.len())
        .map_err(|e| JobError::Internal(format!("sealing a policy file: {e}")))?;
    Ok(bytes)
}

/// Reads a file written by [`save`]; `None` when there is none. A damaged file is
/// [`JobError::Corrupt`] naming it.
pub fn load(path: &Path) -> Result<Option<Snapshot>, JobError> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(JobError::io(path, e)),
    };
    decode(&bytes, path).map(Some)
}

/// Parses and verifies the bytes of the policy file at `path` (named in errors).
fn decode(bytes: &[u8], path: &Path) -> Result<Snapshot, JobError> {
    let corrupt =
        |what: &dyn std::fmt::Display| JobError::Corrupt(format!("{}: {what}", path.display()));
    let bad = || corrupt(&"not a policy file");
    let len_bytes: [u8; 8] = bytes
        .get(..8)
        .and_then(|b| b.try_into().ok())
        .ok_or_else(bad)?;
    // A damaged length must not index past the end (or overflow the addition).
    let end = usize::try_from(u64::from_le_bytes(len_bytes))
        .ok()
        .and_then(|len| len.checked_add(8))
        .filter(|&end| end <= bytes.len())
        .ok_or_else(bad)?;
    checkpoint::verify(bytes, 8..end).map_err(|e| corrupt(&e))?;
    let header: Header = serde_json::from_slice(&bytes[8..end]).map_err(|_| bad())?;
    let weights = &bytes[end..];
    let mut rng = LearnRng::seed_from_u64(0);
    let mut net = Mlp::new(
        &header.sizes,
        header.hidden,
        header.output,
        Init::TorchDefault,
        &mut rng,
    )
    .map_err(|e| corrupt(&e))?;
    net.load_safetensors(weights, "").map_err(|e| corrupt(&e))?;
    Ok(Snapshot {
        policy: Policy {
            algo: header.algo,
            env_id: header.env_id,
            head: header.head,
            net,
            obs_dim: header.obs_dim,
            action_space: header.action_space,
            normalizer: header.normalizer,
        },
        step: header.step,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use dojo_envs::BoxSpace;

    fn snapshot() -> Snapshot {
        let mut rng = LearnRng::seed_from_u64(3);
        let net = Mlp::new(
            &[3, 16, 2],
            Activation::Relu,
            Activation::Identity,
            Init::TorchDefault,
            &mut rng,
        )
        .expect("net");
        Snapshot {
            policy: Policy {
                algo: Algo::Sac,
                env_id: "Pendulum-v1".into(),
                head: PolicyHead::SquashedGaussian,
                net,
                obs_dim: 3,
                action_space: BoxSpace::new(vec![-2.0], vec![2.0]).into(),
                normalizer: None,
            },
            step: 1200,
        }
    }

    fn path() -> &'static Path {
        Path::new("jobs/1/current.policy")
    }

    fn action(s: &Snapshot) -> Vec<f32> {
        let mut rng = LearnRng::seed_from_u64(0);
        s.policy
            .act(&[0.1, 0.9, -0.5], true, &mut rng)
            .expect("act")
    }

    /// Where the safetensors part starts.
    fn weights_start(bytes: &[u8]) -> usize {
        let len: [u8; 8] = bytes[..8].try_into().expect("8 bytes");
        8 + u64::from_le_bytes(len) as usize
    }

    #[test]
    fn a_round_trip_gives_back_the_policy() {
        let s = snapshot();
        let back = decode(&encode(&s).expect("encode"), path()).expect("decode");
        assert_eq!(back.step, 1200);
        assert_eq!(action(&back), action(&s));
    }

    #[test]
    fn every_single_bit_flip_is_an_error_naming_the_file() {
        let bytes = encode(&snapshot()).expect("encode");
        assert!(
            bytes.len() - weights_start(&bytes) > 200,
            "the sample has weights"
        );
        for i in 0..bytes.len() {
            for bit in 0..8 {
                let mut damaged = bytes.clone();
                damaged[i] ^= 1 << bit;
                let err = decode(&damaged, path())
                    .err()
                    .unwrap_or_else(|| panic!("flipping bit {bit} of byte {i} is refused"));
                let msg = err.to_string();
                assert!(
                    matches!(err, JobError::Corrupt(_)) && msg.contains("current.policy"),
                    "{msg}"
                );
            }
        }
    }

    #[test]
    fn overwriting_200_bytes_of_the_weights_is_refused() {
        let bytes = encode(&snapshot()).expect("encode");
        let start = weights_start(&bytes);
        for at in [start, bytes.len() - 200] {
            let mut damaged = bytes.clone();
            damaged[at..at + 200].fill(0xa5);
            let msg = decode(&damaged, path()).expect_err("refused").to_string();
            assert!(msg.contains("corrupt") && msg.contains("checksum"), "{msg}");
        }
    }

    #[test]
    fn a_file_without_a_checksum_is_loaded_as_before() {
        // What dojo wrote before checksums: the same header without the two entries.
        let s = snapshot();
        let bytes = encode(&s).expect("encode");
        let start = weights_start(&bytes);
        let mut header: serde_json::Value =
            serde_json::from_slice(&bytes[8..start]).expect("header");
        let fields = header.as_object_mut().expect("object");
        fields.remove("checksum_kind");
        fields.remove("checksum");
        let json = serde_json::to_vec(&header).expect("json");
        let mut legacy = (json.len() as u64).to_le_bytes().to_vec();
        legacy.extend_from_slice(&json);
        legacy.extend_from_slice(&bytes[start..]);
        let back = decode(&legacy, path()).expect("a legacy file loads");
        assert_eq!(action(&back), action(&s));
    }

    #[test]
    fn a_length_past_the_end_is_an_error_not_a_panic() {
        let bytes = encode(&snapshot()).expect("encode");
        for len in [u64::MAX, u64::MAX - 7, bytes.len() as u64, 1 << 40] {
            let mut damaged = bytes.clone();
            damaged[..8].copy_from_slice(&len.to_le_bytes());
            let msg = decode(&damaged, path()).expect_err("refused").to_string();
            assert!(msg.contains("not a policy file"), "{msg}");
        }
        for cut in [0, 5, 8, 20] {
            assert!(decode(&bytes[..cut], path()).is_err());
        }
    }
}
