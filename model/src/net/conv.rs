//! The encoder's convolution: NHWC, TF `SAME` padding, as im2col + GEMM.
//!
//! candle's CPU `conv2d` runs this encoder ≈4× slower than PyTorch, and its backward goes
//! through a direct `conv_transpose2d` loop with no GEMM (torch_ref/README.md). Here the conv
//! is `im2col` (hand-written: candle has no NHWC im2col with TF's asymmetric padding) followed
//! by a GEMM (the `gemm` crate that candle's matmul uses, called directly: [`super::sgemm`]).
//!
//! Trained layers run as one custom op ([`ConvOp`]) with a hand-written backward:
//! dY' = dY ⊙ relu′, db = Σ dY', dW = colᵀ·dY', and dX = col2im(dY'·Wᵀ) — or, for the
//! stride-1 layers, dX = im2col(dY')·W̃ with the flipped kernel W̃ — all GEMMs but the
//! scatter-add. Left to candle's autograd, the same graph kept the im2col matrix (up to 600 MB
//! per layer at batch 32) alive from the forward to the backward and, for each col-sized node,
//! allocated a zero gradient and added into it: a third of the backward's time
//! (BENCHMARKS.md, "The conv backward as one op"). Constant weights (inference) run the same
//! forward with no backward recorded.

use std::sync::{Arc, OnceLock};

use candle_core::{
    CpuStorage, CustomOp1, CustomOp2, CustomOp3, DType, Layout, Module, Result, Shape, Tensor,
};
use candle_nn::{Init, VarBuilder};

pub use super::conv_geom::{ConvGeom, same_padding};
use super::conv_geom::{bias_act, bias_act_rows, contiguous_f32, gemm_err, rows_per_task};
use super::half_weights::HalfColumns;
use super::sgemm::{self, GemmError, Mat};
use super::winograd::WinogradWeights;

/// Fills `col` rows `first..first + col.len() / cols` from the NHWC input.
fn im2col_rows(g: &ConvGeom, input: &[f32], col: &mut [f32], first: usize) {
    let (c, cols) = (g.channels, g.cols());
    for (r, row) in col.chunks_exact_mut(cols).enumerate() {
        let idx = first + r;
        let b = idx / (g.out_h * g.out_w);
        let oy = (idx / g.out_w) % g.out_h;
        let ox = idx % g.out_w;
        let image = &input[b * g.height * g.width * c..(b + 1) * g.height * g.width * c];
        for ky in 0..g.kernel {
            for kx in 0..g.kernel {
                let dst = &mut row[(ky * g.kernel + kx) * c..(ky * g.kernel + kx + 1) * c];
                match g.source(oy, ox, ky, kx) {
                    Some((y, x)) => dst
                        .copy_from_slice(&image[(y * g.width + x) * c..(y * g.width + x + 1) * c]),
                    None => dst.fill(0.0),
                }
            }
        }
    }
}

/// NHWC `[B, H, W, C]` → `[B·Ho·Wo, k·k·C]`.
pub fn im2col(g: &ConvGeom, input: &[f32]) -> Vec<f32> {
    use rayon::prelude::*;
    let cols = g.cols();
    // Every element is written below, so the zero fill is only the allocation's (calloc).
    let mut col = vec![0f32; g.rows() * cols];
    let per = rows_per_task(cols);
    col.par_chunks_mut(per * cols)
        .enumerate()
        .for_each(|(i, chunk)| im2col_rows(g, input, chunk, i * per));
    col
}

/// Below this many im2col values (1 MiB) a conv builds the whole matrix and runs one GEMM
/// over both threads; above it, the im2col matrix is built a cache-sized block of rows at a
/// time, each block multiplied while it is still in L2, and never exists whole (conv02 at
/// batch 32 would be a 604 MB matrix written once and read once: BENCHMARKS.md, "AVX-512 GEMM").
const CHUNK_ABOVE_VALUES: usize = 1 << 18;
/// The fewest rows a block may have, so that each GEMM still amortises packing `W`.
const MIN_CHUNK_ROWS: usize = 128;

/// Rows per cache-resident block of an im2col matrix with `cols` columns, or `None` when the
/// whole matrix is small enough to build at once.
fn chunk_rows(rows: usize, cols: usize) -> Option<usize> {
    let threads = rayon::current_num_threads().max(1);
    if rows * cols < CHUNK_ABOVE_VALUES || rows < 2 * threads * MIN_CHUNK_ROWS {
        return None;
    }
    // At least two blocks per thread, and a multiple of the threads, so none idles at the end.
    let per = rows_per_task(cols).max(MIN_CHUNK_ROWS);
    let blocks = rows.div_ceil(per).max(2 * threads).next_multiple_of(threads);
    Some(rows.div_ceil(blocks))
}

