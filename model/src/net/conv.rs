//! The encoder's convolution: NHWC, TF `SAME` padding, as im2col + GEMM.
//!
//! candle's CPU `conv2d` runs this encoder ≈4× slower than PyTorch, and its backward goes
//! through a direct `conv_transpose2d` loop with no GEMM (torch_ref/README.md). Here the conv
//! is `im2col` (hand-written: candle has no NHWC im2col with TF's asymmetric padding) followed
//! by candle's GEMM.
//!
//! Trained layers run as one custom op ([`ConvOp`]) with a hand-written backward:
//! dY' = dY ⊙ relu′, db = Σ dY', dW = colᵀ·dY', and dX = col2im(dY'·Wᵀ) — or, for the
//! stride-1 layers, dX = im2col(dY')·W̃ with the flipped kernel W̃ — all GEMMs but the
//! scatter-add. Left to candle's autograd, the same graph kept the im2col matrix (up to 600 MB
//! per layer at batch 32) alive from the forward to the backward and, for each col-sized node,
//! allocated a zero gradient and added into it: a third of the backward's time
//! (BENCHMARKS.md, "The conv backward as one op"). Constant weights (inference) keep the
//! plain tensor path, which has no backward to pay for.

use candle_core::backend::BackendStorage as _;
use candle_core::{CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Module, Result, Shape, Tensor};
use candle_nn::{Init, VarBuilder};

/// TF `SAME` padding for one axis: (before, after) so that out = ceil(size / stride).
pub fn same_padding(size: usize, kernel: usize, stride: usize) -> (usize, usize) {
    let out = size.div_ceil(stride);
    let total = ((out - 1) * stride + kernel).saturating_sub(size);
    (total / 2, total - total / 2)
}

/// Geometry of one conv on an NHWC map.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvGeom {
    pub batch: usize,
    pub height: usize,
    pub width: usize,
    pub channels: usize,
    pub kernel: usize,
    pub stride: usize,
    pub pad_top: usize,
    pub pad_left: usize,
    pub out_h: usize,
    pub out_w: usize,
}

impl ConvGeom {
    pub fn same(batch: usize, height: usize, width: usize, channels: usize, kernel: usize, stride: usize) -> Self {
        let (pad_top, _) = same_padding(height, kernel, stride);
        let (pad_left, _) = same_padding(width, kernel, stride);
        Self {
            batch,
            height,
            width,
            channels,
            kernel,
            stride,
            pad_top,
            pad_left,
            out_h: height.div_ceil(stride),
            out_w: width.div_ceil(stride),
        }
    }

    /// Columns of the im2col matrix: kernel² × channels, in (ky, kx, c) order (HWIO rows).
    pub fn cols(&self) -> usize {
        self.kernel * self.kernel * self.channels
    }

    /// Rows of the im2col matrix: one per output pixel.
    pub fn rows(&self) -> usize {
        self.batch * self.out_h * self.out_w
    }

    /// Input pixel (y, x) read by output (oy, ox) at tap (ky, kx), if inside the image.
    #[inline]
    fn source(&self, oy: usize, ox: usize, ky: usize, kx: usize) -> Option<(usize, usize)> {
        let y = (oy * self.stride + ky).checked_sub(self.pad_top)?;
        let x = (ox * self.stride + kx).checked_sub(self.pad_left)?;
        (y < self.height && x < self.width).then_some((y, x))
    }
}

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
                    Some((y, x)) => dst.copy_from_slice(&image[(y * g.width + x) * c..(y * g.width + x + 1) * c]),
                    None => dst.fill(0.0),
                }
            }
        }
    }
}

/// Rows per parallel task: about 256 K values, so small layers stay on one thread.
fn rows_per_task(cols: usize) -> usize {
    ((1usize << 18) / cols.max(1)).max(1)
}

