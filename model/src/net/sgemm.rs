//! f32 matrix products on strided slices, straight into the `gemm` crate (candle's own CPU
//! matmul backend), for the conv layers.
//!
//! Going around candle's `matmul` buys three things the conv op needs (BENCHMARKS.md, "AVX-512
//! GEMM"): transposed operands read in place (colᵀ·dY, dY·Wᵀ) with no copy; the product written
//! into a buffer the caller owns, or added into it; and the split of the threads over the
//! output's columns when it has few rows, where `gemm`'s own split leaves most of a thread idle
//! (the 8×8 and 4×4 layers at batch 1: 16 × 4608 × 512 at 69 → 144 GFLOP/s).
//!
//! The only `unsafe` of the crate is here: `gemm::gemm` takes raw pointers and strides. The
//! safe wrappers check every index the product can touch against the slices first.
#![allow(unsafe_code)]

use gemm::Parallelism;

/// Below this many rows of output the threads split its columns between them.
const SPLIT_COLUMNS_BELOW_ROWS: usize = 512;
/// Column blocks are multiples of this (one AVX-512 register of f32).
const COLUMN_ALIGN: usize = 16;

#[derive(Debug, Clone, thiserror::Error, PartialEq, Eq)]
pub enum GemmError {
    #[error(
        "matmul: {what} is {rows}×{cols} with strides ({rs}, {cs}), which does not fit in its {len} values"
    )]
    OutOfBounds { what: &'static str, rows: usize, cols: usize, rs: usize, cs: usize, len: usize },
    #[error("matmul: shapes {m}×{k} · {k2}×{n} into {len} values")]
    Shapes { m: usize, k: usize, k2: usize, n: usize, len: usize },
}

/// A read-only view of an f32 matrix: element (i, j) is `data[i·rs + j·cs]`.
#[derive(Debug, Clone, Copy)]
pub struct Mat<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    rs: usize,
    cs: usize,
}

impl<'a> Mat<'a> {
    /// A row-major `rows × cols` matrix.
    pub fn row_major(data: &'a [f32], rows: usize, cols: usize) -> Result<Self, GemmError> {
        Self::strided(data, rows, cols, cols, 1)
    }

    /// Any strides, checked: every element must lie inside `data`.
    pub fn strided(
        data: &'a [f32],
        rows: usize,
        cols: usize,
        rs: usize,
        cs: usize,
    ) -> Result<Self, GemmError> {
        let fits = rows == 0
            || cols == 0
            || (rows - 1)
                .checked_mul(rs)
                .zip((cols - 1).checked_mul(cs))
                .and_then(|(a, b)| a.checked_add(b))
                .is_some_and(|last| last < data.len());
        // Strides also feed `isize` pointer offsets.
        if !fits || isize::try_from(rs).is_err() || isize::try_from(cs).is_err() {
            return Err(GemmError::OutOfBounds {
                what: "an operand",
                rows,
                cols,
                rs,
                cs,
                len: data.len(),
            });
        }
        Ok(Self { data, rows, cols, rs, cs })
    }