/// `im2col(x)·W` as a row-major `[M, N]`, `W` row-major `[k·k·C, N]`.
/// `epilogue` runs on blocks of whole output rows (bias + ReLU), each while it is in cache.
pub fn conv_gemm(
    g: &ConvGeom,
    x: &[f32],
    w: &[f32],
    n: usize,
    epilogue: &(dyn Fn(&mut [f32]) + Sync),
) -> std::result::Result<Vec<f32>, GemmError> {
    conv_gemm_in(g, x, w, n, chunk_rows(g.rows(), g.cols()), epilogue)
}

/// [`conv_gemm`] with the block size given (`None`: the whole matrix at once).
fn conv_gemm_in(
    g: &ConvGeom,
    x: &[f32],
    w: &[f32],
    n: usize,
    per: Option<usize>,
    epilogue: &(dyn Fn(&mut [f32]) + Sync),
) -> std::result::Result<Vec<f32>, GemmError> {
    use rayon::prelude::*;
    let (m, k) = (g.rows(), g.cols());
    let w = Mat::row_major(w, k, n)?;
    let Some(per) = per else {
        let col = im2col(g, x);
        let mut y = sgemm::matmul(Mat::row_major(&col, m, k)?, w)?;
        y.par_chunks_mut(rows_per_task(n) * n).for_each(epilogue);
        return Ok(y);
    };
    let mut y = vec![0f32; m * n];
    y.par_chunks_mut(per * n).enumerate().try_for_each_init(
        || vec![0f32; per * k],
        |buf, (i, out)| {
            let rows = out.len() / n;
            let col = &mut buf[..rows * k];
            im2col_rows(g, x, col, i * per);
            sgemm::matmul_into_serial(out, Mat::row_major(col, rows, k)?, w, false)?;
            epilogue(out);
            Ok(())
        },
    )?;
    Ok(y)
}

/// dW = im2col(x)ᵀ·dY as a row-major `[k·k·C, N]`; in blocks when the im2col matrix is big
/// and the `[k·k·C, N]` partial sums each thread keeps stay small (≤ 1 MiB).
pub fn conv_weight_grad(
    g: &ConvGeom,
    x: &[f32],
    dy: &[f32],
    n: usize,
) -> std::result::Result<Vec<f32>, GemmError> {
    conv_weight_grad_in(
        g,
        x,
        dy,
        n,
        chunk_rows(g.rows(), g.cols()).filter(|_| g.cols() * n <= 1 << 18),
    )
}

/// [`conv_weight_grad`] with the block size given (`None`: the whole matrix at once).
fn conv_weight_grad_in(
    g: &ConvGeom,
    x: &[f32],
    dy: &[f32],
    n: usize,
    per: Option<usize>,
) -> std::result::Result<Vec<f32>, GemmError> {
    use rayon::prelude::*;
    let (m, k) = (g.rows(), g.cols());
    let Some(per) = per else {
        let col = im2col(g, x);
        return sgemm::matmul(Mat::row_major(&col, m, k)?.t(), Mat::row_major(dy, m, n)?);
    };
    let (dw, _) = dy
        .par_chunks(per * n)
        .enumerate()
        .try_fold(
            || (vec![0f32; k * n], vec![0f32; per * k]),
            |(mut acc, mut buf), (i, dy)| {
                let rows = dy.len() / n;
                let col = &mut buf[..rows * k];
                im2col_rows(g, x, col, i * per);
                sgemm::matmul_into_serial(
                    &mut acc,
                    Mat::row_major(col, rows, k)?.t(),
                    Mat::row_major(dy, rows, n)?,
                    true,
                )?;
                Ok((acc, buf))
            },
        )
        .try_reduce(
            || (vec![0f32; k * n], Vec::new()),
            |(mut a, _), (b, _)| {
                a.iter_mut().zip(&b).for_each(|(a, b)| *a += b);
                Ok((a, Vec::new()))
            },
        )?;
    Ok(dw)
}

