//! bf16 matrix products on the CPU's AMX tiles, with f32 accumulation: what a layer's products
//! run on with `precision = "bf16"` (see `dense.rs` for which layers and products).
//!
//! Why bf16 only for the products: AMX multiplies bf16 pairs at about six times the f32
//! AVX-512 rate, and a product's error is bounded relative to `sum |a| |b|` (see the tests),
//! which SGD noise swamps. Master weights, Adam moments, biases, losses, activation
//! derivatives and every element-wise pass stay f32, where bf16's 8 significant bits would
//! lose small updates outright (`w + lr * g` rounds back to `w`).
//!
//! What [`AmxToken`] guarantees: it can only be made by [`detect`], which checked CPUID for
//! AMX-TILE, AMX-BF16, AVX512-BF16, AVX-512F and AVX-512BW, that the OS enables the tile state
//! in XCR0 (bits 17 and 18), and that Linux granted this process the tile data state
//! (`arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA)`; without it the first tile
//! instruction is killed with SIGILL). Every function here that runs tile or AVX512-BF16
//! instructions takes the token, so holding one is the precondition of their `unsafe`.
//!
//! Layouts (all bf16 buffers cache-line aligned, zero-padded, owned by the caller and filled
//! without allocating):
//! - [`PackedA`], the left operand `A` (`m x k`): row-major, rows padded to a multiple of 16,
//!   the row length to a multiple of 32 (one tile row is 32 bf16 = 64 bytes). Converted from
//!   f32 on every call (activations and gradients change every call).
//! - [`PackedB`], the right operand `B` (`k x n`): the pair-interleaved ("VNNI") form
//!   `tdpbf16ps` reads, cut into blocks of 16 columns. Block `j` holds `kp / 2` rows of 64
//!   bytes; row `q` is `B[2q, c], B[2q + 1, c]` for the block's 16 columns `c`. So a 16 x 64
//!   byte `B` tile is 1 KB of contiguous memory. Packed once per parameter change for weights.
//! - The product walks `C` in 32 x 32 blocks (four accumulator tiles, two `A` and two `B`
//!   tiles: all eight tile registers), the edges in 16 x 16 tiles; each block goes to a 4 KB
//!   staging buffer on the stack and from there through the [`Epilogue`] into `C`, masked to
//!   `C`'s real size, so padding never reaches the caller.
//!
//! Rounding: f32 to bf16 is round-to-nearest-even, denormals to (signed) zero, NaN quieted,
//! as `vcvtne2ps2bf16` does and [`to_bf16`] emulates bit for bit. The product of two bf16 is
//! exact in f32 (8 + 8 significant bits). `tdpbf16ps` does not sum them sequentially: per
//! instruction (32 `k`) it keeps two f32 partial sums, of the pairs' first and of their second
//! elements, and adds their sum to `C` (the SDM's pseudocode, and what this machine does: a
//! sequential sum differs in about half the elements). [`gemm_bf16_reference`] sums in that
//! order and is bit-identical to the tiles (see the tests).
//!
//! Measured with `taskset -c 0 dojo bench learn --json` on a 256^3 product, one core of this
//! 2-core Xeon shared with other builds (median, fastest block in brackets): 986 (1128) GFLOP/s
//! from packed operands and 752 (1013) converting `A` from f32 per call, against 115 (140)
//! GFLOP/s for the f32 AVX-512 kernel in the same run. Packing a 256 x 256 operand takes 5-7 us
//! from rows or panels and about 9 us from a transpose (`X^T`, `W^T`).

use std::sync::OnceLock;

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

use super::kernel::{Epilogue, Layout, NR, panel_index, panel_width};

/// Rows of a tile (`A`, `C`) and `k` pairs of a `B` tile.
const TILE_ROWS: usize = 16;
/// bf16 elements of a 64-byte tile row: the `k` step of one `tdpbf16ps`.
const TILE_K: usize = 32;
/// f32 columns of a `C` tile, and columns of a `B` block.
const TILE_N: usize = 16;
/// Side of the staging block: 2 x 2 tiles.
const BLOCK: usize = 32;

/// Proof that this process may run AMX-BF16 tile and AVX512-BF16 instructions; only
/// [`detect`] makes one.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AmxToken {
    _private: (),
}

/// Why [`detect`] found no usable AMX-BF16: the text a request for bf16 products is refused
/// with.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum AmxUnavailable {
    /// Not an x86-64 build.
    #[error("AMX-BF16 needs an x86-64 CPU; this build is for {0}")]
    NotX86(&'static str),
    /// A CPUID feature bit is clear.
    #[error("this CPU lacks {feature} (cpuid.{leaf}.{subleaf}:{register} bit {bit})")]
    CpuFeature {
        /// The feature's name.
        feature: &'static str,
        /// CPUID leaf.
        leaf: u32,
        /// CPUID subleaf.
        subleaf: u32,
        /// Register holding the bit.
        register: &'static str,
        /// The bit.
        bit: u32,
    },
    /// The OS does not enable a state component the feature needs (XCR0 bit).
    #[error("the operating system does not enable {state} (XCR0 bit {bit})")]
    OsState {
        /// The state component.
        state: &'static str,
        /// Its XCR0 bit.
        bit: u32,
    },
    /// Linux refused the tile data permission.
    #[error("the kernel refused the AMX tile state (arch_prctl ARCH_REQ_XCOMP_PERM: {0})")]
    Permission(String),
    /// An OS where dojo does not know how to request the tile state.
    #[error("dojo requests the AMX tile state only on Linux; this is {0}")]
    UnsupportedOs(&'static str),
    /// Turned off by the environment variable, as if the CPU had none.
    #[error("AMX is turned off for this process ({DISABLE_VAR}=off)")]
    Disabled,
}

/// Setting this environment variable to `off` makes [`detect`] find no AMX: `"auto"` then
/// means f32, and the behaviour of a machine without AMX can be tried on one with it.
pub const DISABLE_VAR: &str = "DOJO_AMX";

/// Checks once per process that AMX-BF16 is usable and returns the token for its kernels.
///
/// # Errors
///
/// [`AmxUnavailable`] naming the first missing CPU feature, OS state or permission, or that
/// [`DISABLE_VAR`] turned it off.
pub fn detect() -> Result<AmxToken, AmxUnavailable> {
    static DETECTED: OnceLock<Result<(), AmxUnavailable>> = OnceLock::new();
    DETECTED
        .get_or_init(|| match std::env::var_os(DISABLE_VAR) {
            Some(v) if v == "off" => Err(AmxUnavailable::Disabled),
            _ => check(),
        })
        .clone()
        .map(|()| AmxToken { _private: () })
}

/// The checks of [`detect`], in the order a failure is most informative.
#[cfg(target_arch = "x86_64")]
fn check() -> Result<(), AmxUnavailable> {
    let cpu = |feature, leaf, subleaf, register, bit| AmxUnavailable::CpuFeature {
        feature,
        leaf,
        subleaf,
        register,
        bit,
    };
    // `is_x86_feature_detected` also checks that the OS saves the zmm and mask registers.
    if !std::arch::is_x86_feature_detected!("avx512f") {
        return Err(cpu("AVX-512F", 7, 0, "ebx", 16));
    }
    if !std::arch::is_x86_feature_detected!("avx512bw") {
        return Err(cpu("AVX-512BW", 7, 0, "ebx", 30));
    }
    if !std::arch::is_x86_feature_detected!("avx512bf16") {
        return Err(cpu("AVX512-BF16", 7, 1, "eax", 5));
    }
    let leaf7 = __cpuid_count(7, 0);
    if leaf7.edx >> 24 & 1 == 0 {
        return Err(cpu("AMX-TILE", 7, 0, "edx", 24));
    }
    if leaf7.edx >> 22 & 1 == 0 {
        return Err(cpu("AMX-BF16", 7, 0, "edx", 22));
    }
    if __cpuid(1).ecx >> 27 & 1 == 0 {
        return Err(AmxUnavailable::OsState {
            state: "XSAVE (cpuid.1:ecx bit 27, OSXSAVE)",
            bit: 0,
        });
    }
    // SAFETY: OSXSAVE is set (checked above), so XGETBV is enabled and XCR0 readable.
    let xcr0 = unsafe { xcr0() };
    for (bit, state) in [
        (17, "the AMX tile config state (XTILECFG)"),
        (18, "the AMX tile data state (XTILEDATA)"),
    ] {
        if xcr0 >> bit & 1 == 0 {
            return Err(AmxUnavailable::OsState { state, bit });
        }
    }
    request_tile_permission()
}

/// See the x86-64 version.
#[cfg(not(target_arch = "x86_64"))]
fn check() -> Result<(), AmxUnavailable> {
    Err(AmxUnavailable::NotX86(std::env::consts::ARCH))
}

/// XCR0, the OS-enabled state components.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "xsave")]
unsafe fn xcr0() -> u64 {
    // SAFETY: the caller checked OSXSAVE; XCR0 (register 0) always exists then.
    unsafe { _xgetbv(0) }
}

/// Asks Linux for the tile data state: it is off by default for each process (its 8 KB make
/// every context switch and signal frame larger), and a tile instruction before this dies.
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
fn request_tile_permission() -> Result<(), AmxUnavailable> {
    const ARCH_REQ_XCOMP_PERM: libc::c_long = 0x1023;
    const XFEATURE_XTILEDATA: libc::c_long = 18;
    // SAFETY: arch_prctl with ARCH_REQ_XCOMP_PERM takes an integer feature number and touches
    // no memory of ours; an unknown request only returns an error.
    let rc = unsafe {
        libc::syscall(
            libc::SYS_arch_prctl,
            ARCH_REQ_XCOMP_PERM,
            XFEATURE_XTILEDATA,
        )
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(AmxUnavailable::Permission(
            std::io::Error::last_os_error().to_string(),
        ))
    }
}

/// See the Linux version.
#[cfg(all(target_arch = "x86_64", not(target_os = "linux")))]
fn request_tile_permission() -> Result<(), AmxUnavailable> {
    Err(AmxUnavailable::UnsupportedOs(std::env::consts::OS))
}

/// f32 to bf16 bits as `vcvtneps2bf16` rounds: nearest even, denormals to signed zero, NaN
/// quieted (Intel SDM, `convert_fp32_to_bfloat16`).
pub fn to_bf16(x: f32) -> u16 {
    let bits = x.to_bits();
    if x.is_nan() {
        (bits >> 16) as u16 | 0x40
    } else if x.is_subnormal() {
        (bits >> 16) as u16 & 0x8000
    } else {
        let lsb = (bits >> 16) & 1;
        (bits.wrapping_add(0x7fff + lsb) >> 16) as u16
    }
}

/// bf16 bits to f32 (exact).
#[cfg(test)]
pub fn from_bf16(h: u16) -> f32 {
    f32::from_bits(u32::from(h) << 16)
}

/// `x` rounded up to a multiple of `to`, and at least `to`: a zero-sized operand still gets
/// one (zero) tile, so the tile loops never run zero times.
fn padded(x: usize, to: usize) -> usize {
    x.max(1).div_ceil(to) * to
}

/// Whether a row-major `rows x cols` matrix with row stride `ld` lies in `len` elements.
fn fits(len: usize, rows: usize, cols: usize, ld: usize) -> bool {
    rows == 0 || cols == 0 || (ld >= cols && len >= (rows - 1) * ld + cols)
}

/// Where the f32 elements of an operand come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Source {
    /// Element `(r, c)` is `src[r * ld + c]` (row-major).
    Rows {
        /// Row stride.
        ld: usize,
    },
    /// Element `(r, c)` is `src[c * ld + r]`: the transpose of a row-major matrix (`X^T` of
    /// a weight gradient, `W^T` of an input gradient).
    Transposed {
        /// Row stride of the stored (untransposed) matrix.
        ld: usize,
    },
    /// The matrix is stored in `kernel.rs`'s panel form, as `Dense` keeps its weights.
    Panels,
    /// The transpose of a matrix stored in panel form (`W^T` from a layer's weights).
    PanelsTransposed,
}