/// NHWC `[B, H, W, C]` → `[B·Ho·Wo, k·k·C]`.
pub fn im2col(g: &ConvGeom, input: &[f32]) -> Vec<f32> {
    use rayon::prelude::*;
    let cols = g.cols();
    // Every element is written below, so the zero fill is only the allocation's (calloc).
    let mut col = vec![0f32; g.rows() * cols];
    let per = rows_per_task(cols);
    col.par_chunks_mut(per * cols).enumerate().for_each(|(i, chunk)| im2col_rows(g, input, chunk, i * per));
    col
}

/// The adjoint of [`im2col`]: scatter-adds `[B·Ho·Wo, k·k·C]` back onto NHWC `[B, H, W, C]`.
pub fn col2im(g: &ConvGeom, col: &[f32]) -> Vec<f32> {
    use rayon::prelude::*;
    let c = g.channels;
    let image_len = g.height * g.width * c;
    let mut out = vec![0f32; g.batch * image_len];
    let rows_per_image = g.out_h * g.out_w;
    // One task per image: images never overlap, rows of one image do.
    out.par_chunks_mut(image_len).enumerate().for_each(|(b, image)| {
        let rows = &col[b * rows_per_image * g.cols()..(b + 1) * rows_per_image * g.cols()];
        for (r, row) in rows.chunks_exact(g.cols()).enumerate() {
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
    });
    out
}

/// The contiguous f32 data a CPU custom op was handed (candle passes the whole storage and a
/// layout); shared by the custom ops of this crate.
pub(crate) fn contiguous_f32<'a>(storage: &'a CpuStorage, layout: &Layout, op: &str) -> Result<&'a [f32]> {
    let CpuStorage::F32(data) = storage else {
        return Err(candle_core::Error::Msg(format!("{op}: only f32 is supported")));
    };
    let (start, end) = layout
        .contiguous_offsets()
        .ok_or_else(|| candle_core::Error::Msg(format!("{op}: input must be contiguous")))?;
    Ok(&data[start..end])
}

/// As [`contiguous_f32`], for the destination of an in-place op.
pub(crate) fn contiguous_f32_mut<'a>(storage: &'a mut CpuStorage, layout: &Layout, op: &str) -> Result<&'a mut [f32]> {
    let CpuStorage::F32(data) = storage else {
        return Err(candle_core::Error::Msg(format!("{op}: only f32 is supported")));
    };
    let (start, end) = layout
        .contiguous_offsets()
        .ok_or_else(|| candle_core::Error::Msg(format!("{op}: input must be contiguous")))?;
    Ok(&mut data[start..end])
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
            return Err(candle_core::Error::Msg(format!("im2col: input shape {:?} does not match {g:?}", layout.dims())));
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
            return Err(candle_core::Error::Msg(format!("col2im: shape {:?} does not match {g:?}", layout.dims())));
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

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(s1, l1, self.name())?;
        let bias = contiguous_f32(s2, l2, self.name())?;
        let n = bias.len();
        if n == 0 || x.len() % n != 0 {
            return Err(candle_core::Error::Msg(format!("{}: {:?} vs bias {n}", self.name(), l1.dims())));
        }
        let mut y = x.to_vec();
        bias_act(&mut y, bias, self.relu);
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(&self, _x: &Tensor, _bias: &Tensor, res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let dx = if self.relu { grad.contiguous()?.apply_op2_no_bwd(&res.contiguous()?, &ReluMask)? } else { grad.clone() };
        // candle's sum over a leading dim does a divmod per element; this is one pass.
        let db = dx.contiguous()?.apply_op1_no_bwd(&ColumnSum)?;
        Ok((Some(dx), Some(db)))
    }
}

/// Column sums of a contiguous `[M, N]`: the bias gradient.
struct ColumnSum;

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
            .reduce(|| vec![0f32; n], |mut a, b| {
                a.iter_mut().zip(&b).for_each(|(x, y)| *x += y);
                a
            });
        Ok((CpuStorage::F32(sums), Shape::from(n)))
    }
}

