//! A CRC32C of a whole file, kept inside the file's own JSON header.
//!
//! The header holds two string entries, `"checksum_kind":"crc32c"` and
//! `"checksum":"<8 hex digits>"`. The checksum covers every byte of the file, with its own 8
//! digits read as `00000000`: the writer serialises the file with that placeholder, computes the
//! checksum and patches the digits in place, and the reader computes around them. Keeping it in
//! the header (the safetensors metadata, for checkpoints) leaves the file readable by any
//! safetensors reader.
//!
//! Two entries rather than one so that damage to either is seen: a file with neither was
//! written before dojo recorded checksums and is accepted unverified, but a file with only one
//! of them (a flipped bit in the other's name) is corrupt. CRC32C detects every change of up to
//! three bits in a file of up to 256 MiB, every burst of up to 32 bits, and any other change
//! with probability `1 - 2^-32`; it runs at memory speed (SSE 4.2 / ARMv8 instructions, chosen
//! at run time by the `crc32c` crate).
//!
//! The entries are found by their exact bytes, which compact JSON (what `serde_json` and the
//! safetensors writers produce) gives them. Inside a JSON string every `"` is escaped, so these
//! byte sequences can only be keys; dojo's own keys never contain them.

use std::ops::Range;

use super::CheckpointError;

/// The header entry naming the checksum's algorithm.
pub const CHECKSUM_KIND_KEY: &str = "checksum_kind";
/// The algorithm this build writes and verifies.
pub const CHECKSUM_KIND: &str = "crc32c";
/// The header entry holding the checksum, 8 lowercase hex digits.
pub const CHECKSUM_KEY: &str = "checksum";
/// What the checksum's digits are while the checksum is computed.
pub const CHECKSUM_PLACEHOLDER: &str = "00000000";

/// What both keys start with, quote included; then the rest of each key and `":"`.
const KEY_START: &[u8] = b"\"checksum";
const VALUE_REST: &[u8] = b"\":\"";
const KIND_REST: &[u8] = b"_kind\":\"";
const DIGITS: usize = 8;

/// What [`verify`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Integrity {
    /// The file carries a checksum and its contents match it.
    Verified,
    /// The file carries no checksum (it was written before dojo recorded one), so it cannot
    /// be verified.
    Unverified,
}

/// Writes the checksum of `bytes` over the placeholder in its header, the byte range `header`
/// of `bytes`, which must hold both entries with the placeholder as the checksum.
pub fn seal(bytes: &mut [u8], header: Range<usize>) -> Result<(), CheckpointError> {
    let at = locate(bytes, header)?.ok_or_else(|| {
        CheckpointError::Invalid("the header has no checksum entries to fill in".into())
    })?;
    if &bytes[at..at + DIGITS] != CHECKSUM_PLACEHOLDER.as_bytes() {
        return Err(CheckpointError::Invalid(
            "the checksum entry is not the placeholder".into(),
        ));
    }
    let crc = crc_around(bytes, at);
    bytes[at..at + DIGITS].copy_from_slice(format!("{crc:08x}").as_bytes());
    Ok(())
}

/// Checks the checksum of `bytes` against the one its header (the byte range `header`)
/// records. A file without checksum entries is [`Integrity::Unverified`]; a mismatch, or
/// entries that are damaged, is [`CheckpointError::Corrupt`].
pub fn verify(bytes: &[u8], header: Range<usize>) -> Result<Integrity, CheckpointError> {
    let Some(at) = locate(bytes, header)? else {
        return Ok(Integrity::Unverified);
    };
    let digits = &bytes[at..at + DIGITS];
    let recorded = std::str::from_utf8(digits)
        .ok()
        .filter(|d| {
            d.bytes()
                .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
        })
        .and_then(|d| u32::from_str_radix(d, 16).ok())
        .ok_or_else(|| {
            corrupt(format!(
                "its checksum entry holds {:?}, not 8 hex digits",
                String::from_utf8_lossy(digits)
            ))
        })?;
    let computed = crc_around(bytes, at);
    if computed != recorded {
        return Err(corrupt(format!(
            "checksum mismatch (the header records crc32c {recorded:08x}, \
             the contents give {computed:08x})"
        )));
    }
    Ok(Integrity::Verified)
}

fn corrupt(msg: String) -> CheckpointError {
    CheckpointError::Corrupt(msg)
}

/// The offset of the checksum's digits in `bytes`, after checking that the header has both
/// entries once and that they are well formed; `None` when it has neither.
fn locate(bytes: &[u8], header: Range<usize>) -> Result<Option<usize>, CheckpointError> {
    let start = header.start;
    let h = bytes
        .get(header)
        .ok_or_else(|| corrupt("its header extends past the end of the file".into()))?;
    // One pass over the header, which can be megabytes (optimiser moments are JSON).
    let (mut kinds, mut values) = (Vec::new(), Vec::new());
    for i in memchr::memmem::find_iter(h, KEY_START) {
        let rest = &h[i + KEY_START.len()..];
        if rest.starts_with(VALUE_REST) {
            values.push(i + KEY_START.len() + VALUE_REST.len());
        } else if rest.starts_with(KIND_REST) {
            kinds.push(i + KEY_START.len() + KIND_REST.len());
        }
    }
    let (kind, value) = match (kinds.as_slice(), values.as_slice()) {
        ([], []) => return Ok(None),
        ([kind], [value]) => (*kind, *value),
        _ => {
            return Err(corrupt(format!(
                "its header has {} {CHECKSUM_KIND_KEY:?} and {} {CHECKSUM_KEY:?} entries, \
                 where dojo writes one of each",
                kinds.len(),
                values.len()
            )));
        }
    };
    let kind_end = CHECKSUM_KIND.len() + 1;
    if h.get(kind..kind + kind_end) != Some(format!("{CHECKSUM_KIND}\"").as_bytes()) {
        let shown: Vec<u8> = h[kind..].iter().take(16).copied().collect();
        return Err(corrupt(format!(
            "its checksum kind starts {:?}, this dojo verifies {CHECKSUM_KIND:?}",
            String::from_utf8_lossy(&shown)
        )));
    }
    if h.get(value + DIGITS) != Some(&b'"') {
        return Err(corrupt(
            "its checksum entry is not 8 characters long".into(),
        ));
    }
    Ok(Some(start + value))
}

/// CRC32C of `bytes` with the 8 digits at `at` read as the placeholder.
fn crc_around(bytes: &[u8], at: usize) -> u32 {
    let crc = crc32c::crc32c(&bytes[..at]);
    let crc = crc32c::crc32c_append(crc, CHECKSUM_PLACEHOLDER.as_bytes());
    crc32c::crc32c_append(crc, &bytes[at + DIGITS..])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_byte_patterns_spell_the_keys() {
        let key = |rest: &[u8]| String::from_utf8([KEY_START, rest].concat()).expect("utf-8");
        assert_eq!(key(VALUE_REST), format!("\"{CHECKSUM_KEY}\":\""));
        assert_eq!(key(KIND_REST), format!("\"{CHECKSUM_KIND_KEY}\":\""));
        assert_eq!(CHECKSUM_PLACEHOLDER.len(), DIGITS);
    }
}