/// dX = col2im(dY·Wᵀ) as NHWC `[B, H, W, C]`; image by image when the per-image GEMM is
/// tall enough, so that each image's dcol block is scattered while it is in cache.
pub fn conv_input_grad(
    g: &ConvGeom,
    dy: &[f32],
    w: &[f32],
    n: usize,
) -> std::result::Result<Vec<f32>, GemmError> {
    let by_image = g.rows() * g.cols() >= CHUNK_ABOVE_VALUES && g.out_h * g.out_w >= MIN_CHUNK_ROWS;
    conv_input_grad_in(g, dy, w, n, by_image)
}

/// [`conv_input_grad`], image by image or not as told.
fn conv_input_grad_in(
    g: &ConvGeom,
    dy: &[f32],
    w: &[f32],
    n: usize,
    by_image: bool,
) -> std::result::Result<Vec<f32>, GemmError> {
    use rayon::prelude::*;
    let (m, k) = (g.rows(), g.cols());
    let wt = Mat::row_major(w, k, n)?.t();
    let per_image = g.out_h * g.out_w;
    if !by_image {
        let dcol = sgemm::matmul(Mat::row_major(dy, m, n)?, wt)?;
        return Ok(col2im(g, &dcol));
    }
    let image_len = g.height * g.width * g.channels;
    let mut dx = vec![0f32; g.batch * image_len];
    let one = ConvGeom { batch: 1, ..*g };
    dx.par_chunks_mut(image_len).zip(dy.par_chunks(per_image * n)).try_for_each_init(
        || vec![0f32; per_image * k],
        |dcol, (image, dy)| {
            sgemm::matmul_into_serial(dcol, Mat::row_major(dy, per_image, n)?, wt, false)?;
            col2im_into(&one, dcol, image);
            Ok(())
        },
    )?;
    Ok(dx)
}

/// The adjoint of [`im2col`]: scatter-adds `[B·Ho·Wo, k·k·C]` back onto NHWC `[B, H, W, C]`.
pub fn col2im(g: &ConvGeom, col: &[f32]) -> Vec<f32> {
    use rayon::prelude::*;
    let image_len = g.height * g.width * g.channels;
    let mut out = vec![0f32; g.batch * image_len];
    let rows = g.out_h * g.out_w * g.cols();
    let one = ConvGeom { batch: 1, ..*g };
    // One task per image: images never overlap, rows of one image do.
    out.par_chunks_mut(image_len)
        .zip(col.par_chunks(rows.max(1)))
        .for_each(|(image, col)| col2im_into(&one, col, image));
    out
}

/// [`col2im`] of one image's rows, added into `image` (`[H, W, C]`).
fn col2im_into(g: &ConvGeom, col: &[f32], image: &mut [f32]) {
    let c = g.channels;
    for (r, row) in col.chunks_exact(g.cols()).enumerate() {
        let (oy, ox) = (r / g.out_w, r % g.out_w);
        for ky in 0..g.kernel {
            for kx in 0..g.kernel {
                if let Some((y, x)) = g.source(oy, ox, ky, kx) {
                    let src = &row[(ky * g.kernel + kx) * c..(ky * g.kernel + kx + 1) * c];
                    let dst = &mut image[(y * g.width + x) * c..(y * g.width + x + 1) * c];
                    dst.iter_mut().zip(src).for_each(|(d, s)| *d += s);
                }
            }
        }
    }
}

/// `im2col` as a candle op whose backward is `col2im`.
struct Im2Col(ConvGeom);

impl CustomOp1 for Im2Col {
    fn name(&self) -> &'static str {
        "im2col-nhwc-same"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let input = contiguous_f32(storage, layout, self.name())?;
        let g = &self.0;
        if input.len() != g.batch * g.height * g.width * g.channels {
            return Err(candle_core::Error::Msg(format!(
                "im2col: input shape {:?} does not match {g:?}",
                layout.dims()
            )));
        }
        Ok((CpuStorage::F32(im2col(g, input)), Shape::from((g.rows(), g.cols()))))
    }

    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(grad_res.contiguous()?.apply_op1_no_bwd(&Col2Im(self.0))?))
    }
}

/// `col2im` as a candle op (only used as the backward of [`Im2Col`]).
struct Col2Im(ConvGeom);

impl CustomOp1 for Col2Im {
    fn name(&self) -> &'static str {
        "col2im-nhwc-same"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let col = contiguous_f32(storage, layout, self.name())?;
        let g = &self.0;
        if col.len() != g.rows() * g.cols() {
            return Err(candle_core::Error::Msg(format!(
                "col2im: shape {:?} does not match {g:?}",
                layout.dims()
            )));
        }
        Ok((CpuStorage::F32(col2im(g, col)), Shape::from((g.batch, g.height, g.width, g.channels))))
    }
}

