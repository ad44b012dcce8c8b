//! A checked, row-major front end to the `gemm` crate.
//!
//! `gemm::gemm` takes raw pointers and strides. Everything in `nn` goes through [`matmul`],
//! which checks every index the product can touch against the slice lengths first, so the
//! single `unsafe` block here is the only one in the module. Operands are strided views,
//! so `X W^T` and `dY^T X` are expressed by swapping strides, never by copying.

use gemm::Parallelism;

/// A strided, read-only view of a `rows x cols` matrix inside a slice.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Mat<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    row_stride: usize,
    col_stride: usize,
}

impl<'a> Mat<'a> {
    /// A contiguous row-major matrix: element (i, j) is `data[i * cols + j]`.
    pub(crate) fn row_major(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self {
            data,
            rows,
            cols,
            row_stride: cols,
            col_stride: 1,
        }
    }

    /// Columns `col0..col0 + cols` of a row-major matrix with row stride `ld`.
    pub(crate) fn columns(
        data: &'a [f32],
        ld: usize,
        rows: usize,
        col0: usize,
        cols: usize,
    ) -> Self {
        Self {
            data: data.get(col0..).unwrap_or_default(),
            rows,
            cols,
            row_stride: ld,
            col_stride: 1,
        }
    }

    /// The transpose, as a view (no data moves).
    pub(crate) fn t(self) -> Self {
        Self {
            data: self.data,
            rows: self.cols,
            cols: self.rows,
            row_stride: self.col_stride,
            col_stride: self.row_stride,
        }
    }

    /// Whether every element lies inside `data`.
    fn in_bounds(&self) -> bool {
        if self.rows == 0 || self.cols == 0 {
            return true;
        }
        let last = (self.rows - 1) * self.row_stride + (self.cols - 1) * self.col_stride;
        last < self.data.len()
    }
}

/// `dst = lhs * rhs` (or `dst += lhs * rhs` when `accumulate`), `dst` row-major with shape
/// `[lhs.rows, rhs.cols]` and row stride `ldd`.
///
/// # Panics
///
/// If the inner dimensions differ or a view or `dst` is too short: these are bugs in the
/// caller's shapes, never data-dependent.
pub(crate) fn matmul(
    dst: &mut [f32],
    ldd: usize,
    lhs: Mat<'_>,
    rhs: Mat<'_>,
    accumulate: bool,
    parallelism: Parallelism,
) {
    let (m, k, n) = (lhs.rows, lhs.cols, rhs.cols);
    assert_eq!(k, rhs.rows, "matmul: inner dimensions differ");
    assert!(
        lhs.in_bounds() && rhs.in_bounds(),
        "matmul: operand out of bounds"
    );
    if m == 0 || n == 0 {
        return;
    }
    assert!(
        ldd >= n && dst.len() >= (m - 1) * ldd + n,
        "matmul: destination too short"
    );
    // SAFETY: all three operands were bounds-checked above for every index gemm reads or
    // writes; `dst` is borrowed mutably so it cannot alias `lhs` or `rhs`.
    // gemm computes dst := alpha * dst + beta * lhs * rhs, reading dst only if `read_dst`.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            ldd as isize,
            accumulate,
            lhs.data.as_ptr(),
            lhs.col_stride as isize,
            lhs.row_stride as isize,
            rhs.data.as_ptr(),
            rhs.col_stride as isize,
            rhs.row_stride as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

/// The gemm parallelism for a thread count: 1 (or 0) means the calling thread only.
pub(crate) fn parallelism(threads: usize) -> Parallelism {
    if threads <= 1 {
        Parallelism::None
    } else {
        Parallelism::Rayon(threads)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::filled;

    fn naive(lhs: Mat<'_>, rhs: Mat<'_>) -> Vec<f32> {
        let mut out = vec![0.0; lhs.rows * rhs.cols];
        for i in 0..lhs.rows {
            for j in 0..rhs.cols {
                let mut s = 0.0f64;
                for p in 0..lhs.cols {
                    s += f64::from(lhs.data[i * lhs.row_stride + p * lhs.col_stride])
                        * f64::from(rhs.data[p * rhs.row_stride + j * rhs.col_stride]);
                }
                out[i * rhs.cols + j] = s as f32;
            }
        }
        out
    }

    #[test]
    fn matches_naive_for_all_transpose_combinations() {
        for &(m, k, n) in &[
            (1, 1, 1),
            (3, 4, 5),
            (17, 2, 9),
            (64, 33, 1),
            (1, 40, 7),
            (70, 70, 70),
        ] {
            let a = filled(m * k, 1);
            let b = filled(k * n, 2);
            let cases = [
                (Mat::row_major(&a, m, k), Mat::row_major(&b, k, n)),
                (Mat::row_major(&a, k, m).t(), Mat::row_major(&b, k, n)),
                (Mat::row_major(&a, m, k), Mat::row_major(&b, n, k).t()),
                (Mat::row_major(&a, k, m).t(), Mat::row_major(&b, n, k).t()),
            ];
            for (lhs, rhs) in cases {
                let want = naive(lhs, rhs);
                let mut got = vec![f32::NAN; m * n];
                matmul(&mut got, n, lhs, rhs, false, Parallelism::None);
                for (g, w) in got.iter().zip(&want) {
                    assert!((g - w).abs() < 1e-4, "{m}x{k}x{n}: {g} vs {w}");
                }
                // Accumulating adds the product once more.
                matmul(&mut got, n, lhs, rhs, true, Parallelism::None);
                for (g, w) in got.iter().zip(&want) {
                    assert!((g - 2.0 * w).abs() < 2e-4);
                }
            }
        }
    }
}
