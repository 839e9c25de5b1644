//! Stage 1: the image encoder (16 convs + FC latent) and the FC point decoder.

use std::sync::{Arc, OnceLock};

use candle_core::{DType, Module, Result, Tensor};
use candle_nn::{Linear, VarBuilder, linear};

use super::config::Config;
use super::conv::{Conv2dSame, HALF_MAX_ROWS};
use super::half_weights::{HalfColumns, HalfLinearOp};

/// 16 convs (ReLU each) → NHWC flatten → FC to the latent (ReLU).
#[derive(Debug, Clone)]
pub struct ImageEncoder {
    convs: Vec<Conv2dSame>,
    fc: Linear,
    /// The FC weight as f16 for small batches, if its values are all exact f16 (see
    /// `half_weights`); built on first use.
    fc_half: Arc<OnceLock<Option<HalfColumns>>>,
}

impl ImageEncoder {
    pub fn new(cfg: &Config, vb: VarBuilder) -> Result<Self> {
        let mut c_in = 3;
        let mut convs = Vec::with_capacity(cfg.convs.len());
        for (i, spec) in cfg.convs.iter().enumerate() {
            // The input is raw 0..255 (as the released code feeds it), so the first layer starts
            // 1/128 as large as for unit-scale input; otherwise the first outputs are ~100× the
            // scale of the clouds and the first thousands of steps only shrink them.
            let scale = if i == 0 { 1.0 / 128.0 } else { 1.0 };
            convs.push(Conv2dSame::with_init_scale(
                c_in,
                spec.out_channels,
                spec.kernel,
                spec.stride,
                true,
                scale,
                vb.pp(format!("conv.{i}")),
            )?);
            c_in = spec.out_channels;
        }
        let fc = linear(cfg.flat_features(), cfg.bottleneck, vb.pp("fc"))?;
        Ok(Self { convs, fc, fc_half: Arc::default() })
    }

    pub fn convs(&self) -> &[Conv2dSame] {
        &self.convs
    }
}

impl Module for ImageEncoder {
    /// `[B, 128, 128, 3]` raw 0..255 RGB → `[B, bottleneck]`.
    fn forward(&self, img: &Tensor) -> Result<Tensor> {
        let mut xs = img.clone();
        for conv in &self.convs {
            xs = conv.forward(&xs)?; // [B, H', W', C']
        }
        // tflearn flattens NHWC: flat[b, (h·W + w)·C + c].
        let xs = xs.flatten_from(1)?; // [B, H'·W'·C']
        match self.fc_half(&xs)? {
            Some(w) => {
                let bias = self
                    .fc
                    .bias()
                    .ok_or_else(|| candle_core::Error::Msg("encoder fc: no bias".into()))?;
                xs.contiguous()?
                    .apply_op2_no_bwd(&bias.contiguous()?, &HalfLinearOp { w, relu: true })
            }
            None => self.fc.forward(&xs)?.relu(),
        }
    }
}

impl ImageEncoder {
    /// The forward with im2col convs and candle's `Linear`, all in f32, whatever the weights
    /// and batch: the reference the inference paths (Winograd, f16 kernels) are held to.
    pub fn forward_reference(&self, img: &Tensor) -> Result<Tensor> {
        let mut xs = img.clone();
        for conv in &self.convs {
            xs = if conv.weight().is_variable() {
                conv.forward(&xs)?
            } else {
                conv.forward_im2col(&xs)?
            };
        }
        self.fc.forward(&xs.flatten_from(1)?)?.relu()
    }

    /// The f16 FC weight, where a small constant-weight batch reads it so.
    fn fc_half(&self, xs: &Tensor) -> Result<Option<&HalfColumns>> {
        let w = self.fc.weight();
        if xs.dim(0)? > HALF_MAX_ROWS
            || w.is_variable()
            || w.dtype() != DType::F32
            || xs.dtype() != DType::F32
            || xs.track_op()
            || !xs.device().is_cpu()
        {
            return Ok(None);
        }
        if self.fc_half.get().is_none() {
            let (n, k) = w.dims2()?;
            let _ = self.fc_half.set(HalfColumns::from_nk(&w.flatten_all()?.to_vec1()?, n, k));
        }
        Ok(self.fc_half.get().and_then(Option::as_ref))
    }
}

/// FC decoder: hidden layers (ReLU) then a linear layer to `points × 3`.
#[derive(Debug, Clone)]
pub struct FcDecoder {
    hidden: Vec<Linear>,
    out: Linear,
    points: usize,
}

impl FcDecoder {
    pub fn new(cfg: &Config, vb: VarBuilder) -> Result<Self> {
        let mut c_in = cfg.bottleneck;
        let mut hidden = Vec::new();
        for (i, &c) in cfg.decoder_hidden.iter().enumerate() {
            hidden.push(linear(c_in, c, vb.pp(format!("fc.{i}")))?);
            c_in = c;
        }
        let out =
            linear(c_in, cfg.coarse_points * 3, vb.pp(format!("fc.{}", cfg.decoder_hidden.len())))?;
        Ok(Self { hidden, out, points: cfg.coarse_points })
    }
}

impl Module for FcDecoder {
    /// `[B, bottleneck]` → `[B, points, 3]` (point p is outputs 3p..3p+3).
    fn forward(&self, z: &Tensor) -> Result<Tensor> {
        let mut xs = z.clone();
        for l in &self.hidden {
            xs = l.forward(&xs)?.relu()?;
        }
        let b = xs.dim(0)?;
        self.out.forward(&xs)?.reshape((b, self.points, 3))
    }
}