/// `y = act(x + bias)` over the rows of a contiguous `[M, N]`, in one pass (candle's
/// broadcast add and ReLU are two generic passes that cost more than the GEMM on wide maps).
struct BiasAct {
    relu: bool,
}

impl CustomOp2 for BiasAct {
    fn name(&self) -> &'static str {
        if self.relu { "bias-relu" } else { "bias" }
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(s1, l1, self.name())?;
        let bias = contiguous_f32(s2, l2, self.name())?;
        let n = bias.len();
        if n == 0 || x.len() % n != 0 {
            return Err(candle_core::Error::Msg(format!(
                "{}: {:?} vs bias {n}",
                self.name(),
                l1.dims()
            )));
        }
        let mut y = x.to_vec();
        bias_act(&mut y, bias, self.relu);
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(
        &self,
        _x: &Tensor,
        _bias: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let dx = if self.relu {
            grad.contiguous()?.apply_op2_no_bwd(&res.contiguous()?, &ReluMask)?
        } else {
            grad.clone()
        };
        // candle's sum over a leading dim does a divmod per element; this is one pass.
        let db = dx.contiguous()?.apply_op1_no_bwd(&ColumnSum)?;
        Ok((Some(dx), Some(db)))
    }
}

/// Column sums of a contiguous `[M, N]`: the bias gradient.
pub(crate) struct ColumnSum;

impl CustomOp1 for ColumnSum {
    fn name(&self) -> &'static str {
        "column-sum"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        use rayon::prelude::*;
        let x = contiguous_f32(storage, layout, self.name())?;
        let n = *layout.dims().last().unwrap_or(&1);
        if n == 0 {
            return Ok((CpuStorage::F32(Vec::new()), Shape::from(0)));
        }
        let rows = rows_per_task(n);
        let sums = x
            .par_chunks(rows * n)
            .map(|chunk| {
                let mut acc = vec![0f32; n];
                for row in chunk.chunks_exact(n) {
                    acc.iter_mut().zip(row).for_each(|(a, v)| *a += v);
                }
                acc
            })
            .reduce(
                || vec![0f32; n],
                |mut a, b| {
                    a.iter_mut().zip(&b).for_each(|(x, y)| *x += y);
                    a
                },
            );
        Ok((CpuStorage::F32(sums), Shape::from(n)))
    }
}

/// `grad ⊙ (y > 0)`: the ReLU backward from the forward's output.
pub(crate) struct ReluMask;

