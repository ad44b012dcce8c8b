//! The kernels of `kernel.rs` in plain Rust, for CPUs without AVX-512F.
//!
//! Each computes what its AVX-512 form computes, in the same order: every output of a product
//! is one sequential chain of fused multiply-adds over the inner dimension, and a dot product
//! keeps 16 partial sums reduced as `_mm512_reduce_add_ps` reduces them (halves, quarters,
//! pairs). So a row's result does not depend on which other rows are in the batch, exactly as
//! on the AVX-512 path, and nothing here allocates. (The `gemm` crate, the fallback before,
//! chose its blocking by shape and allocated its packing buffers per call.)
//!
//! `kernel.rs` checks every bound before calling here and runs these through
//! [`super::simd::vectorized`], so the loops over a panel's columns compile 8 wide with FMA on
//! an AVX2 CPU; every function is `#[inline(always)]` for that.

use super::kernel::{Epilogue, Layout, NR, Strided, panel_width};

/// Rows of `A` per tile of a full panel: 4 rows of 16 columns are 8 AVX2 accumulators, with
/// registers to spare for the panel's two vectors and a broadcast. (With 6 rows, the usual
/// AVX2 tile, LLVM shuffled the accumulators between registers on every step: 32 against
/// this tile's figure in `dojo bench learn`.)
const MR: usize = 4;
/// Columns of a full panel per tile: half of it, two AVX2 vectors.
const NH: usize = NR / 2;

/// [`super::kernel::pack_rows`].
#[inline(always)]
pub(super) fn pack_rows(
    dst: &mut [f32],
    src: &[f32],
    ld: usize,
    k: usize,
    n: usize,
    mut col_sums: Option<&mut [f32]>,
) {
    for j in 0..n.div_ceil(NR) {
        let (w, c0) = (panel_width(n, j), j * NR);
        let panel = &mut dst[c0 * k..c0 * k + k * w];
        for (p, out) in panel.chunks_exact_mut(w).enumerate() {
            let row = &src[p * ld + c0..p * ld + c0 + w];
            out.copy_from_slice(row);
            // Row by row, as the vector form adds each packed row to its sums.
            if let Some(sums) = col_sums.as_deref_mut() {
                for (s, x) in sums[c0..c0 + w].iter_mut().zip(row) {
                    *s += x;
                }
            }
        }
    }
}

/// [`super::kernel::pack_transposed`].
#[inline(always)]
pub(super) fn pack_transposed(dst: &mut [f32], src: &[f32], layout: Layout, k: usize, n: usize) {
    for j in 0..n.div_ceil(NR) {
        let (w, c0) = (panel_width(n, j), j * NR);
        let panel = &mut dst[c0 * k..c0 * k + k * w];
        for (p, out) in panel.chunks_exact_mut(w).enumerate() {
            for (dc, x) in out.iter_mut().enumerate() {
                *x = src[layout.index(n, k, c0 + dc, p)];
            }
        }
    }
}

/// [`super::kernel::gemm_packed`].
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn gemm_packed(
    c: &mut [f32],
    c_layout: Layout,
    a: Strided<'_>,
    b: &[f32],
    m: usize,
    k: usize,
    n: usize,
    epilogue: Epilogue<'_>,
) {
    for j in 0..n.div_ceil(NR) {
        let (w, c0) = (panel_width(n, j), j * NR);
        let panel = &b[c0 * k..c0 * k + k * w];
        let out = Out {
            layout: c_layout,
            m,
            c0,
            w,
            epilogue,
        };
        if w == NR {
            // A full panel in two halves, each a tile of constant width that stays in
            // registers; every element is still one chain over `p`.
            for off in [0, NH] {
                let mut i = 0;
                while i + MR <= m {
                    out.store(c, tile_full::<MR>(a, panel, off, k, i), i, off, NH);
                    i += MR;
                }
                while i < m {
                    out.store(c, tile_full::<1>(a, panel, off, k, i), i, off, NH);
                    i += 1;
                }
            }
        } else {
            for i in 0..m {
                out.store(c, tile_narrow(a, panel, w, k, i), i, 0, w);
            }
        }
    }
}

