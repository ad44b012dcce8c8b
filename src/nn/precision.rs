//! Which arithmetic a network's matrix products use: f32, or bf16 operands with f32
//! accumulation on the CPU's AMX tiles (see `amx.rs` for why only the products).

use serde::{Deserialize, Serialize};

use super::amx::{AmxUnavailable, detect};

/// The `precision` hyperparameter of every learner. Its `Default` is `F32`, what a run
/// without the field computed in (the learners' configs default to `Auto`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// f32 products (the AVX-512 kernels, or the `gemm` crate without AVX-512).
    #[default]
    F32,
    /// bf16 operands and f32 accumulation on the AMX tiles, for the products of layers whose
    /// inputs and outputs are both at least 16 wide; everything else stays f32.
    Bf16,
    /// `Bf16` where this CPU has AMX-BF16, `F32` elsewhere; decided when a run starts.
    Auto,
}

impl Precision {
    /// What a run uses on this machine: `Auto` decided, `Bf16` checked, `F32` as it is.
    ///
    /// # Errors
    ///
    /// For `Bf16` on a machine without usable AMX-BF16: why (the missing CPU feature, OS
    /// state or permission).
    pub fn resolve(self) -> Result<Precision, AmxUnavailable> {
        match self {
            Precision::F32 => Ok(Precision::F32),
            Precision::Bf16 => detect().map(|_| Precision::Bf16),
            Precision::Auto => Ok(match detect() {
                Ok(_) => Precision::Bf16,
                Err(_) => Precision::F32,
            }),
        }
    }

    /// The name the hyperparameter takes: "f32", "bf16" or "auto".
    pub fn as_str(self) -> &'static str {
        match self {
            Precision::F32 => "f32",
            Precision::Bf16 => "bf16",
            Precision::Auto => "auto",
        }
    }
}

impl std::fmt::Display for Precision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}