impl CustomOp2 for ReluMask {
    fn name(&self) -> &'static str {
        "relu-mask"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        use rayon::prelude::*;
        let g = contiguous_f32(s1, l1, self.name())?;
        let y = contiguous_f32(s2, l2, self.name())?;
        let mut out = g.to_vec();
        out.par_chunks_mut(1 << 16).zip(y.par_chunks(1 << 16)).for_each(|(o, y)| {
            o.iter_mut().zip(y).for_each(|(o, y)| {
                if *y <= 0.0 {
                    *o = 0.0;
                }
            })
        });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

/// `y = act(im2col(x)·W + b)` for a trained layer, with the backward in the module docs.
/// The im2col matrix is rebuilt in the backward rather than kept: one more pass over the input
/// costs less than holding the largest tensor of the step between forward and backward.
struct ConvOp {
    g: ConvGeom,
    relu: bool,
}

impl CustomOp3 for ConvOp {
    fn name(&self) -> &'static str {
        if self.relu { "conv2d-same-nhwc-relu" } else { "conv2d-same-nhwc" }
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
        bs: &CpuStorage,
        bl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let g = &self.g;
        let x = contiguous_f32(xs, xl, self.name())?;
        let bias = contiguous_f32(bs, bl, self.name())?;
        let (k, n) = (g.cols(), bias.len());
        if x.len() != g.batch * g.height * g.width * g.channels
            || wl.shape().elem_count() != k * n
            || !wl.is_contiguous()
        {
            return Err(candle_core::Error::Msg(format!(
                "{}: input {:?} / weight {:?} / bias {n} do not match {g:?}",
                self.name(),
                xl.dims(),
                wl.dims()
            )));
        }
        let w = contiguous_f32(ws, wl, self.name())?; // [k, k, C_in, C_out] read as [k·k·C_in, C_out]
        let relu = self.relu;
        let y = conv_gemm(g, x, w, n, &|rows| bias_act_rows(rows, bias, relu)).map_err(gemm_err)?;
        Ok((CpuStorage::F32(y), Shape::from((g.batch, g.out_h, g.out_w, n))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let g = self.g;
        let n = res.dim(3)?;
        let grad = grad.contiguous()?;
        let dy =
            if self.relu { grad.apply_op2_no_bwd(&res.contiguous()?, &ReluMask)? } else { grad };
        let dy = dy.reshape((g.rows(), n))?; // [M, C_out]
        let db = dy.apply_op1_no_bwd(&ColumnSum)?;
        let dw =
            x.detach().contiguous()?.apply_op2_no_bwd(&dy, &WeightGrad(g))?.reshape(w.shape())?;
        // The input image of the first layer needs no gradient: skip its GEMM and scatter.
        let dx = if x.track_op() {
            Some(dy.apply_op2_no_bwd(&w.detach().contiguous()?, &InputGrad(g))?)
        } else {
            None
        };
        Ok((dx, Some(dw), Some(db)))
    }
}

/// A constant-weight layer's kernel in one of its inference forms.
enum InferenceKernel<'a> {
    Winograd(&'a WinogradWeights),
    Half(&'a HalfColumns),
}

/// The inference forward for constant weights: `(x [B, H, W, C_in], bias [C_out])`.
struct InferenceConvOp<'a> {
    g: ConvGeom,
    kernel: InferenceKernel<'a>,
    relu: bool,
}

impl CustomOp2 for InferenceConvOp<'_> {
    fn name(&self) -> &'static str {
        match self.kernel {
            InferenceKernel::Winograd(_) => "conv3x3-winograd",
            InferenceKernel::Half(_) => "conv2d-same-nhwc-f16-kernel",
        }
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        bs: &CpuStorage,
        bl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let g = &self.g;
        let x = contiguous_f32(xs, xl, self.name())?;
        let bias = contiguous_f32(bs, bl, self.name())?;
        let y = match self.kernel {
            InferenceKernel::Winograd(w) => super::winograd::conv3x3(g, x, w, bias, self.relu)
                .map_err(|e| candle_core::Error::Msg(e.to_string()))?,
            InferenceKernel::Half(w) => {
                if x.len() != g.batch * g.height * g.width * g.channels {
                    return Err(candle_core::Error::Msg(format!(
                        "{}: input {:?} does not match {g:?}",
                        self.name(),
                        xl.dims()
                    )));
                }
                let col = im2col(g, x);
                let mut y = w
                    .matmul(Mat::row_major(&col, g.rows(), g.cols()).map_err(gemm_err)?)
                    .map_err(gemm_err)?;
                bias_act(&mut y, bias, self.relu);
                y
            }
        };
        Ok((CpuStorage::F32(y), Shape::from((g.batch, g.out_h, g.out_w, bias.len()))))
    }
}

/// dW = im2col(x)ᵀ·dY' for [`ConvOp`]: `(x [B, H, W, C_in], dY' [M, C_out])` → `[k·k·C_in, C_out]`.
/// The transpose is read in place (a strided view), never copied.
struct WeightGrad(ConvGeom);

impl CustomOp2 for WeightGrad {
    fn name(&self) -> &'static str {
        "conv2d-same-nhwc-weight-grad"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ds: &CpuStorage,
        dl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let g = &self.0;
        let x = contiguous_f32(xs, xl, self.name())?;
        let dy = contiguous_f32(ds, dl, self.name())?;
        let (m, k) = (g.rows(), g.cols());
        let n = dy.len() / m.max(1);
        if x.len() != g.batch * g.height * g.width * g.channels || dy.len() != m * n {
            return Err(candle_core::Error::Msg(format!(
                "{}: input {:?} / grad {:?} do not match {g:?}",
                self.name(),
                xl.dims(),
                dl.dims()
            )));
        }
        let dw = conv_weight_grad(g, x, dy, n).map_err(gemm_err)?;
        Ok((CpuStorage::F32(dw), Shape::from((k, n))))
    }
}

/// dX for [`ConvOp`]: `(dY' [M, C_out], W [k, k, C_in, C_out])` → `[B, H, W, C_in]`.
struct InputGrad(ConvGeom);