/// `R` rows of `A` from row `row0` times columns `off..off + NH` of a full panel: each
/// element one chain of fused multiply-adds over `p`, as a lane of the AVX-512 tile.
#[inline(always)]
fn tile_full<const R: usize>(
    a: Strided<'_>,
    panel: &[f32],
    off: usize,
    k: usize,
    row0: usize,
) -> [[f32; NH]; R] {
    let mut acc = [[0.0f32; NH]; R];
    // Each row of `A` sliced once, so the loop over `p` indexes within known bounds.
    let reach = k.saturating_sub(1) * a.cs + 1;
    let rows: [&[f32]; R] = std::array::from_fn(|r| &a.data[(row0 + r) * a.rs..][..reach]);
    for (p, row) in panel.chunks_exact(NR).take(k).enumerate() {
        let Ok(b) = <&[f32; NH]>::try_from(&row[off..off + NH]) else {
            unreachable!("a full panel's row holds NR columns")
        };
        let at = p * a.cs;
        for (acc, a_r) in acc.iter_mut().zip(&rows) {
            let x = a_r[at];
            for (acc, &b) in acc.iter_mut().zip(b) {
                *acc = x.mul_add(b, *acc);
            }
        }
    }
    acc
}

/// Row `row0` of `A` times a last panel narrower than [`NR`] (`w` columns).
#[inline(always)]
fn tile_narrow(a: Strided<'_>, panel: &[f32], w: usize, k: usize, row0: usize) -> [[f32; NR]; 1] {
    let mut acc = [0.0f32; NR];
    for (p, b) in panel.chunks_exact(w).take(k).enumerate() {
        let x = a.data[row0 * a.rs + p * a.cs];
        for (acc, &b) in acc[..w].iter_mut().zip(b) {
            *acc = x.mul_add(b, *acc);
        }
    }
    [acc]
}

/// Where one panel's tiles go, and what is done to them on the way.
struct Out<'a> {
    layout: Layout,
    /// Rows of `C`.
    m: usize,
    /// The panel's first column.
    c0: usize,
    /// The panel's width.
    w: usize,
    epilogue: Epilogue<'a>,
}

impl Out<'_> {
    /// Stores the first `width` columns of a tile whose top-left element is
    /// `(row0, c0 + off)`.
    #[inline(always)]
    fn store<const R: usize, const W: usize>(
        &self,
        c: &mut [f32],
        acc: [[f32; W]; R],
        row0: usize,
        off: usize,
        width: usize,
    ) {
        for (r, acc) in acc.iter().enumerate() {
            let row = row0 + r;
            let start = off
                + match self.layout {
                    Layout::Rows { ld } => row * ld + self.c0,
                    Layout::Panels => self.c0 * self.m + row * self.w,
                };
            let dst = &mut c[start..start + width];
            let col0 = self.c0 + off;
            // The epilogue chosen once per row, each arm its own loop that vectorises (per
            // element it cost a third of a 256x256 SAC update), with the AVX-512 store's
            // arithmetic: ReLU as `_mm512_max_ps` with zero second.
            match self.epilogue {
                Epilogue::Store => dst.copy_from_slice(&acc[..width]),
                Epilogue::Accumulate => {
                    for (dst, &x) in dst.iter_mut().zip(acc) {
                        *dst += x;
                    }
                }
                Epilogue::Bias(b) => {
                    for ((dst, &x), &b) in dst.iter_mut().zip(acc).zip(&b[col0..]) {
                        *dst = x + b;
                    }
                }
                Epilogue::BiasRelu(b) => {
                    for ((dst, &x), &b) in dst.iter_mut().zip(acc).zip(&b[col0..]) {
                        let v = x + b;
                        *dst = if v > 0.0 { v } else { 0.0 };
                    }
                }
                // As `_mm512_maskz_mov_ps` on `y > 0`, and `_mm512_fnmadd_ps` (one rounding
                // in `1 - y^2`).
                Epilogue::ReluGrad { y, ld } => {
                    let y = &y[row * ld + col0..][..width];
                    for ((dst, &x), &y) in dst.iter_mut().zip(acc).zip(y) {
                        *dst = if y > 0.0 { x } else { 0.0 };
                    }
                }
                Epilogue::TanhGrad { y, ld } => {
                    let y = &y[row * ld + col0..][..width];
                    for ((dst, &x), &y) in dst.iter_mut().zip(acc).zip(y) {
                        *dst = x * (-y).mul_add(y, 1.0);
                    }
                }
            }
        }
    }
}

