//! The encoder's last layers at batch 1 with their weights held as f16.
//!
//! At batch 1 the 8×8 and 4×4 convs and the FC latent multiply few rows (64, 16, 1) by large
//! kernels (9.4, 26 and 16.8 MB in f32): their time is the time to read the kernel from
//! memory, not arithmetic. The shipped checkpoint is f16, so its kernels are exactly f16
//! values widened to f32 at load; keeping those as f16 halves the bytes read, and widening a
//! column block at a time into a cache-resident f32 buffer just before its GEMM gives the
//! same products. Kernels whose values are not all exact f16 (an f32 checkpoint) are not
//! taken this way, so results never depend on it beyond the order of additions.

use half::f16;
use half::slice::HalfFloatSliceExt;
use rayon::prelude::*;

use super::sgemm::{self, GemmError, Mat};

/// Columns per block: the widened block (`K × 16` f32, 800 KiB at K = 12800) stays near L2.
const BLOCK_COLS: usize = 16;

/// A `[K, N]` matrix in f16, stored as column blocks `[K, ≤ 16]`, each contiguous.
pub struct HalfColumns {
    data: Vec<f16>,
    k: usize,
    n: usize,
}

impl std::fmt::Debug for HalfColumns {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "HalfColumns {{ {} × {} f16 }}", self.k, self.n)
    }
}

impl HalfColumns {
    /// `at(kk, j)` gives element (kk, j) of the `[k, n]` matrix; `None` unless every element is
    /// an f16 exactly.
    fn build(k: usize, n: usize, at: impl Fn(usize, usize) -> f32) -> Option<Self> {
        let mut data = Vec::with_capacity(k * n);
        for j0 in (0..n).step_by(BLOCK_COLS) {
            let nb = BLOCK_COLS.min(n - j0);
            for kk in 0..k {
                for j in j0..j0 + nb {
                    let v = at(kk, j);
                    let h = f16::from_f32(v);
                    if h.to_f32().to_bits() != v.to_bits() {
                        return None;
                    }
                    data.push(h);
                }
            }
        }
        Some(Self { data, k, n })
    }

    /// From a row-major `[k, n]` (a conv kernel in HWIO, read as `[k·k·C_in, C_out]`).
    pub fn from_kn(w: &[f32], k: usize, n: usize) -> Option<Self> {
        (w.len() == k * n).then(|| Self::build(k, n, |kk, j| w[kk * n + j])).flatten()
    }

    /// From a row-major `[n, k]` (a linear layer's `[out, in]` weight), as its transpose.
    pub fn from_nk(w: &[f32], n: usize, k: usize) -> Option<Self> {
        (w.len() == k * n).then(|| Self::build(k, n, |kk, j| w[j * k + kk])).flatten()
    }

    /// `a · self` as a row-major `[a.rows, n]`, the column blocks spread over the threads.
    pub fn matmul(&self, a: Mat) -> Result<Vec<f32>, GemmError> {
        let (m, k, n) = (a.rows(), self.k, self.n);
        if a.cols() != k {
            return Err(GemmError::Shapes { m, k: a.cols(), k2: k, n, len: self.data.len() });
        }
        let blocks: Vec<Vec<f32>> = self
            .data
            .par_chunks(k * BLOCK_COLS)
            .map_init(
                || vec![0f32; k * BLOCK_COLS],
                |wide, block| {
                    let nb = block.len() / k.max(1);
                    let wide = &mut wide[..block.len()];
                    block.convert_to_f32_slice(wide);
                    let mut out = vec![0f32; m * nb];
                    sgemm::matmul_into_serial(&mut out, a, Mat::row_major(wide, k, nb)?, false)?;
                    Ok(out)
                },
            )
            .collect::<Result<_, GemmError>>()?;
        let mut y = vec![0f32; m * n];
        for (bi, block) in blocks.iter().enumerate() {
            let (j0, nb) = (bi * BLOCK_COLS, block.len() / m.max(1));
            for (row, src) in y.chunks_exact_mut(n).zip(block.chunks_exact(nb.max(1))) {
                row[j0..j0 + nb].copy_from_slice(src);
            }
        }
        Ok(y)
    }
}