impl Source {
    /// Element `(r, c)` of the `rows x cols` matrix in `src`.
    #[inline(always)]
    fn get(self, src: &[f32], rows: usize, cols: usize, r: usize, c: usize) -> f32 {
        match self {
            Source::Rows { ld } => src[r * ld + c],
            Source::Transposed { ld } => src[c * ld + r],
            Source::Panels => src[panel_index(rows, cols, r, c)],
            Source::PanelsTransposed => src[panel_index(cols, rows, c, r)],
        }
    }

    /// Whether a `rows x cols` matrix read this way lies in `len` elements.
    fn fits(self, len: usize, rows: usize, cols: usize) -> bool {
        match self {
            Source::Rows { ld } => fits(len, rows, cols, ld),
            Source::Transposed { ld } => fits(len, cols, rows, ld),
            Source::Panels | Source::PanelsTransposed => len >= rows * cols,
        }
    }
}

/// One cache line of bf16.
#[derive(Clone, Copy, PartialEq)]
#[repr(C, align(64))]
struct Line([u16; 32]);

/// A zeroed, cache-line aligned bf16 buffer (tile loads and aligned stores read whole lines).
#[derive(Clone, PartialEq)]
struct Bf16Buf {
    lines: Vec<Line>,
}

impl Bf16Buf {
    /// Room for `len` bf16.
    fn zeros(len: usize) -> Self {
        Self {
            lines: vec![Line([0; 32]); len.div_ceil(32)],
        }
    }

    /// Capacity in bf16.
    fn len(&self) -> usize {
        self.lines.len() * 32
    }

    /// The elements.
    fn as_slice(&self) -> &[u16] {
        // SAFETY: `Line` is `repr(C)` around `[u16; 32]`: `32 * lines.len()` contiguous,
        // initialised `u16`.
        unsafe { std::slice::from_raw_parts(self.lines.as_ptr().cast(), self.len()) }
    }

    /// The elements, writable.
    fn as_mut_slice(&mut self) -> &mut [u16] {
        // SAFETY: as in `as_slice`, borrowed mutably.
        unsafe { std::slice::from_raw_parts_mut(self.lines.as_mut_ptr().cast(), self.len()) }
    }
}

/// The left operand `A` (`m x k`) in bf16: row-major, `m` padded to 16 and `k` to 32 with
/// zeros (see the module doc). A scratch buffer: allocate once, [`fill`](Self::fill) per call.
#[derive(Clone, PartialEq)]
pub struct PackedA {
    buf: Bf16Buf,
    m: usize,
    k: usize,
}

impl PackedA {
    /// A buffer for up to `max_m x max_k`, holding a `0 x 0` matrix.
    pub fn new(max_m: usize, max_k: usize) -> Self {
        Self {
            buf: Bf16Buf::zeros(padded(max_m, TILE_ROWS) * padded(max_k, TILE_K)),
            m: 0,
            k: 0,
        }
    }

    /// Bytes [`PackedA::new`] allocates for `max_m x max_k`.
    pub fn bytes_for(max_m: usize, max_k: usize) -> u64 {
        2 * (padded(max_m, TILE_ROWS) * padded(max_k, TILE_K)).next_multiple_of(32) as u64
    }

    /// Rows of the matrix held.
    pub fn rows(&self) -> usize {
        self.m
    }

    /// Columns (`k`) of the matrix held.
    pub fn cols(&self) -> usize {
        self.k
    }

    /// Padded row length.
    fn kp(&self) -> usize {
        padded(self.k, TILE_K)
    }

    /// Padded rows.
    fn mp(&self) -> usize {
        padded(self.m, TILE_ROWS)
    }

    /// Element `(i, p)` of the padded matrix.
    #[cfg(test)]
    fn at(&self, i: usize, p: usize) -> u16 {
        self.buf.as_slice()[i * self.kp() + p]
    }

    /// Converts the `m x k` matrix in `src` (read as `source` says) to bf16, padding with zeros;
    /// with a token, rows of a row-major source go through `vcvtne2ps2bf16` (same bits).
    ///
    /// # Panics
    ///
    /// If the shape exceeds the buffer's or `src` is shorter than the shape says.
    pub fn fill(
        &mut self,
        token: Option<AmxToken>,
        src: &[f32],
        source: Source,
        m: usize,
        k: usize,
    ) {
        let (mp, kp) = (padded(m, TILE_ROWS), padded(k, TILE_K));
        assert!(
            mp * kp <= self.buf.len(),
            "PackedA::fill: {m} x {k} exceeds the buffer"
        );
        assert!(
            source.fits(src.len(), m, k),
            "PackedA::fill: source too short"
        );
        (self.m, self.k) = (m, k);
        let dst = self.buf.as_mut_slice();
        #[cfg(target_arch = "x86_64")]
        if let Some(token) = token {
            let done = match source {
                Source::Rows { ld } => {
                    convert_rows(token, dst, kp, src, ld, m, k);
                    true
                }
                // `X^T` of a weight gradient: row `i` of `A` is column `i` of `X`.
                Source::Transposed { ld } => {
                    transpose_rows(token, dst, kp, src, ld, m, k);
                    true
                }
                Source::Panels | Source::PanelsTransposed => false,
            };
            if done {
                dst[m * kp..mp * kp].fill(0);
                return;
            }
        }
        for i in 0..mp {
            for p in 0..kp {
                dst[i * kp + p] = if i < m && p < k {
                    to_bf16(source.get(src, m, k, i, p))
                } else {
                    0
                };
            }
        }
    }
}

impl std::fmt::Debug for PackedA {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "PackedA({} x {} of {} bf16)",
            self.m,
            self.k,
            self.buf.len()
        )
    }
}