    /// The transpose, as a view of the same data.
    pub fn t(self) -> Self {
        Self { rows: self.cols, cols: self.rows, rs: self.cs, cs: self.rs, ..self }
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn cols(&self) -> usize {
        self.cols
    }
}

/// `dst = a·b` (or `dst += a·b` with `accumulate`), `dst` row-major `[a.rows, b.cols]`.
pub fn matmul_into(dst: &mut [f32], a: Mat, b: Mat, accumulate: bool) -> Result<(), GemmError> {
    if !checked_work(dst, a, b, accumulate)? {
        return Ok(());
    }
    let (m, k, n) = (a.rows, a.cols, b.cols);
    let threads = rayon::current_num_threads();
    let block = n.div_ceil(threads).next_multiple_of(COLUMN_ALIGN);
    if threads > 1 && m < SPLIT_COLUMNS_BELOW_ROWS && block < n {
        // Column blocks of one row-major buffer overlap in memory, so they cannot be handed
        // out as disjoint slices; each task writes only its columns through the pointer.
        let dst_at = DstPtr(dst.as_mut_ptr());
        rayon::scope(|s| {
            for j0 in (0..n).step_by(block) {
                let w = block.min(n - j0);
                s.spawn(move |_| {
                    // SAFETY: `a` and `b` were bounds-checked when built (`Mat::strided`), and
                    // columns j0..j0+w of `b` lie inside it; `dst` holds m·n values (checked
                    // above) and this task writes only columns j0..j0+w of it, which no other
                    // task of the scope touches; the scope outlives no borrow.
                    unsafe {
                        raw(
                            dst_at.at(j0),
                            n,
                            a,
                            b.data.as_ptr().add(j0 * b.cs),
                            b.rs,
                            b.cs,
                            (m, k, w),
                            accumulate,
                            Parallelism::None,
                        )
                    }
                });
            }
        });
    } else {
        // SAFETY: as above, with the whole of `dst` (m·n values, checked) as the one writer.
        unsafe {
            raw(
                dst.as_mut_ptr(),
                n,
                a,
                b.data.as_ptr(),
                b.rs,
                b.cs,
                (m, k, n),
                accumulate,
                Parallelism::Rayon(0),
            )
        }
    }
    Ok(())
}

/// [`matmul_into`] on the calling thread only: for callers that already split the work
/// over the threads (the conv's row chunks).
pub fn matmul_into_serial(
    dst: &mut [f32],
    a: Mat,
    b: Mat,
    accumulate: bool,
) -> Result<(), GemmError> {
    if !checked_work(dst, a, b, accumulate)? {
        return Ok(());
    }
    let (m, k, n) = (a.rows, a.cols, b.cols);
    // SAFETY: `a`, `b` are checked views, `dst` holds m·n values (checked), one writer.
    unsafe {
        raw(
            dst.as_mut_ptr(),
            n,
            a,
            b.data.as_ptr(),
            b.rs,
            b.cs,
            (m, k, n),
            accumulate,
            Parallelism::None,
        )
    }
    Ok(())
}

/// The shape checks both products share: `Ok(false)` when there is nothing left to multiply
/// (an empty output, or an empty inner dimension, whose product is zero and was written).
fn checked_work(dst: &mut [f32], a: Mat, b: Mat, accumulate: bool) -> Result<bool, GemmError> {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    if b.rows != k || m.checked_mul(n) != Some(dst.len()) {
        return Err(GemmError::Shapes { m, k, k2: b.rows, n, len: dst.len() });
    }
    if k == 0 && !accumulate {
        dst.fill(0.0);
    }
    Ok(m > 0 && n > 0 && k > 0)
}

/// `a·b` into a new row-major `[a.rows, b.cols]` buffer.
pub fn matmul(a: Mat, b: Mat) -> Result<Vec<f32>, GemmError> {
    let mut dst = vec![0f32; a.rows * b.cols];
    matmul_into(&mut dst, a, b, false)?;
    Ok(dst)
}

/// A destination pointer handed to the column tasks.
#[derive(Clone, Copy)]
struct DstPtr(*mut f32);

impl DstPtr {
    /// A method, not a field access, so that closures capture the whole (Send) wrapper.
    ///
    /// # Safety
    /// `offset` must lie inside the destination buffer.
    unsafe fn at(self, offset: usize) -> *mut f32 {
        // SAFETY: the caller's contract.
        unsafe { self.0.add(offset) }
    }
}
// SAFETY: the tasks given a copy write disjoint columns (see `matmul_into`).
unsafe impl Send for DstPtr {}
unsafe impl Sync for DstPtr {}

/// # Safety
/// `dst` must be valid for writes of rows `0..m` × columns `0..n` at row stride `dst_rs`;
/// `rhs` for reads of `k × n` at strides (`rhs_rs`, `rhs_cs`); `a` is a checked view.
#[allow(clippy::too_many_arguments)]
unsafe fn raw(
    dst: *mut f32,
    dst_rs: usize,
    a: Mat,
    rhs: *const f32,
    rhs_rs: usize,
    rhs_cs: usize,
    (m, k, n): (usize, usize, usize),
    accumulate: bool,
    par: Parallelism,
) {
    // Strides fit in isize: `Mat::strided` checked them, and dst_rs = n ≤ the slice length.
    let is = |v: usize| v as isize;
    // SAFETY: the caller's contract; `gemm::gemm` reads `lhs` m × k and `rhs` k × n and writes
    // (or reads, with `read_dst`) `dst` m × n at the strides given, nothing else.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst,
            1,
            is(dst_rs),
            accumulate,
            a.data.as_ptr(),
            is(a.cs),
            is(a.rs),
            rhs,
            is(rhs_cs),
            is(rhs_rs),
            1.0,
            1.0,
            false,
            false,
            false,
            par,
        )
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    fn reference(a: Mat, b: Mat) -> Vec<f64> {
        let mut out = vec![0f64; a.rows * b.cols];
        for i in 0..a.rows {
            for j in 0..b.cols {
                out[i * b.cols + j] = (0..a.cols)
                    .map(|l| {
                        a.data[i * a.rs + l * a.cs] as f64 * b.data[l * b.rs + j * b.cs] as f64
                    })
                    .sum();
            }
        }
        out
    }