impl CustomOp2 for InputGrad {
    fn name(&self) -> &'static str {
        "conv2d-same-nhwc-input-grad"
    }

    fn cpu_fwd(
        &self,
        ds: &CpuStorage,
        dl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let g = &self.0;
        let dy = contiguous_f32(ds, dl, self.name())?;
        let w = contiguous_f32(ws, wl, self.name())?;
        let (m, k, c_in) = (g.rows(), g.cols(), g.channels);
        let n = dy.len() / m.max(1);
        if dy.len() != m * n || w.len() != k * n {
            return Err(candle_core::Error::Msg(format!(
                "{}: grad {:?} / weight {:?} do not match {g:?}",
                self.name(),
                dl.dims(),
                wl.dims()
            )));
        }
        let shape = Shape::from((g.batch, g.height, g.width, c_in));
        if g.stride == 1 && g.kernel % 2 == 1 && n <= 64 && c_in >= 16 {
            // A stride-1 SAME conv with an odd kernel has symmetric padding, so its input
            // gradient is the same conv of dY' with the kernel flipped and its channels swapped:
            // im2col(dY')·W̃ is a GEMM shaped like the forward's (inner dimension k²·C_out),
            // where dY'·Wᵀ has an inner dimension of only C_out and needs the col2im scatter
            // after it. That pays off on the wide, thin layers (C_out ≤ 64: conv02's backward
            // 702 → 630 ms at batch 16 on 1 thread); with more channels the plain GEMM is
            // already efficient, and with few input channels W̃ is too narrow a GEMM.
            let gt = ConvGeom::same(g.batch, g.height, g.width, n, g.kernel, 1);
            let wf = flipped_kernel(w, g.kernel, c_in, n); // [k·k·C_out, C_in]
            Ok((CpuStorage::F32(conv_gemm(&gt, dy, &wf, c_in, &|_| ()).map_err(gemm_err)?), shape))
        } else {
            Ok((CpuStorage::F32(conv_input_grad(g, dy, w, n).map_err(gemm_err)?), shape))
        }
    }
}

/// `W̃[(ky·k + kx)·C_out + co, ci] = W[k-1-ky, k-1-kx, ci, co]`: the kernel of the transposed
/// (input-gradient) convolution, as a `[k·k·C_out, C_in]` matrix.
fn flipped_kernel(src: &[f32], k: usize, c_in: usize, c_out: usize) -> Vec<f32> {
    let mut dst = vec![0f32; src.len()];
    for ky in 0..k {
        for kx in 0..k {
            let tap = ((k - 1 - ky) * k + (k - 1 - kx)) * c_in * c_out;
            let out = (ky * k + kx) * c_out * c_in;
            for ci in 0..c_in {
                for co in 0..c_out {
                    dst[out + co * c_in + ci] = src[tap + ci * c_out + co];
                }
            }
        }
    }
    dst
}

/// Conv 2-D, NHWC, TF `SAME` padding, bias, optional ReLU.
///
/// Weight `[k, k, C_in, C_out]` (TF's HWIO, so TF checkpoints convert by name only), bias `[C_out]`.
#[derive(Debug, Clone)]
pub struct Conv2dSame {
    weight: Tensor,
    bias: Tensor,
    kernel: usize,
    stride: usize,
    relu: bool,
    /// The Winograd-transformed kernel, built on the first inference call of a layer it
    /// suits (constant weights, 3×3, stride 1, wide input); shared by clones.
    winograd: Arc<OnceLock<std::result::Result<WinogradWeights, String>>>,
    /// The kernel as f16 for the batch-1 layers that are bound by reading it, if its values
    /// are all exact f16 (the shipped checkpoint); built on first use, shared by clones.
    half: Arc<OnceLock<Option<HalfColumns>>>,
}

/// The most output rows (over the batch) for which a constant-weight layer whose kernel is
/// exactly f16 reads it as f16: batch 1's 8×8 and 4×4 maps. Above it the layer is bound by
/// arithmetic, and f16 would only add the widening (BENCHMARKS.md, "f16 kernels").
pub const HALF_MAX_ROWS: usize = 64;

/// The narrowest input for which a 3×3 stride-1 layer runs Winograd at inference: below it
/// the transformed GEMMs (K = C) are too thin to beat im2col's K = 9·C (BENCHMARKS.md).
pub const WINOGRAD_MIN_CHANNELS: usize = 32;
/// The fewest 2×2 output tiles (over the batch) for Winograd: with fewer, the layer is bound
/// by reading its kernel, and the transformed one is 16/9 as large (the 8×8 maps at batch 1).
pub const WINOGRAD_MIN_TILES: usize = 64;