/// The right operand `B` (`k x n`) in bf16, pair-interleaved in blocks of 16 columns (see the
/// module doc), `k` padded to 32 and `n` to 16 with zeros.
#[derive(Clone, PartialEq)]
pub struct PackedB {
    buf: Bf16Buf,
    k: usize,
    n: usize,
}

impl PackedB {
    /// A buffer for up to `max_k x max_n`, holding a `0 x 0` matrix.
    pub fn new(max_k: usize, max_n: usize) -> Self {
        Self {
            buf: Bf16Buf::zeros(padded(max_k, TILE_K) * padded(max_n, TILE_N)),
            k: 0,
            n: 0,
        }
    }

    /// Bytes [`PackedB::new`] allocates for `max_k x max_n`.
    pub fn bytes_for(max_k: usize, max_n: usize) -> u64 {
        2 * (padded(max_k, TILE_K) * padded(max_n, TILE_N)).next_multiple_of(32) as u64
    }

    /// Rows (`k`) of the matrix held.
    pub fn rows(&self) -> usize {
        self.k
    }

    /// Columns of the matrix held.
    pub fn cols(&self) -> usize {
        self.n
    }

    /// Padded rows.
    fn kp(&self) -> usize {
        padded(self.k, TILE_K)
    }

    /// Padded columns.
    fn np(&self) -> usize {
        padded(self.n, TILE_N)
    }

    /// bf16 elements per 16-column block.
    fn block_len(&self) -> usize {
        self.kp() * TILE_N
    }

    /// Where element `(p, c)` of the padded matrix is.
    fn index(&self, p: usize, c: usize) -> usize {
        (c / TILE_N) * self.block_len() + (p / 2) * 2 * TILE_N + (c % TILE_N) * 2 + p % 2
    }

    /// Element `(p, c)` of the padded matrix.
    #[cfg(test)]
    fn at(&self, p: usize, c: usize) -> u16 {
        self.buf.as_slice()[self.index(p, c)]
    }

    /// Packs the `k x n` matrix in `src` (read as `source` says) to bf16, padding with zeros;
    /// with a token, a row-major source goes through `vcvtne2ps2bf16` (same bits).
    ///
    /// # Panics
    ///
    /// If the shape exceeds the buffer's or `src` is shorter than the shape says.
    pub fn fill(
        &mut self,
        token: Option<AmxToken>,
        src: &[f32],
        source: Source,
        k: usize,
        n: usize,
    ) {
        let (kp, np) = (padded(k, TILE_K), padded(n, TILE_N));
        assert!(
            kp * np <= self.buf.len(),
            "PackedB::fill: {k} x {n} exceeds the buffer"
        );
        assert!(
            source.fits(src.len(), k, n),
            "PackedB::fill: source too short"
        );
        (self.k, self.n) = (k, n);
        #[cfg(target_arch = "x86_64")]
        if let Some(token) = token {
            let dst = self.buf.as_mut_slice();
            match source {
                Source::Rows { ld } => interleave_rows(token, dst, kp, np, src, ld, k, n),
                // Each panel is a row-major `k x w` matrix, and its 16-column blocks are
                // consecutive in `dst`.
                Source::Panels => {
                    for j in 0..n.div_ceil(NR) {
                        let w = panel_width(n, j);
                        let (out, from) = (&mut dst[j * NR * kp..], &src[j * NR * k..]);
                        interleave_rows(token, out, kp, padded(w, TILE_N), from, w, k, w);
                    }
                }
                // `B[p, c] = src[c * ld + p]`.
                // SAFETY: element `(c, p)` is `src[c * ld + p]`, in `src` for `c < n`, `p < k`
                // (`source.fits`, asserted above).
                Source::Transposed { ld } => unsafe {
                    transpose_interleave(token, dst, kp, np, src, k, n, |c, p0| c * ld + p0);
                },
                // `B[p, c] = W[c, p]`, `W` (`n x k`) in panel form: `W[c, p0..p0 + 16]` is
                // contiguous in the panel of `W`'s columns holding `p0` (panels of 32).
                // SAFETY: the panel form is a permutation of the `n * k` elements, all in `src`
                // (`source.fits`, asserted above).
                Source::PanelsTransposed => unsafe {
                    transpose_interleave(token, dst, kp, np, src, k, n, |c, p0| {
                        let q = p0 / NR;
                        q * NR * n + c * panel_width(k, q) + p0 % NR
                    });
                },
            }
            return;
        }
        for c in 0..np {
            for p in 0..kp {
                let x = if p < k && c < n {
                    to_bf16(source.get(src, k, n, p, c))
                } else {
                    0
                };
                let at = self.index(p, c);
                self.buf.as_mut_slice()[at] = x;
            }
        }
    }
}

impl std::fmt::Debug for PackedB {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "PackedB({} x {} of {} bf16)",
            self.k,
            self.n,
            self.buf.len()
        )
    }
}

/// The mask of the first `valid` lanes (all 16 when `valid >= 16`).
#[inline(always)]
fn lane_mask(valid: usize) -> u16 {
    if valid >= 16 {
        u16::MAX
    } else {
        ((1u32 << valid) - 1) as u16
    }
}