    fn values(len: usize, seed: u32) -> Vec<f32> {
        (0..len)
            .map(|i| {
                ((i as u32).wrapping_mul(2654435761).wrapping_add(seed) >> 8) as f32
                    / (1u32 << 24) as f32
                    - 0.5
            })
            .collect()
    }

    fn close(got: &[f32], want: &[f64], k: usize) {
        assert_eq!(got.len(), want.len());
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert!(
                (*g as f64 - w).abs() <= 1e-5 * (k as f64).sqrt() * 4.0,
                "element {i}: {g} vs {w}"
            );
        }
    }

    /// Every shape class the conv layers use — few rows (columns split over threads), many
    /// rows, both operands transposed — against an f64 triple loop, on a 3-thread pool so
    /// that the column split gives uneven blocks.
    #[test]
    fn products_match_a_triple_loop_in_every_layout() {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap();
        pool.install(|| {
            for (m, k, n) in
                [(1, 7, 1), (3, 5, 70), (16, 300, 100), (64, 96, 512), (600, 40, 33), (700, 17, 16)]
            {
                let a_data = values(m * k, 1);
                let b_data = values(k * n, 2);
                let a = Mat::row_major(&a_data, m, k).unwrap();
                let b = Mat::row_major(&b_data, k, n).unwrap();
                let want = reference(a, b);
                close(&matmul(a, b).unwrap(), &want, k);
                // The same operands stored transposed and read through `t()`.
                let at_data: Vec<f32> = (0..k * m).map(|i| a_data[(i % m) * k + i / m]).collect();
                let bt_data: Vec<f32> = (0..n * k).map(|i| b_data[(i % k) * n + i / k]).collect();
                let at = Mat::row_major(&at_data, k, m).unwrap().t();
                let bt = Mat::row_major(&bt_data, n, k).unwrap().t();
                close(&matmul(at, bt).unwrap(), &want, k);
                // Accumulating into what is there.
                let mut acc = vec![1f32; m * n];
                matmul_into(&mut acc, a, bt, true).unwrap();
                let want1: Vec<f64> = want.iter().map(|w| w + 1.0).collect();
                close(&acc, &want1, k);
                let mut serial = vec![1f32; m * n];
                matmul_into_serial(&mut serial, at, b, true).unwrap();
                close(&serial, &want1, k);
            }
        });
    }

    #[test]
    fn views_that_do_not_fit_and_mismatched_shapes_are_errors() {
        let data = vec![0f32; 12];
        assert!(Mat::row_major(&data, 3, 4).is_ok());
        assert!(Mat::row_major(&data, 4, 4).is_err());
        assert!(Mat::strided(&data, 2, 2, usize::MAX, 1).is_err());
        assert!(Mat::strided(&data, 0, 5, 99, 99).is_ok());
        let a = Mat::row_major(&data, 3, 4).unwrap();
        let mut dst = vec![0f32; 9];
        assert!(matches!(matmul_into(&mut dst, a, a, false), Err(GemmError::Shapes { .. })));
        let mut dst = vec![0f32; 8];
        assert!(matches!(matmul_into(&mut dst, a, a.t(), false), Err(GemmError::Shapes { .. })));
    }
}