impl Conv2dSame {
    pub fn new(
        c_in: usize,
        c_out: usize,
        kernel: usize,
        stride: usize,
        relu: bool,
        vb: VarBuilder,
    ) -> Result<Self> {
        Self::with_init_scale(c_in, c_out, kernel, stride, relu, 1.0, vb)
    }

    /// As [`Conv2dSame::new`] with the initial weights scaled by `scale` (only matters for
    /// fresh variables, not loaded ones).
    pub fn with_init_scale(
        c_in: usize,
        c_out: usize,
        kernel: usize,
        stride: usize,
        relu: bool,
        scale: f64,
        vb: VarBuilder,
    ) -> Result<Self> {
        // He-uniform over the fan-in, suited to the ReLUs that follow.
        let fan_in = (kernel * kernel * c_in) as f64;
        let bound = scale * (6.0 / fan_in).sqrt();
        let weight = vb.get_with_hints(
            (kernel, kernel, c_in, c_out),
            "weight",
            Init::Uniform { lo: -bound, up: bound },
        )?;
        let bias = vb.get_with_hints(c_out, "bias", Init::Const(0.0))?;
        Ok(Self {
            weight,
            bias,
            kernel,
            stride,
            relu,
            winograd: Arc::default(),
            half: Arc::default(),
        })
    }

    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// The forward without the fused trained op, whatever the weights are: the autograd
    /// reference for tests and benchmarks.
    pub fn forward_reference(&self, xs: &Tensor) -> Result<Tensor> {
        let (b, h, w, c) = xs.dims4()?;
        let (k, _, _, _) = self.weight.dims4()?;
        self.forward_unfused(xs, ConvGeom::same(b, h, w, c, self.kernel.max(k), self.stride))
    }
}

impl Module for Conv2dSame {
    /// `[B, H, W, C_in]` → `[B, ceil(H/s), ceil(W/s), C_out]`.
    fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        let (b, h, w, c) = xs.dims4()?;
        let (k, _, c_in, _) = self.weight.dims4()?;
        if c != c_in {
            return Err(candle_core::Error::Msg(format!(
                "conv: input has {c} channels, weight expects {c_in}"
            )));
        }
        let g = ConvGeom::same(b, h, w, c, self.kernel.max(k), self.stride);
        let op = ConvOp { g, relu: self.relu };
        if self.weight.is_variable() {
            xs.contiguous()?.apply_op3(&self.weight, &self.bias, op)
        } else if let Some(kernel) = self.inference_kernel(&g, xs)? {
            xs.contiguous()?.apply_op2_no_bwd(
                &self.bias.contiguous()?,
                &InferenceConvOp { g, kernel, relu: self.relu },
            )
        } else {
            // Constant weights (inference): the same forward, no backward to record.
            xs.contiguous()?.apply_op3_no_bwd(
                &self.weight.contiguous()?,
                &self.bias.contiguous()?,
                &op,
            )
        }
    }
}

impl Conv2dSame {
    /// The im2col forward with no backward recorded, whatever the layer (the Winograd
    /// layers' reference in tests and benchmarks).
    pub fn forward_im2col(&self, xs: &Tensor) -> Result<Tensor> {
        let (b, h, w, c) = xs.dims4()?;
        let (k, _, _, _) = self.weight.dims4()?;
        let op = ConvOp {
            g: ConvGeom::same(b, h, w, c, self.kernel.max(k), self.stride),
            relu: self.relu,
        };
        xs.contiguous()?.apply_op3_no_bwd(
            &self.weight.detach().contiguous()?,
            &self.bias.detach().contiguous()?,
            &op,
        )
    }

