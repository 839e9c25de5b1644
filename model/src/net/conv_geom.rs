//! What the conv, Winograd, f16 and linear kernels share: a conv's geometry and the small
//! helpers of their custom ops. Its own module so none of those kernels imports another.

use candle_core::{CpuStorage, Layout, Result};

use super::sgemm;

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
    pub fn same(
        batch: usize,
        height: usize,
        width: usize,
        channels: usize,
        kernel: usize,
        stride: usize,
    ) -> Self {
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
    pub(crate) fn source(
        &self,
        oy: usize,
        ox: usize,
        ky: usize,
        kx: usize,
    ) -> Option<(usize, usize)> {
        let y = (oy * self.stride + ky).checked_sub(self.pad_top)?;
        let x = (ox * self.stride + kx).checked_sub(self.pad_left)?;
        (y < self.height && x < self.width).then_some((y, x))
    }
}

/// Rows per parallel task: about 256 K values, so small layers stay on one thread.
pub(crate) fn rows_per_task(cols: usize) -> usize {
    ((1usize << 18) / cols.max(1)).max(1)
}

/// The contiguous f32 data a CPU custom op was handed (candle passes the whole storage and a
/// layout); shared by the custom ops of this crate.
pub(crate) fn contiguous_f32<'a>(
    storage: &'a CpuStorage,
    layout: &Layout,
    op: &str,
) -> Result<&'a [f32]> {
    let CpuStorage::F32(data) = storage else {
        return Err(candle_core::Error::Msg(format!("{op}: only f32 is supported")));
    };
    let (start, end) = layout
        .contiguous_offsets()
        .ok_or_else(|| candle_core::Error::Msg(format!("{op}: input must be contiguous")))?;
    Ok(&data[start..end])
}

/// As [`contiguous_f32`], for the destination of an in-place op.
pub(crate) fn contiguous_f32_mut<'a>(
    storage: &'a mut CpuStorage,
    layout: &Layout,
    op: &str,
) -> Result<&'a mut [f32]> {
    let CpuStorage::F32(data) = storage else {
        return Err(candle_core::Error::Msg(format!("{op}: only f32 is supported")));
    };
    let (start, end) = layout
        .contiguous_offsets()
        .ok_or_else(|| candle_core::Error::Msg(format!("{op}: input must be contiguous")))?;
    Ok(&mut data[start..end])
}

pub(crate) fn gemm_err(e: sgemm::GemmError) -> candle_core::Error {
    candle_core::Error::Msg(e.to_string())
}

/// `y = act(y + bias)` over the rows of a contiguous `[M, N]`, in place and in parallel.
pub(crate) fn bias_act(y: &mut [f32], bias: &[f32], relu: bool) {
    use rayon::prelude::*;
    let n = bias.len().max(1);
    y.par_chunks_mut(rows_per_task(n) * n).for_each(|rows| bias_act_rows(rows, bias, relu));
}

/// [`bias_act`] on whole rows, on the calling thread.
pub(crate) fn bias_act_rows(y: &mut [f32], bias: &[f32], relu: bool) {
    for row in y.chunks_exact_mut(bias.len().max(1)) {
        for (v, b) in row.iter_mut().zip(bias) {
            let s = *v + b;
            *v = if relu { s.max(0.0) } else { s };
        }
    }
}