/// [`super::kernel::dot_rows`].
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn dot_rows(
    c: &mut [f32],
    ldc: usize,
    a: &[f32],
    lda: usize,
    bt: &[f32],
    ldb: usize,
    m: usize,
    k: usize,
    n: usize,
    epilogue: Epilogue<'_>,
) {
    for i in 0..m {
        let row = &a[i * lda..i * lda + k];
        for j in 0..n {
            let w = &bt[j * ldb..j * ldb + k];
            let mut acc = [0.0f32; 16];
            let (full, tail) = (row.chunks_exact(16), w.chunks_exact(16));
            let (x_rest, w_rest) = (full.remainder(), tail.remainder());
            for (x, w) in full.zip(tail) {
                for ((acc, &x), &w) in acc.iter_mut().zip(x).zip(w) {
                    *acc = x.mul_add(w, *acc);
                }
            }
            if !x_rest.is_empty() {
                // The masked last load gives zeros past `k`, and the vector form adds their
                // products too (turning a -0 partial sum into +0).
                for (l, acc) in acc.iter_mut().enumerate() {
                    let (x, w) = (
                        x_rest.get(l).copied().unwrap_or(0.0),
                        w_rest.get(l).copied().unwrap_or(0.0),
                    );
                    *acc = x.mul_add(w, *acc);
                }
            }
            epilogue.scalar(reduce(&acc), &mut c[i * ldc + j], i, j);
        }
    }
}

/// The sum of 16 lanes in `_mm512_reduce_add_ps`'s order: the two halves, their two halves,
/// then pairs.
#[inline(always)]
fn reduce(lanes: &[f32; 16]) -> f32 {
    let mut s8 = [0.0f32; 8];
    for (i, s) in s8.iter_mut().enumerate() {
        *s = lanes[i] + lanes[i + 8];
    }
    let mut s4 = [0.0f32; 4];
    for (i, s) in s4.iter_mut().enumerate() {
        *s = s8[i] + s8[i + 4];
    }
    let (s0, s1) = (s4[0] + s4[2], s4[1] + s4[3]);
    s0 + s1
}

/// [`super::kernel::weight_grad_narrow`]: each `dW[p, j]` gets its sum over the batch, formed
/// front to back, added once.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn weight_grad_narrow(
    d_w: &mut [f32],
    x: &[f32],
    ldx: usize,
    dz: &[f32],
    ldz: usize,
    batch: usize,
    k: usize,
    n: usize,
) {
    // Per input, a sum for each output; the sums of 16 inputs at a time are formed together so
    // their loop over the batch reads `x` row by row.
    let mut acc = [[0.0f32; 16]; 16];
    for p0 in (0..k).step_by(16) {
        let width = (k - p0).min(16);
        for a in acc.iter_mut().take(n) {
            *a = [0.0; 16];
        }
        for b in 0..batch {
            let xs = &x[b * ldx + p0..b * ldx + p0 + width];
            let g = &dz[b * ldz..b * ldz + n];
            for (a, &g) in acc.iter_mut().zip(g) {
                for (a, &x) in a.iter_mut().zip(xs) {
                    *a = x.mul_add(g, *a);
                }
            }
        }
        for (j, a) in acc.iter().enumerate().take(n) {
            for (i, &s) in a[..width].iter().enumerate() {
                d_w[(p0 + i) * n + j] += s;
            }
        }
    }
}