/// `grad ⊙ (y > 0)`: the ReLU backward from the forward's output.
struct ReluMask;

impl CustomOp2 for ReluMask {
    fn name(&self) -> &'static str {
        "relu-mask"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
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
        let (m, k, n) = (g.rows(), g.cols(), bias.len());
        if x.len() != g.batch * g.height * g.width * g.channels || wl.shape().elem_count() != k * n || !wl.is_contiguous() {
            return Err(candle_core::Error::Msg(format!(
                "{}: input {:?} / weight {:?} / bias {n} do not match {g:?}",
                self.name(),
                xl.dims(),
                wl.dims()
            )));
        }
        let col = CpuStorage::F32(im2col(g, x));
        // The weight `[k, k, C_in, C_out]` read in place as the `[k·k·C_in, C_out]` matrix.
        let w_mat = Layout::contiguous_with_offset((k, n), wl.start_offset());
        let y = col.matmul(ws, (1, m, n, k), &Layout::contiguous((m, k)), &w_mat)?;
        drop(col);
        let CpuStorage::F32(mut y) = y else {
            return Err(candle_core::Error::Msg(format!("{}: GEMM returned a non-f32 result", self.name())));
        };
        bias_act(&mut y, bias, self.relu);
        Ok((CpuStorage::F32(y), Shape::from((g.batch, g.out_h, g.out_w, n))))
    }

    fn bwd(&self, x: &Tensor, w: &Tensor, _b: &Tensor, res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let g = self.g;
        let n = res.dim(3)?;
        let grad = grad.contiguous()?;
        let dy = if self.relu { grad.apply_op2_no_bwd(&res.contiguous()?, &ReluMask)? } else { grad };
        let dy = dy.reshape((g.rows(), n))?; // [M, C_out]
        let db = dy.apply_op1_no_bwd(&ColumnSum)?;
        let w2 = w.detach().reshape((g.cols(), n))?; // [K, C_out]
        let dw = {
            let col = x.detach().contiguous()?.apply_op1_no_bwd(&Im2Col(g))?; // [M, K]
            col.t()?.matmul(&dy)?.reshape(w.shape())?
        };
        // The input image of the first layer needs no gradient: skip its GEMM and scatter.
        let dx = if !x.track_op() {
            None
        } else if g.stride == 1 && g.kernel % 2 == 1 && n <= 64 && g.channels >= 16 {
            // A stride-1 SAME conv with an odd kernel has symmetric padding, so its input
            // gradient is the same conv of dY' with the kernel flipped and its channels swapped:
            // im2col(dY')·W̃ is a GEMM shaped like the forward's (inner dimension k²·C_out),
            // where dY'·Wᵀ has an inner dimension of only C_out and needs the col2im scatter
            // after it. That pays off on the wide, thin layers (C_out ≤ 64: conv02's backward
            // 702 → 630 ms at batch 16 on 1 thread); with more channels the plain GEMM is
            // already efficient, and with few input channels W̃ is too narrow a GEMM.
            let (c_in, k) = (g.channels, g.kernel);
            let gt = ConvGeom::same(g.batch, g.height, g.width, n, k, 1);
            let col = dy.reshape((g.batch, g.height, g.width, n))?.apply_op1_no_bwd(&Im2Col(gt))?; // [M, k·k·C_out]
            let wf = flipped_kernel(&w.detach(), k, c_in, n)?; // [k·k·C_out, C_in]
            Some(col.matmul(&wf)?.reshape((g.batch, g.height, g.width, c_in))?)
        } else {
            let dcol = dy.matmul(&w2.t()?)?; // [M, K]
            Some(dcol.apply_op1_no_bwd(&Col2Im(g))?)
        };
        Ok((dx, Some(dw), Some(db)))
    }
}

