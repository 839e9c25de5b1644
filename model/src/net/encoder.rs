//! Stage 1: the image encoder (16 convs + FC latent) and the FC point decoder.

use candle_core::{Module, Result, Tensor};
use candle_nn::{Linear, VarBuilder, linear};

use super::config::Config;
use super::conv::Conv2dSame;

/// 16 convs (ReLU each) → NHWC flatten → FC to the latent (ReLU).
#[derive(Debug, Clone)]
pub struct ImageEncoder {
    convs: Vec<Conv2dSame>,
    fc: Linear,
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
        Ok(Self { convs, fc })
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
        self.fc.forward(&xs)?.relu()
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
        let out = linear(c_in, cfg.coarse_points * 3, vb.pp(format!("fc.{}", cfg.decoder_hidden.len())))?;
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