/// `act(x · self + bias)` for `(x [M, K], bias [N])`: a linear layer with its f16 weight.
pub(crate) struct HalfLinearOp<'a> {
    pub w: &'a HalfColumns,
    pub relu: bool,
}

impl candle_core::CustomOp2 for HalfLinearOp<'_> {
    fn name(&self) -> &'static str {
        "linear-f16-weight"
    }

    fn cpu_fwd(
        &self,
        xs: &candle_core::CpuStorage,
        xl: &candle_core::Layout,
        bs: &candle_core::CpuStorage,
        bl: &candle_core::Layout,
    ) -> candle_core::Result<(candle_core::CpuStorage, candle_core::Shape)> {
        use super::conv_geom::{bias_act, contiguous_f32, gemm_err};
        let x = contiguous_f32(xs, xl, self.name())?;
        let bias = contiguous_f32(bs, bl, self.name())?;
        let (m, k) = xl.shape().dims2()?;
        if bias.len() != self.w.n {
            return Err(candle_core::Error::Msg(format!(
                "{}: bias {} for {} outputs",
                self.name(),
                bias.len(),
                self.w.n
            )));
        }
        let mut y = self.w.matmul(Mat::row_major(x, m, k).map_err(gemm_err)?).map_err(gemm_err)?;
        bias_act(&mut y, bias, self.relu);
        Ok((candle_core::CpuStorage::F32(y), candle_core::Shape::from((m, self.w.n))))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    fn halfs(len: usize, seed: u32) -> Vec<f32> {
        (0..len)
            .map(|i| {
                f16::from_f32(
                    ((i as u32).wrapping_mul(2654435761).wrapping_add(seed) >> 8) as f32
                        / (1u32 << 24) as f32
                        - 0.5,
                )
                .to_f32()
            })
            .collect()
    }

    #[test]
    fn products_match_the_f32_kernel_in_both_layouts() {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap();
        pool.install(|| {
            for (m, k, n) in [(1, 70, 37), (16, 300, 16), (5, 9, 3), (64, 33, 50)] {
                let a = halfs(m * k, 1);
                let w = halfs(k * n, 2);
                let want = sgemm::matmul(
                    Mat::row_major(&a, m, k).unwrap(),
                    Mat::row_major(&w, k, n).unwrap(),
                )
                .unwrap();
                let kn = HalfColumns::from_kn(&w, k, n).expect("f16-exact");
                let got = kn.matmul(Mat::row_major(&a, m, k).unwrap()).unwrap();
                let wt: Vec<f32> = (0..n * k).map(|i| w[(i % k) * n + i / k]).collect(); // [n, k]
                let nk = HalfColumns::from_nk(&wt, n, k).expect("f16-exact");
                let got_t = nk.matmul(Mat::row_major(&a, m, k).unwrap()).unwrap();
                for (x, y) in got.iter().chain(&got_t).zip(want.iter().chain(&want)) {
                    assert!((x - y).abs() <= 1e-5 * (1.0 + y.abs()), "{m}×{k}×{n}: {x} vs {y}");
                }
            }
        });
    }

    #[test]
    fn kernels_that_are_not_exact_f16_are_refused() {
        assert!(HalfColumns::from_kn(&[0.5, 0.25, 1.0 + 1e-6, 2.0], 2, 2).is_none());
        assert!(HalfColumns::from_kn(&[0.5; 3], 2, 2).is_none());
        let h = HalfColumns::from_kn(&[0.5; 4], 2, 2).unwrap();
        assert!(h.matmul(Mat::row_major(&[1.0; 3], 1, 3).unwrap()).is_err());
    }
}