/// `W̃[(ky·k + kx)·C_out + co, ci] = W[k-1-ky, k-1-kx, ci, co]`: the kernel of the transposed
/// (input-gradient) convolution, as a `[k·k·C_out, C_in]` matrix.
fn flipped_kernel(w: &Tensor, k: usize, c_in: usize, c_out: usize) -> Result<Tensor> {
    let src = w.flatten_all()?.to_vec1::<f32>()?;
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
    Tensor::from_vec(dst, (k * k * c_out, c_in), w.device())
}

/// `y = act(y + bias)` over the rows of a contiguous `[M, N]`, in place and in parallel.
fn bias_act(y: &mut [f32], bias: &[f32], relu: bool) {
    use rayon::prelude::*;
    let n = bias.len().max(1);
    y.par_chunks_mut(rows_per_task(n) * n).for_each(|chunk| {
        for row in chunk.chunks_exact_mut(n) {
            for (v, b) in row.iter_mut().zip(bias) {
                let s = *v + b;
                *v = if relu { s.max(0.0) } else { s };
            }
        }
    });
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
    /// `[C_out, k·k·C_in]` contiguous copy of a constant (non-variable) weight, for small maps.
    weight_t: std::sync::Arc<std::sync::OnceLock<Tensor>>,
}

/// Up to this many output pixels the product is computed as `(Wᵀ·colᵀ)ᵀ`: with few rows
/// candle's GEMM spends its time packing the wide weight matrix (40 vs 115 GFLOP/s at
/// 64 × 4608 × 512, BENCHMARKS.md).
const SMALL_ROWS: usize = 128;

impl Conv2dSame {
    pub fn new(c_in: usize, c_out: usize, kernel: usize, stride: usize, relu: bool, vb: VarBuilder) -> Result<Self> {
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
        let weight = vb.get_with_hints((kernel, kernel, c_in, c_out), "weight", Init::Uniform { lo: -bound, up: bound })?;
        let bias = vb.get_with_hints(c_out, "bias", Init::Const(0.0))?;
        Ok(Self { weight, bias, kernel, stride, relu, weight_t: Default::default() })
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
            return Err(candle_core::Error::Msg(format!("conv: input has {c} channels, weight expects {c_in}")));
        }
        let g = ConvGeom::same(b, h, w, c, self.kernel.max(k), self.stride);
        if self.weight.is_variable() {
            return xs.contiguous()?.apply_op3(&self.weight, &self.bias, ConvOp { g, relu: self.relu });
        }
        self.forward_unfused(xs, g)
    }
}

impl Conv2dSame {
    /// The plain tensor path: im2col, candle's matmul, fused bias + ReLU (inference, and the
    /// reference the fused trained op is tested against).
    fn forward_unfused(&self, xs: &Tensor, g: ConvGeom) -> Result<Tensor> {
        let (k, _, c_in, c_out) = self.weight.dims4()?;
        let b = g.batch;
        let col = xs.contiguous()?.apply_op1(Im2Col(g))?; // [B·Ho·Wo, k·k·C]
        let w2 = self.weight.reshape((k * k * c_in, c_out))?;
        // Only for constant weights (inference): the transposed copy is made once and cached;
        // a trained variable changes every step and the copy would cost more than it saves.
        let ys = if g.rows() <= SMALL_ROWS && !self.weight.is_variable() {
            let wt = match self.weight_t.get() {
                Some(wt) => wt.clone(),
                None => {
                    let wt = w2.t()?.contiguous()?; // [C_out, k·k·C_in]
                    self.weight_t.set(wt.clone()).ok();
                    wt
                }
            };
            wt.matmul(&col.t()?)?.t()?.contiguous()? // [B·Ho·Wo, C_out]
        } else {
            col.matmul(&w2)? // [B·Ho·Wo, C_out]
        };
        let ys = ys.apply_op2(&self.bias, BiasAct { relu: self.relu })?;
        ys.reshape((b, g.out_h, g.out_w, c_out))
    }
}