    /// The kernel in the inference form that suits geometry `g` (Winograd, or f16 for the
    /// batch-1 layers bound by reading it: [`HALF_MAX_ROWS`]), each built on first use; `None`:
    /// plain im2col.
    fn inference_kernel(&self, g: &ConvGeom, xs: &Tensor) -> Result<Option<InferenceKernel<'_>>> {
        if xs.dtype() != DType::F32 || self.weight.dtype() != DType::F32 {
            return Ok(None);
        }
        if self.winograd_suits(g) {
            if self.winograd.get().is_none() {
                let (_, _, c_in, c_out) = self.weight.dims4()?;
                let built =
                    WinogradWeights::new(&self.weight.flatten_all()?.to_vec1()?, c_in, c_out)
                        .map_err(|e| e.to_string());
                let _ = self.winograd.set(built);
            }
            return match self.winograd.get() {
                Some(Ok(w)) => Ok(Some(InferenceKernel::Winograd(w))),
                Some(Err(e)) => Err(candle_core::Error::Msg(e.clone())),
                None => Ok(None),
            };
        }
        if g.rows() > HALF_MAX_ROWS {
            return Ok(None);
        }
        if self.half.get().is_none() {
            let w: Vec<f32> = self.weight.flatten_all()?.to_vec1()?;
            let _ = self.half.set(HalfColumns::from_kn(&w, g.cols(), self.bias.dim(0)?));
        }
        Ok(self.half.get().and_then(Option::as_ref).map(InferenceKernel::Half))
    }

    /// Whether inference with constant weights takes the Winograd path for input geometry `g`.
    pub fn winograd_suits(&self, g: &ConvGeom) -> bool {
        g.kernel == 3
            && g.stride == 1
            && g.channels >= WINOGRAD_MIN_CHANNELS
            && g.batch * g.out_h.div_ceil(2) * g.out_w.div_ceil(2) >= WINOGRAD_MIN_TILES
    }

    /// The plain tensor path under candle's autograd: im2col, candle's matmul, bias + ReLU —
    /// the reference the fused op is tested against.
    fn forward_unfused(&self, xs: &Tensor, g: ConvGeom) -> Result<Tensor> {
        let (k, _, c_in, c_out) = self.weight.dims4()?;
        let b = g.batch;
        let col = xs.contiguous()?.apply_op1(Im2Col(g))?; // [B·Ho·Wo, k·k·C]
        let w2 = self.weight.reshape((k * k * c_in, c_out))?;
        // Only for constant weights (inference): the transposed copy is made once and cached;
        // a trained variable changes every step and the copy would cost more than it saves.
        let ys = col.matmul(&w2)?; // [B·Ho·Wo, C_out]
        let ys = ys.apply_op2(&self.bias, BiasAct { relu: self.relu })?;
        ys.reshape((b, g.out_h, g.out_w, c_out))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    fn values(len: usize, seed: u32) -> Vec<f32> {
        (0..len)
            .map(|i| {
                ((i as u32).wrapping_mul(2654435761).wrapping_add(seed) >> 8) as f32
                    / (1u32 << 24) as f32
                    - 0.5
            })
            .collect()
    }

    fn assert_close(a: &[f32], b: &[f32], what: &str) {
        assert_eq!(a.len(), b.len(), "{what}");
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!((x - y).abs() <= 1e-4 * (1.0 + y.abs()), "{what} [{i}]: {x} vs {y}");
        }
    }

    /// The cache-blocked products (row blocks with a ragged last block, per-thread partial
    /// sums of dW, dX image by image) give what the whole-matrix products give, on a 3-thread
    /// pool; the whole-matrix path is itself checked against candle's conv2d and autograd in
    /// tests/conv.rs. The block sizes here are forced small so the test stays small.
    #[test]
    fn blocked_products_match_the_whole_matrix() {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap();
        pool.install(|| {
            for (b, h, w, c, k, s, n) in [
                (2, 9, 7, 5, 3, 1, 6),
                (3, 8, 8, 4, 3, 2, 5),
                (1, 5, 11, 3, 1, 1, 4),
                (2, 6, 6, 2, 5, 1, 3),
            ] {
                let g = ConvGeom::same(b, h, w, c, k, s);
                let x = values(b * h * w * c, 1);
                let wt = values(g.cols() * n, 2);
                let dy = values(g.rows() * n, 3);
                let bias = values(n, 4);
                let epi = |rows: &mut [f32]| bias_act_rows(rows, &bias, true);
                let whole = conv_gemm_in(&g, &x, &wt, n, None, &epi).unwrap();
                let dw_whole = conv_weight_grad_in(&g, &x, &dy, n, None).unwrap();
                for per in [1, 7, 16] {
                    assert_close(
                        &conv_gemm_in(&g, &x, &wt, n, Some(per), &epi).unwrap(),
                        &whole,
                        "forward",
                    );
                    assert_close(
                        &conv_weight_grad_in(&g, &x, &dy, n, Some(per)).unwrap(),
                        &dw_whole,
                        "dW",
                    );
                }
                assert_close(
                    &conv_input_grad_in(&g, &dy, &wt, n, true).unwrap(),
                    &conv_input_grad_in(&g, &dy, &wt, n, false).unwrap(),
                    "dX",
                );
            }
        });
    }
}