/// Rows `0..m` of `A` (row-major `src`, stride `ld`) to bf16 rows of `kp` in `dst`.
#[cfg(target_arch = "x86_64")]
fn convert_rows(
    token: AmxToken,
    dst: &mut [u16],
    kp: usize,
    src: &[f32],
    ld: usize,
    m: usize,
    k: usize,
) {
    let _ = token;
    assert!(
        dst.len() >= m * kp && kp.is_multiple_of(TILE_K) && kp >= k && fits(src.len(), m, k, ld)
    );
    // SAFETY: the token proves AVX-512F/BW and AVX512-BF16; the assertion covers every store
    // (rows below `m`, `kp` each) and every unmasked load lane (columns below `k` of rows below
    // `m`); `dst` is 64-byte aligned (a `Bf16Buf`) and `kp * 2` a multiple of 64, so the
    // aligned stores are aligned.
    unsafe { convert_rows_avx512(dst.as_mut_ptr(), kp, src.as_ptr(), ld, m, k) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn convert_rows_avx512(
    dst: *mut u16,
    kp: usize,
    src: *const f32,
    ld: usize,
    m: usize,
    k: usize,
) {
    // SAFETY: see `convert_rows`; masked-off lanes are not accessed, and their addresses are
    // formed with `wrapping_add` so that none points past the slice.
    unsafe {
        for i in 0..m {
            let (row, out) = (src.wrapping_add(i * ld), dst.add(i * kp));
            for p in (0..kp).step_by(TILE_K) {
                let lo = _mm512_maskz_loadu_ps(lane_mask(k.saturating_sub(p)), row.wrapping_add(p));
                let hi = _mm512_maskz_loadu_ps(
                    lane_mask(k.saturating_sub(p + 16)),
                    row.wrapping_add(p + 16),
                );
                let v: __m512i = std::mem::transmute(_mm512_cvtne2ps_pbh(hi, lo));
                _mm512_store_si512(out.add(p).cast(), v);
            }
        }
    }
}

/// `B` (row-major `src`, stride `ld`, `k x n`) to the pair-interleaved blocks in `dst`.
#[cfg(target_arch = "x86_64")]
#[allow(clippy::too_many_arguments)]
fn interleave_rows(
    token: AmxToken,
    dst: &mut [u16],
    kp: usize,
    np: usize,
    src: &[f32],
    ld: usize,
    k: usize,
    n: usize,
) {
    let _ = token;
    assert!(dst.len() >= kp * np && kp.is_multiple_of(TILE_K) && np.is_multiple_of(TILE_N));
    assert!(kp >= k && np >= n && fits(src.len(), k, n, ld));
    // SAFETY: the token proves AVX-512F/BW and AVX512-BF16; the assertions cover every store
    // (`kp * np` elements) and every unmasked load lane (rows below `k`, columns below `n`);
    // `dst` is 64-byte aligned and every row of a block is one 64-byte line.
    unsafe { interleave_rows_avx512(dst.as_mut_ptr(), kp, np, src.as_ptr(), ld, k, n) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn interleave_rows_avx512(
    dst: *mut u16,
    kp: usize,
    np: usize,
    src: *const f32,
    ld: usize,
    k: usize,
    n: usize,
) {
    // SAFETY: see `interleave_rows`; masked-off lanes are not accessed, their addresses formed
    // with `wrapping_add`.
    unsafe {
        // Word `2c + e` of the output takes word `c + 16 e` of [row 2q | row 2q + 1].
        let pairs = pair_permutation();
        for c in (0..np).step_by(TILE_N) {
            let cols = lane_mask(n.saturating_sub(c));
            let block = dst.add(c * kp);
            for q in 0..kp / 2 {
                let row = |p: usize| {
                    let mask = if p < k { cols } else { 0 };
                    _mm512_maskz_loadu_ps(mask, src.wrapping_add(p * ld + c))
                };
                let (even, odd) = (row(2 * q), row(2 * q + 1));
                let v: __m512i = std::mem::transmute(_mm512_cvtne2ps_pbh(odd, even));
                _mm512_store_si512(
                    block.add(q * 2 * TILE_N).cast(),
                    _mm512_permutexvar_epi16(pairs, v),
                );
            }
        }
    }
}

/// Rows `0..m` of `A` to bf16 rows of `kp` in `dst`, where `A[i, p] = src[p * ld + i]` (the
/// transpose of a row-major `k x m` matrix: `X^T` of a weight gradient). Read as 16 x 16
/// blocks transposed in registers: gathers down the columns took 30 times as long (273
/// against 9 us for 256 x 256 here, where the layout itself converts in 5-7 us).
#[cfg(target_arch = "x86_64")]
fn transpose_rows(
    token: AmxToken,
    dst: &mut [u16],
    kp: usize,
    src: &[f32],
    ld: usize,
    m: usize,
    k: usize,
) {
    let _ = token;
    assert!(
        dst.len() >= m * kp && kp.is_multiple_of(TILE_K) && kp >= k && fits(src.len(), k, m, ld)
    );
    // SAFETY: the token proves AVX-512F/BW and AVX512-BF16; stores cover rows below `m` of
    // `kp` each, inside `dst` (asserted), 64-byte aligned (a `Bf16Buf`, `kp * 2` a multiple of
    // 64); unmasked load lanes are elements `(p, i)`, `p < k`, `i < m`, of the `k x m` source,
    // inside `src` (asserted).
    unsafe { transpose_rows_avx512(dst.as_mut_ptr(), kp, src.as_ptr(), ld, m, k) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn transpose_rows_avx512(
    dst: *mut u16,
    kp: usize,
    src: *const f32,
    ld: usize,
    m: usize,
    k: usize,
) {
    // SAFETY: see `transpose_rows`; addresses of masked-off lanes are formed with
    // `wrapping_add` and not read.
    unsafe {
        for i0 in (0..m).step_by(16) {
            let cols = lane_mask(m - i0);
            let load = |p: usize| {
                if p < k {
                    _mm512_maskz_loadu_ps(cols, src.wrapping_add(p * ld + i0))
                } else {
                    _mm512_setzero_ps()
                }
            };
            for p0 in (0..kp).step_by(TILE_K) {
                let lo = transpose16(std::array::from_fn(|l| load(p0 + l)));
                let hi = transpose16(std::array::from_fn(|l| load(p0 + 16 + l)));
                for j in 0..(m - i0).min(16) {
                    let v: __m512i = std::mem::transmute(_mm512_cvtne2ps_pbh(hi[j], lo[j]));
                    _mm512_store_si512(dst.add((i0 + j) * kp + p0).cast(), v);
                }
            }
        }
    }
}

/// `B` (`k x n`) to the pair-interleaved blocks in `dst`, where `B[p, c]` is element `(c, p)`
/// of a stored `n x k` matrix whose elements `(c, p0..p0 + 16)` are contiguous from
/// `src[at(c, p0)]` for `p0` a multiple of 16 (a transpose: `W^T` of an input gradient). Read
/// as 16 x 16 blocks transposed in registers.
///
/// # Safety
///
/// `at(c, p0) + l` must lie in `src` for every `c < n`, `p0 + l < k`.
#[cfg(target_arch = "x86_64")]
#[allow(clippy::too_many_arguments)]
unsafe fn transpose_interleave(
    token: AmxToken,
    dst: &mut [u16],
    kp: usize,
    np: usize,
    src: &[f32],
    k: usize,
    n: usize,
    at: impl Fn(usize, usize) -> usize,
) {
    let _ = token;
    assert!(dst.len() >= kp * np && kp.is_multiple_of(TILE_K) && np.is_multiple_of(TILE_N));
    assert!(kp >= k && np >= n);
    // SAFETY: the token proves AVX-512F/BW and AVX512-BF16; stores cover `kp * np` elements of
    // `dst` (asserted), each a 64-byte aligned line; unmasked load lanes are in `src` by the
    // caller's contract.
    unsafe { transpose_interleave_avx512(dst.as_mut_ptr(), kp, np, src.as_ptr(), k, n, at) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn transpose_interleave_avx512(
    dst: *mut u16,
    kp: usize,
    np: usize,
    src: *const f32,
    k: usize,
    n: usize,
    at: impl Fn(usize, usize) -> usize,
) {
    // SAFETY: see `transpose_interleave`; rows of the source with `c >= n` or blocks with
    // `p0 >= k` are not read at all.
    unsafe {
        let pairs = pair_permutation();
        for c0 in (0..np).step_by(TILE_N) {
            let block = dst.add(c0 * kp);
            for p0 in (0..kp).step_by(16) {
                let lanes = lane_mask(k.saturating_sub(p0));
                let load = |c: usize| {
                    if c < n && lanes != 0 {
                        _mm512_maskz_loadu_ps(lanes, src.wrapping_add(at(c, p0)))
                    } else {
                        _mm512_setzero_ps()
                    }
                };
                // Row `j` of the transposed block is row `p0 + j` of `B`, columns `c0..c0 + 16`.
                let t = transpose16(std::array::from_fn(|l| load(c0 + l)));
                for q in 0..8 {
                    let v: __m512i =
                        std::mem::transmute(_mm512_cvtne2ps_pbh(t[2 * q + 1], t[2 * q]));
                    let row = block.add((p0 / 2 + q) * 2 * TILE_N);
                    _mm512_store_si512(row.cast(), _mm512_permutexvar_epi16(pairs, v));
                }
            }
        }
    }
}

/// The transpose of a 16 x 16 block of f32 held as 16 row vectors.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn transpose16(r: [__m512; 16]) -> [__m512; 16] {
    // Within each 128-bit lane `L`: `t[4g + j]` holds rows `4g..4g + 4` of column `4L + j`.
    let mut t = [_mm512_setzero_ps(); 16];
    for g in 0..4 {
        let (a, b, c, d) = (r[4 * g], r[4 * g + 1], r[4 * g + 2], r[4 * g + 3]);
        let (lo_ab, hi_ab) = (_mm512_unpacklo_ps(a, b), _mm512_unpackhi_ps(a, b));
        let (lo_cd, hi_cd) = (_mm512_unpacklo_ps(c, d), _mm512_unpackhi_ps(c, d));
        t[4 * g] = _mm512_shuffle_ps::<0x44>(lo_ab, lo_cd);
        t[4 * g + 1] = _mm512_shuffle_ps::<0xee>(lo_ab, lo_cd);
        t[4 * g + 2] = _mm512_shuffle_ps::<0x44>(hi_ab, hi_cd);
        t[4 * g + 3] = _mm512_shuffle_ps::<0xee>(hi_ab, hi_cd);
    }
    // Then gather lane `L` of `t[j], t[4 + j], t[8 + j], t[12 + j]` into column `4L + j`.
    let mut out = [_mm512_setzero_ps(); 16];
    for j in 0..4 {
        let even = _mm512_shuffle_f32x4::<0x88>(t[j], t[4 + j]);
        let odd = _mm512_shuffle_f32x4::<0xdd>(t[j], t[4 + j]);
        let even2 = _mm512_shuffle_f32x4::<0x88>(t[8 + j], t[12 + j]);
        let odd2 = _mm512_shuffle_f32x4::<0xdd>(t[8 + j], t[12 + j]);
        out[j] = _mm512_shuffle_f32x4::<0x88>(even, even2);
        out[8 + j] = _mm512_shuffle_f32x4::<0xdd>(even, even2);
        out[4 + j] = _mm512_shuffle_f32x4::<0x88>(odd, odd2);
        out[12 + j] = _mm512_shuffle_f32x4::<0xdd>(odd, odd2);
    }
    out
}

/// The word permutation taking [16 bf16 of row `2q` | 16 of row `2q + 1`] (what
/// `vcvtne2ps2bf16` gives) to the pairs `(B[2q, c], B[2q + 1, c])`: word `2c + e` of the output
/// is word `c + 16 e` of the input.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw")]
fn pair_permutation() -> __m512i {
    _mm512_set_epi16(
        31, 15, 30, 14, 29, 13, 28, 12, 27, 11, 26, 10, 25, 9, 24, 8, 23, 7, 22, 6, 21, 5, 20, 4,
        19, 3, 18, 2, 17, 1, 16, 0,
    )
}

/// Whether every element the epilogue reads for an `m x n` output lies in its slices.
fn epilogue_fits(epilogue: &Epilogue<'_>, m: usize, n: usize) -> bool {
    match *epilogue {
        Epilogue::Store | Epilogue::Accumulate => true,
        Epilogue::Bias(b) | Epilogue::BiasRelu(b) => b.len() >= n,
        Epilogue::ReluGrad { y, ld } | Epilogue::TanhGrad { y, ld } => fits(y.len(), m, n, ld),
    }
}

/// The epilogue on one element: the same arithmetic as the vector store in [`store_block`]
/// (ReLU as `x > 0 ? x : 0`, which is what `vmaxps x, 0` gives for NaN and -0 too).
#[inline(always)]
#[cfg(test)]
fn epilogue_scalar(epilogue: &Epilogue<'_>, x: f32, dst: &mut f32, row: usize, col: usize) {
    *dst = match *epilogue {
        Epilogue::Store => x,
        Epilogue::Accumulate => *dst + x,
        Epilogue::Bias(b) => x + b[col],
        Epilogue::BiasRelu(b) => {
            let v = x + b[col];
            if v > 0.0 { v } else { 0.0 }
        }
        Epilogue::ReluGrad { y, ld } => {
            if y[row * ld + col] > 0.0 {
                x
            } else {
                0.0
            }
        }
        Epilogue::TanhGrad { y, ld } => {
            let y = y[row * ld + col];
            x * (1.0 - y * y)
        }
    };
}

/// `C = epilogue(A B)` (`m x n`, laid out as `layout` says) in plain Rust on the same packed
/// operands,
/// summing in `tdpbf16ps`'s order, so bit-identical to [`gemm_bf16`]: the reference for the
/// tile kernel in the tests (a run in bf16 on a CPU without AMX is refused, not emulated: this
/// is far too slow to train with).
///
/// That order (Intel SDM, and measured here: a plain sequential sum differs in about half the
/// elements of a 16 x 16 x 256 product): each instruction covers 32 `k`, i.e. 16 bf16 pairs,
/// sums the products of the pairs' first elements and of their second elements in two f32
/// partial sums starting from zero, `k` ascending, then adds `even + odd` to the accumulator.
/// Every bf16 product is exact in f32; every addition rounds to nearest even and flushes a
/// denormal result to zero.
///
/// # Panics
///
/// If `A`'s columns differ from `B`'s rows, or `C` or the epilogue's operands are shorter than
/// the shapes say.
#[cfg(test)]
pub(crate) fn gemm_bf16_reference(
    c: &mut [f32],
    layout: Layout,
    a: &PackedA,
    b: &PackedB,
    epilogue: Epilogue<'_>,
) {
    let (m, n) = check_shapes(c, layout, a, b, &epilogue);
    let ftz = |x: f32| {
        if x.is_subnormal() {
            0.0f32.copysign(x)
        } else {
            x
        }
    };
    for i in 0..m {
        for j in 0..n {
            let mut acc = 0.0f32;
            for chunk in (0..a.kp()).step_by(TILE_K) {
                let (mut even, mut odd) = (0.0f32, 0.0f32);
                for p in (chunk..chunk + TILE_K).step_by(2) {
                    even = ftz(even + from_bf16(a.at(i, p)) * from_bf16(b.at(p, j)));
                    odd = ftz(odd + from_bf16(a.at(i, p + 1)) * from_bf16(b.at(p + 1, j)));
                }
                acc = ftz(acc + ftz(even + odd));
            }
            epilogue_scalar(&epilogue, acc, &mut c[layout.index(m, n, i, j)], i, j);
        }
    }
}

/// The assertions every product makes; returns `(m, n)`.
fn check_shapes(
    c: &[f32],
    layout: Layout,
    a: &PackedA,
    b: &PackedB,
    epilogue: &Epilogue<'_>,
) -> (usize, usize) {
    let (m, n) = (a.rows(), b.cols());
    assert_eq!(
        a.cols(),
        b.rows(),
        "gemm_bf16: A's columns differ from B's rows"
    );
    assert!(layout.fits(c.len(), m, n), "gemm_bf16: C too short");
    assert!(
        epilogue_fits(epilogue, m, n),
        "gemm_bf16: epilogue operand too short"
    );
    (m, n)
}

/// The 64-byte tile configuration `ldtilecfg` reads (palette 1).
#[repr(C, align(64))]
struct TileConfig {
    palette: u8,
    start_row: u8,
    reserved: [u8; 14],
    colsb: [u16; 16],
    rows: [u8; 16],
}

/// Every tile a full 16 rows x 64 bytes: `C` tiles 0-3, `A` tiles 4-5, `B` tiles 6-7.
static CONFIG: TileConfig = {
    let mut colsb = [0u16; 16];
    let mut rows = [0u8; 16];
    let mut t = 0;
    while t < 8 {
        colsb[t] = 64;
        rows[t] = TILE_ROWS as u8;
        t += 1;
    }
    TileConfig {
        palette: 1,
        start_row: 0,
        reserved: [0; 14],
        colsb,
        rows,
    }
};

/// A 32 x 32 f32 block of `C` between the tiles and the epilogue.
#[repr(C, align(64))]
struct Stage([f32; BLOCK * BLOCK]);

/// `C = epilogue(A B)` (`m x n` = `a.rows() x b.cols()`, laid out as `layout` says: row-major,
/// or the panel form a layer's weight gradient is stored in) on the AMX tiles.
/// Bit-identical to [`gemm_bf16_reference`] on this machine (see the tests).
///
/// # Panics
///
/// As [`gemm_bf16_reference`].
pub(crate) fn gemm_bf16(
    token: AmxToken,
    c: &mut [f32],
    layout: Layout,
    a: &PackedA,
    b: &PackedB,
    epilogue: Epilogue<'_>,
) {
    let (m, n) = check_shapes(c, layout, a, b, &epilogue);
    if m == 0 || n == 0 {
        return;
    }
    #[cfg(target_arch = "x86_64")]
    // SAFETY: the token proves the tile instructions, AVX512-BF16 and AVX-512F/BW are usable and
    // the tile state permitted. The packed buffers hold `mp x kp` and `kp x np` elements (their
    // `fill` asserted the capacity), so every tile load of a 16-row or 16-column tile inside the
    // padded shapes is in bounds; stores into `C` are masked to `m x n`, checked above.
    unsafe {
        gemm_bf16_amx(token, c, layout, a, b, epilogue)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = token;
        unreachable!("an AmxToken exists only on x86-64");
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw")]
unsafe fn gemm_bf16_amx(
    _token: AmxToken,
    c: &mut [f32],
    layout: Layout,
    a: &PackedA,
    b: &PackedB,
    epilogue: Epilogue<'_>,
) {
    let (m, n, kp) = (a.rows(), b.cols(), a.kp());
    let (mp, np) = (a.mp(), b.np());
    let (a_ptr, b_ptr) = (a.buf.as_slice().as_ptr(), b.buf.as_slice().as_ptr());
    let (lda, block_len, steps) = (kp * 2, b.block_len(), kp / TILE_K);
    let mut stage = Stage([0.0; BLOCK * BLOCK]);
    let out = Out {
        c: c.as_mut_ptr(),
        layout,
        m,
        n,
        epilogue,
    };
    // SAFETY: see `gemm_bf16`. The configuration is loaded before any tile instruction and
    // released after the last one; tile data never outlives one `asm!` block (each starts with
    // `tilezero` and ends with `tilestored`), so nothing the compiler does between blocks can
    // observe or disturb it.
    unsafe {
        std::arch::asm!("ldtilecfg [{}]", in(reg) &raw const CONFIG, options(nostack, readonly));
        let mut j = 0;
        while j < np {
            let wide = j + BLOCK <= np;
            let b0 = b_ptr.add((j / TILE_N) * block_len);
            let mut i = 0;
            while i < mp {
                let a0 = a_ptr.add(i * kp);
                if wide && i + BLOCK <= mp {
                    block_2x2(a0, lda, b0, block_len * 2, steps, &mut stage);
                    out.store(&stage, i, j, BLOCK, BLOCK);
                    i += BLOCK;
                } else {
                    // A 16-row strip at the bottom, or the 16-column strip at the right.
                    for t in 0..if wide { 2 } else { 1 } {
                        block_1x1(a0, lda, b0.add(t * block_len), steps, &mut stage);
                        out.store(&stage, i, j + t * TILE_N, TILE_ROWS, TILE_N);
                    }
                    i += TILE_ROWS;
                }
            }
            j += if wide { BLOCK } else { TILE_N };
        }
        std::arch::asm!("tilerelease", options(nostack, nomem));
    }
}

/// 32 x 32 of `C` into `stage`: `A` rows from `a` (row stride `lda` bytes), `B` column blocks
/// at `b` and `b + b_next` bytes, `steps` tiles of 32 along `k`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn block_2x2(
    a: *const u16,
    lda: usize,
    b: *const u16,
    b_next: usize,
    steps: usize,
    stage: &mut Stage,
) {
    // SAFETY: the caller guarantees 32 rows of `steps * 64` bytes at `a`, two blocks of
    // `steps * 1024` bytes at `b` and `b + b_next`, and a tile configuration of full tiles.
    unsafe {
        std::arch::asm!(
            "tilezero tmm0",
            "tilezero tmm1",
            "tilezero tmm2",
            "tilezero tmm3",
            "2:",
            "tileloadd tmm4, [{a0} + {lda}*1]",
            "tileloadd tmm5, [{a1} + {lda}*1]",
            "tileloadd tmm6, [{b0} + {ldb}*1]",
            "tileloadd tmm7, [{b1} + {ldb}*1]",
            "tdpbf16ps tmm0, tmm4, tmm6",
            "tdpbf16ps tmm1, tmm4, tmm7",
            "tdpbf16ps tmm2, tmm5, tmm6",
            "tdpbf16ps tmm3, tmm5, tmm7",
            "add {a0}, 64",
            "add {a1}, 64",
            "add {b0}, 1024",
            "add {b1}, 1024",
            "dec {steps}",
            "jnz 2b",
            "tilestored [{s} + {lds}*1], tmm0",
            "tilestored [{s} + {lds}*1 + 64], tmm1",
            "tilestored [{s} + {lds}*1 + 2048], tmm2",
            "tilestored [{s} + {lds}*1 + 2112], tmm3",
            a0 = inout(reg) a => _,
            a1 = inout(reg) a.byte_add(TILE_ROWS * lda) => _,
            b0 = inout(reg) b => _,
            b1 = inout(reg) b.byte_add(b_next) => _,
            steps = inout(reg) steps => _,
            lda = in(reg) lda,
            ldb = in(reg) 64usize,
            s = in(reg) stage.0.as_mut_ptr(),
            lds = in(reg) BLOCK * 4,
            options(nostack),
        );
    }
}

/// 16 x 16 of `C` into the top left of `stage`, as [`block_2x2`] with one tile of each.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn block_1x1(a: *const u16, lda: usize, b: *const u16, steps: usize, stage: &mut Stage) {
    // SAFETY: the caller guarantees 16 rows of `steps * 64` bytes at `a`, a block of
    // `steps * 1024` bytes at `b`, and a tile configuration of full tiles.
    unsafe {
        std::arch::asm!(
            "tilezero tmm0",
            "2:",
            "tileloadd tmm4, [{a0} + {lda}*1]",
            "tileloadd tmm6, [{b0} + {ldb}*1]",
            "tdpbf16ps tmm0, tmm4, tmm6",
            "add {a0}, 64",
            "add {b0}, 1024",
            "dec {steps}",
            "jnz 2b",
            "tilestored [{s} + {lds}*1], tmm0",
            a0 = inout(reg) a => _,
            b0 = inout(reg) b => _,
            steps = inout(reg) steps => _,
            lda = in(reg) lda,
            ldb = in(reg) 64usize,
            s = in(reg) stage.0.as_mut_ptr(),
            lds = in(reg) BLOCK * 4,
            options(nostack),
        );
    }
}

/// Where and how staged blocks go.
#[cfg(target_arch = "x86_64")]
struct Out<'a> {
    c: *mut f32,
    layout: Layout,
    m: usize,
    n: usize,
    epilogue: Epilogue<'a>,
}

#[cfg(target_arch = "x86_64")]
impl Out<'_> {
    /// Stores the top-left `rows x cols` of `stage` at `(row0, col0)` of `C`, clipped to `m x n`,
    /// through the epilogue (chosen once per block, each arm its own loop, as in `kernel.rs`).
    #[inline(always)]
    unsafe fn store(&self, stage: &Stage, row0: usize, col0: usize, rows: usize, cols: usize) {
        // SAFETY: the caller checked `C` and the epilogue's operands for `m x n`; rows are
        // clipped to `m`, lanes masked to `n`.
        unsafe {
            let at = (row0, col0, rows, cols);
            let zero = _mm512_setzero_ps();
            let bias = |b: &[f32], mask, col| _mm512_maskz_loadu_ps(mask, b.as_ptr().add(col));
            let y_at = |y: &[f32], ld, mask, row, col| {
                _mm512_maskz_loadu_ps(mask, y.as_ptr().add(row * ld + col))
            };
            match self.epilogue {
                Epilogue::Store => self.each(stage, at, |x, _, _, _, _| x),
                Epilogue::Accumulate => self.each(stage, at, |x, dst, mask, _, _| {
                    _mm512_add_ps(_mm512_maskz_loadu_ps(mask, dst), x)
                }),
                Epilogue::Bias(b) => self.each(stage, at, |x, _, mask, _, col| {
                    _mm512_add_ps(x, bias(b, mask, col))
                }),
                Epilogue::BiasRelu(b) => self.each(stage, at, |x, _, mask, _, col| {
                    _mm512_max_ps(_mm512_add_ps(x, bias(b, mask, col)), zero)
                }),
                Epilogue::ReluGrad { y, ld } => self.each(stage, at, |x, _, mask, row, col| {
                    let y = y_at(y, ld, mask, row, col);
                    _mm512_maskz_mov_ps(_mm512_cmp_ps_mask::<_CMP_GT_OQ>(y, zero), x)
                }),
                Epilogue::TanhGrad { y, ld } => self.each(stage, at, |x, _, mask, row, col| {
                    let y = y_at(y, ld, mask, row, col);
                    _mm512_mul_ps(x, _mm512_sub_ps(_mm512_set1_ps(1.0), _mm512_mul_ps(y, y)))
                }),
            }
        }
    }

    /// Applies `f(x, dst, mask, row, col)` to each staged vector of the block `at` =
    /// `(row0, col0, rows, cols)` and stores the result masked.
    #[inline(always)]
    unsafe fn each(
        &self,
        stage: &Stage,
        (row0, col0, rows, cols): (usize, usize, usize, usize),
        f: impl Fn(__m512, *mut f32, u16, usize, usize) -> __m512,
    ) {
        // SAFETY: as in `store`, whose contract this is.
        unsafe {
            for r in 0..rows.min(self.m - row0) {
                let row = row0 + r;
                for v in 0..cols.min(self.n - col0).div_ceil(16) {
                    let col = col0 + 16 * v;
                    let mask = lane_mask(self.n - col);
                    let x = _mm512_load_ps(stage.0.as_ptr().add(r * BLOCK + 16 * v));
                    // A vector of 16 columns from a multiple of 16 lies in one panel.
                    let dst = self.c.add(self.layout.index(self.m, self.n, row, col));
                    _mm512_mask_storeu_ps(dst, mask, f(x, dst, mask, row, col));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::filled;

    /// The token, or `None` after printing why the calling AMX test is skipped.
    fn amx_or_skip(name: &str) -> Option<AmxToken> {
        match detect() {
            Ok(token) => Some(token),
            Err(reason) => {
                println!("SKIPPED {name}: {reason}");
                None
            }
        }
    }

    /// Sizes every dimension is tested at: tile multiples, one off either side, and odd.
    const SIZES: [usize; 8] = [1, 3, 17, 33, 255, 256, 300, 400];

    /// `(m, n, k)` triples in which every size occurs in every dimension, at least twice,
    /// with different partners.
    fn shapes() -> Vec<(usize, usize, usize)> {
        let s = |i: usize| SIZES[i % SIZES.len()];
        (0..SIZES.len())
            .flat_map(|i| [(s(i), s(i + 3), s(i + 5)), (s(i), s(i + 6), s(i + 1))])
            .collect()
    }

    /// The epilogues, with operands for an `m x n` output.
    fn epilogues<'a>(bias: &'a [f32], y: &'a [f32], n: usize) -> [Epilogue<'a>; 6] {
        [
            Epilogue::Store,
            Epilogue::Accumulate,
            Epilogue::Bias(bias),
            Epilogue::BiasRelu(bias),
            Epilogue::ReluGrad { y, ld: n },
            Epilogue::TanhGrad { y, ld: n },
        ]
    }

    /// Exact `A B` of the f32 inputs in f64, and `sum_p |a_ip| |b_pj|`, row-major `m x n`.
    fn exact(a: &[f32], b: &[f32], m: usize, n: usize, k: usize) -> (Vec<f64>, Vec<f64>) {
        let (mut c, mut s) = (vec![0.0; m * n], vec![0.0; m * n]);
        for i in 0..m {
            for p in 0..k {
                let x = f64::from(a[i * k + p]);
                for j in 0..n {
                    let y = f64::from(b[p * n + j]);
                    c[i * n + j] += x * y;
                    s[i * n + j] += (x * y).abs();
                }
            }
        }
        (c, s)
    }

    /// The epilogue in f64 on an exact product, and the magnitude the epilogue's own f32
    /// rounding is relative to (`|x| + |bias|` or `|x| + |old|`, else 0).
    fn expected(
        x: f64,
        s: f64,
        epilogue: &Epilogue<'_>,
        old: f32,
        i: usize,
        j: usize,
    ) -> (f64, f64) {
        match *epilogue {
            Epilogue::Store => (x, 0.0),
            Epilogue::Accumulate => (f64::from(old) + x, s + f64::from(old).abs()),
            Epilogue::Bias(b) => (x + f64::from(b[j]), s + f64::from(b[j]).abs()),
            Epilogue::BiasRelu(b) => ((x + f64::from(b[j])).max(0.0), s + f64::from(b[j]).abs()),
            Epilogue::ReluGrad { y, ld } => (if y[i * ld + j] > 0.0 { x } else { 0.0 }, 0.0),
            Epilogue::TanhGrad { y, ld } => {
                let y = f64::from(y[i * ld + j]);
                (x * (1.0 - y * y), s)
            }
        }
    }

    #[test]
    fn bf16_rounding_matches_the_definition() {
        // 1 + 2^-8 is halfway between 1 and 1 + 2^-7: even is 1. 1 + 3 * 2^-8 goes up.
        assert_eq!(to_bf16(1.0 + 1.0 / 256.0), to_bf16(1.0));
        assert_eq!(to_bf16(1.0 + 3.0 / 256.0), 0x3f82);
        assert_eq!(to_bf16(1.0 + 1.0 / 256.0 + 1e-7), 0x3f81);
        assert_eq!(
            to_bf16(f32::MAX),
            0x7f80,
            "the largest f32 rounds to infinity"
        );
        assert_eq!(to_bf16(f32::INFINITY), 0x7f80);
        assert_eq!(
            to_bf16(-f32::MIN_POSITIVE / 2.0),
            0x8000,
            "denormals go to signed zero"
        );
        assert_eq!(
            to_bf16(f32::from_bits(0x7f80_0001)) & 0x7fc0,
            0x7fc0,
            "NaN quieted"
        );
        for x in filled(1000, 7).into_iter().filter(|&x| x != 0.0) {
            let r = from_bf16(to_bf16(x));
            assert!(((r - x) / x).abs() <= 1.0 / 256.0, "{x} -> {r}");
        }
    }

    /// Values that exercise every rounding branch, f32 to bf16.
    fn awkward() -> Vec<f32> {
        let mut v = filled(4096, 11);
        v.extend([
            0.0,
            -0.0,
            f32::MIN_POSITIVE,
            f32::MIN_POSITIVE / 3.0,
            -f32::MIN_POSITIVE / 5.0,
            f32::MAX,
            -f32::MAX,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            f32::from_bits(0xff80_0001),
            1.0 + 1.0 / 256.0,
            1.0 + 3.0 / 256.0,
            -(1.0 + 1.0 / 256.0),
        ]);
        v.extend((0..4096u32).map(|i| f32::from_bits(i.wrapping_mul(0x9e37_79b9))));
        v
    }

    #[test]
    fn vector_conversion_is_the_scalar_rounding() {
        let Some(token) = amx_or_skip("vector_conversion_is_the_scalar_rounding") else {
            return;
        };
        let v = awkward();
        let (m, k) = (v.len() / 37, 37);
        let (mut scalar, mut vector) = (PackedA::new(m, k), PackedA::new(m, k));
        scalar.fill(None, &v, Source::Rows { ld: k }, m, k);
        vector.fill(Some(token), &v, Source::Rows { ld: k }, m, k);
        assert!(
            scalar.buf == vector.buf,
            "A: vcvtne2ps2bf16 differs from to_bf16"
        );
        let (mut scalar, mut vector) = (PackedB::new(m, k), PackedB::new(m, k));
        scalar.fill(None, &v, Source::Rows { ld: k }, m, k);
        vector.fill(Some(token), &v, Source::Rows { ld: k }, m, k);
        assert!(
            scalar.buf == vector.buf,
            "B: vcvtne2ps2bf16 differs from to_bf16"
        );
    }

    #[test]
    fn every_source_packs_the_same_matrix() {
        let (r, c) = (45, 70);
        let x = filled(r * c, 3);
        let t: Vec<f32> = (0..c * r).map(|i| x[(i % r) * c + i / r]).collect();
        // The same transpose with rows 3 wider than the matrix, as in a larger buffer.
        let wide = r + 3;
        let t_wide: Vec<f32> = (0..c * wide)
            .map(|i| {
                if i % wide < r {
                    x[(i % wide) * c + i / wide]
                } else {
                    f32::NAN
                }
            })
            .collect();
        let mut panels = vec![0.0; r * c];
        let mut panels_t = vec![0.0; r * c];
        for i in 0..r {
            for j in 0..c {
                panels[panel_index(r, c, i, j)] = x[i * c + j];
                panels_t[panel_index(c, r, j, i)] = x[i * c + j];
            }
        }
        let sources = [
            (&x[..], Source::Rows { ld: c }),
            (&t[..], Source::Transposed { ld: r }),
            (&t_wide[..c * wide - 3], Source::Transposed { ld: wide }),
            (&panels[..], Source::Panels),
            (&panels_t[..], Source::PanelsTransposed),
        ];
        let (mut a0, mut b0) = (PackedA::new(r, c), PackedB::new(r, c));
        a0.fill(None, &x, Source::Rows { ld: c }, r, c);
        b0.fill(None, &x, Source::Rows { ld: c }, r, c);
        // With a token, every source but `A` from panels (not a product the layers have) has
        // a vector path of its own; all must give the scalar path's bits.
        let token = amx_or_skip("every_source_packs_the_same_matrix (vector paths)");
        for (src, source) in sources {
            for t in [None, token] {
                let (mut a, mut b) = (PackedA::new(r, c), PackedB::new(r, c));
                a.fill(t, src, source, r, c);
                b.fill(t, src, source, r, c);
                assert!(a.buf == a0.buf && b.buf == b0.buf, "{source:?} with {t:?}");
            }
        }
        for i in 0..r {
            for j in 0..c {
                assert_eq!(a0.at(i, j), to_bf16(x[i * c + j]));
                assert_eq!(b0.at(i, j), to_bf16(x[i * c + j]));
            }
        }
    }

    /// The bound on `|C - C_exact|` for bf16 operands and f32 accumulation over `k`:
    ///
    /// - each operand rounded to bf16 (8 significant bits, nearest) has relative error at
    ///   most `u = 2^-8`, so a product of two has at most `(1 + u)^2 - 1 = 2u + u^2`; the
    ///   product itself is exact in f32 (8 + 8 bits <= 24);
    /// - the f32 sum of `k` terms, each addition rounding with relative error `2^-24`, is off by
    ///   at most `~k 2^-24 sum |terms|` (first order: `(1 + 2^-24)^k - 1`);
    /// - so `|C - C_exact| <= (2u + u^2 + k 2^-24) sum_p |a_ip| |b_pj|`, plus one more rounding
    ///   of `2^-24 (|x| + |bias|)` (or `|old|`) for an epilogue that adds. ReLU and the ReLU
    ///   mask do not increase the error; `1 - y^2` is exact-ish and at most 1 in magnitude, its
    ///   own two roundings covered by the same extra `2^-24` term with a factor 3.
    fn bound(k: usize, s: f64, extra: f64) -> f64 {
        let u = 2f64.powi(-8);
        let e = 2f64.powi(-24);
        (2.0 * u + u * u + k as f64 * e) * s + 3.0 * e * extra
    }

    /// Runs every shape and epilogue through `product`, checking against the exact result
    /// within [`bound`]; returns the largest `|error| / bound`.
    fn check_against_exact(
        name: &str,
        product: impl Fn(&mut [f32], Layout, &PackedA, &PackedB, Epilogue<'_>),
    ) -> f64 {
        let mut worst = 0.0f64;
        for (m, n, k) in shapes() {
            let (a, b) = (filled(m * k, 1), filled(k * n, 2));
            let (bias, y) = (filled(n, 3), filled(m * n, 4));
            let old = filled(m * n, 5);
            let (mut pa, mut pb) = (PackedA::new(m, k), PackedB::new(k, n));
            pa.fill(None, &a, Source::Rows { ld: k }, m, k);
            pb.fill(None, &b, Source::Rows { ld: n }, k, n);
            let (exact, sums) = exact(&a, &b, m, n, k);
            for epilogue in epilogues(&bias, &y, n) {
                let mut c = old.clone();
                product(&mut c, Layout::Rows { ld: n }, &pa, &pb, epilogue);
                for i in 0..m {
                    for j in 0..n {
                        let at = i * n + j;
                        let (want, extra) = expected(exact[at], sums[at], &epilogue, old[at], i, j);
                        let limit = bound(k, sums[at], extra);
                        let err = (f64::from(c[at]) - want).abs();
                        assert!(
                            err <= limit,
                            "{name} {m}x{n}x{k} {epilogue:?} at ({i}, {j}): {} against {want}, \
                             error {err:e} > bound {limit:e}",
                            c[at]
                        );
                        if limit > 0.0 {
                            worst = worst.max(err / limit);
                        }
                    }
                }
            }
        }
        println!("{name}: largest error / bound {worst:.3}");
        worst
    }

    #[test]
    fn reference_products_are_within_the_bf16_bound() {
        check_against_exact("gemm_bf16_reference", gemm_bf16_reference);
    }

    #[test]
    fn amx_products_are_within_the_bf16_bound() {
        let Some(token) = amx_or_skip("amx_products_are_within_the_bf16_bound") else {
            return;
        };
        check_against_exact("gemm_bf16", |c, layout, a, b, e| {
            gemm_bf16(token, c, layout, a, b, e)
        });
    }

    /// The reference sums each element's `k` products in the order `tdpbf16ps` does (two
    /// partial sums per 32 `k`, see [`gemm_bf16_reference`]), with the same roundings, so the
    /// results are identical, not merely close; also on a C with a row stride wider than `n`.
    #[test]
    fn amx_products_are_the_reference_bit_for_bit() {
        let Some(token) = amx_or_skip("amx_products_are_the_reference_bit_for_bit") else {
            return;
        };
        for (m, n, k) in shapes() {
            let ldc = n + 5;
            let (a, b) = (filled(m * k, 6), filled(k * n, 7));
            let (bias, y) = (filled(n, 8), filled(m * ldc, 9));
            let old = filled(m * ldc, 10);
            let (mut pa, mut pb) = (PackedA::new(m, k), PackedB::new(k, n));
            pa.fill(Some(token), &a, Source::Rows { ld: k }, m, k);
            pb.fill(Some(token), &b, Source::Rows { ld: n }, k, n);
            let mut mismatches = 0;
            for epilogue in epilogues(&bias, &y, ldc) {
                let (mut tiles, mut reference) = (old.clone(), old.clone());
                let layout = Layout::Rows { ld: ldc };
                gemm_bf16(token, &mut tiles, layout, &pa, &pb, epilogue);
                gemm_bf16_reference(&mut reference, layout, &pa, &pb, epilogue);
                for (t, r) in tiles.iter().zip(&reference) {
                    mismatches += usize::from(t.to_bits() != r.to_bits());
                }
                assert_eq!(
                    mismatches, 0,
                    "{m}x{n}x{k} {epilogue:?}: {mismatches} elements differ"
                );
                // Padding columns of C's rows stay untouched.
                for i in 0..m {
                    assert_eq!(
                        tiles[i * ldc + n..(i + 1) * ldc],
                        old[i * ldc + n..(i + 1) * ldc]
                    );
                }
            }
        }
    }

    /// A weight gradient is written in the panel form the layer stores `W` in: the same
    /// values as the row-major product, each where `panel_index` says, with and without tiles.
    #[test]
    fn panel_outputs_hold_the_row_major_product() {
        let token = amx_or_skip("panel_outputs_hold_the_row_major_product (tiles)");
        for (m, n, k) in shapes() {
            let (a, b) = (filled(m * k, 11), filled(k * n, 12));
            let old = filled(m * n, 13);
            let (mut pa, mut pb) = (PackedA::new(m, k), PackedB::new(k, n));
            pa.fill(token, &a, Source::Rows { ld: k }, m, k);
            pb.fill(token, &b, Source::Rows { ld: n }, k, n);
            for epilogue in [Epilogue::Store, Epilogue::Accumulate] {
                let mut rows = old.clone();
                gemm_bf16_reference(&mut rows, Layout::Rows { ld: n }, &pa, &pb, epilogue);
                let mut old_panels = vec![0.0; m * n];
                for i in 0..m {
                    for j in 0..n {
                        old_panels[panel_index(m, n, i, j)] = old[i * n + j];
                    }
                }
                let mut reference = old_panels.clone();
                gemm_bf16_reference(&mut reference, Layout::Panels, &pa, &pb, epilogue);
                let mut tiles = old_panels.clone();
                if let Some(token) = token {
                    gemm_bf16(token, &mut tiles, Layout::Panels, &pa, &pb, epilogue);
                }
                for i in 0..m {
                    for j in 0..n {
                        let at = panel_index(m, n, i, j);
                        assert_eq!(reference[at].to_bits(), rows[i * n + j].to_bits());
                        if token.is_some() {
                            assert_eq!(tiles[at].to_bits(), rows[i * n + j].to_bits());
                        }
                    }
                }
            }
        }
    }

    /// The backward products from their sources: `dY W^T` with `W` in panel form, and
    /// `X^T dY` accumulated, against the same products from explicitly transposed copies.
    #[test]
    fn transposed_sources_give_the_backward_products() {
        let token = amx_or_skip("transposed_sources_give_the_backward_products");
        let (batch, fan_in, fan_out) = (33, 17, 40);
        let x = filled(batch * fan_in, 1);
        let w = filled(fan_in * fan_out, 2);
        let dy = filled(batch * fan_out, 3);
        let mut w_panels = vec![0.0; fan_in * fan_out];
        for p in 0..fan_in {
            for c in 0..fan_out {
                w_panels[panel_index(fan_in, fan_out, p, c)] = w[p * fan_out + c];
            }
        }
        let w_t: Vec<f32> = (0..fan_out * fan_in)
            .map(|i| w[(i % fan_in) * fan_out + i / fan_in])
            .collect();
        let x_t: Vec<f32> = (0..fan_in * batch)
            .map(|i| x[(i % batch) * fan_in + i / batch])
            .collect();
        let run = |c: &mut [f32], ldc, a: &PackedA, b: &PackedB, e| {
            let layout = Layout::Rows { ld: ldc };
            match token {
                Some(t) => gemm_bf16(t, c, layout, a, b, e),
                None => gemm_bf16_reference(c, layout, a, b, e),
            }
        };
        // dX = dY W^T.
        let (mut a, mut b) = (PackedA::new(batch, fan_out), PackedB::new(fan_out, fan_in));
        a.fill(token, &dy, Source::Rows { ld: fan_out }, batch, fan_out);
        b.fill(token, &w_panels, Source::PanelsTransposed, fan_out, fan_in);
        let mut dx = vec![0.0; batch * fan_in];
        run(&mut dx, fan_in, &a, &b, Epilogue::Store);
        b.fill(token, &w_t, Source::Rows { ld: fan_in }, fan_out, fan_in);
        let mut want = vec![0.0; batch * fan_in];
        run(&mut want, fan_in, &a, &b, Epilogue::Store);
        assert_eq!(dx, want, "dY W^T");
        // dW += X^T dY.
        let (mut a, mut b) = (PackedA::new(fan_in, batch), PackedB::new(batch, fan_out));
        a.fill(token, &x, Source::Transposed { ld: fan_in }, fan_in, batch);
        b.fill(token, &dy, Source::Rows { ld: fan_out }, batch, fan_out);
        let mut dw = filled(fan_in * fan_out, 4);
        let mut want = dw.clone();
        run(&mut dw, fan_out, &a, &b, Epilogue::Accumulate);
        a.fill(token, &x_t, Source::Rows { ld: batch }, fan_in, batch);
        run(&mut want, fan_out, &a, &b, Epilogue::Accumulate);
        assert_eq!(dw, want, "X^T dY");
    }

    /// Smaller matrices in a buffer sized for larger ones: stale elements of an earlier fill
    /// must not leak into the padding.
    #[test]
    fn refilling_a_larger_buffer_pads_with_zeros() {
        let token = amx_or_skip("refilling_a_larger_buffer_pads_with_zeros");
        let (mut a, mut b) = (PackedA::new(64, 64), PackedB::new(64, 64));
        let nan = vec![f32::NAN; 64 * 64];
        a.fill(token, &nan, Source::Rows { ld: 64 }, 64, 64);
        b.fill(token, &nan, Source::Rows { ld: 64 }, 64, 64);
        let (m, n, k) = (5, 7, 3);
        a.fill(token, &filled(m * k, 1), Source::Rows { ld: k }, m, k);
        b.fill(token, &filled(k * n, 2), Source::Rows { ld: n }, k, n);
        let mut c = vec![0.0; m * n];
        gemm_bf16_reference(&mut c, Layout::Rows { ld: n }, &a, &b, Epilogue::Store);
        assert!(c.iter().all(|x| x.is_finite()));
        if let Some(token) = token {
            let mut tiles = vec![0.0; m * n];
            gemm_bf16(
                token,
                &mut tiles,
                Layout::Rows { ld: n },
                &a,
                &b,
                Epilogue::Store,
            );
            assert_eq!(tiles, c);
        }
    }

    #[test]
    fn detection_is_stable_and_explains_itself() {
        let first = detect().map(|_| ());
        assert_eq!(first, detect().map(|_| ()));
        if let Err(reason) = first {
            let text = reason.to_string();
            assert!(
                text.contains("cpuid")
                    || text.contains("XCR0")
                    || text.contains("arch_prctl")
                    || text.contains("x86")
            );
        }
    }
}
