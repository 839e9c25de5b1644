//! The whole networks: the DensePCR pyramid and the PSGN-FC baseline.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use super::config::{Arch, Config};
use super::dense::DenseStage;
use super::encoder::{FcDecoder, ImageEncoder};

/// DensePCR (Mandikal & Babu, WACV 2019): image → 1024 points → ×4 → ×4.
///
/// Level by level, so a caller can publish each level as soon as it exists:
/// `encode(img) → z`, `coarse(z) → [B, 1024, 3]`, `densify(i, pts) → [B, 4N, 3]`.
/// With `Arch::PsgnFc` there are no dense stages and `coarse` is the final cloud.
#[derive(Debug, Clone)]
pub struct DensePcr {
    cfg: Config,
    encoder: ImageEncoder,
    decoder: FcDecoder,
    stages: Vec<DenseStage>,
}

impl DensePcr {
    /// Variables under `encoder.*`, `decoder.*` and `dense.{i}.*`.
    pub fn new(cfg: &Config, vb: VarBuilder) -> Result<Self> {
        let encoder = ImageEncoder::new(cfg, vb.pp("encoder"))?;
        let decoder = FcDecoder::new(cfg, vb.pp("decoder"))?;
        let stages = match cfg.arch {
            Arch::DensePcr => cfg
                .dense
                .iter()
                .enumerate()
                .map(|(i, spec)| DenseStage::new(cfg, spec, vb.pp(format!("dense.{i}"))))
                .collect::<Result<Vec<_>>>()?,
            Arch::PsgnFc => vec![],
        };
        Ok(Self { cfg: cfg.clone(), encoder, decoder, stages })
    }

    pub fn config(&self) -> &Config {
        &self.cfg
    }

    pub fn encoder(&self) -> &ImageEncoder {
        &self.encoder
    }

    pub fn stages(&self) -> &[DenseStage] {
        &self.stages
    }

    /// `[B, 128, 128, 3]` raw 0..255 → latent `[B, bottleneck]`.
    pub fn encode(&self, img: &Tensor) -> Result<Tensor> {
        self.encoder.forward(img)
    }

    /// Latent → the first level `[B, coarse_points, 3]`.
    pub fn coarse(&self, z: &Tensor) -> Result<Tensor> {
        self.decoder.forward(z)
    }

    /// Dense stage `stage` (0-based): `[B, N, 3]` → `[B, 4N, 3]`.
    pub fn densify(&self, stage: usize, pts: &Tensor) -> Result<Tensor> {
        let s = self.stages.get(stage).ok_or_else(|| {
            candle_core::Error::Msg(format!(
                "no dense stage {stage} (model has {})",
                self.stages.len()
            ))
        })?;
        s.forward(pts)
    }

    /// Every level, coarse to fine.
    pub fn forward_levels(&self, img: &Tensor) -> Result<Vec<Tensor>> {
        let mut pts = self.coarse(&self.encode(img)?)?;
        let mut levels = vec![pts.clone()];
        for s in &self.stages {
            pts = s.forward(&pts)?;
            levels.push(pts.clone());
        }
        Ok(levels)
    }
}

impl Module for DensePcr {
    /// The finest level.
    fn forward(&self, img: &Tensor) -> Result<Tensor> {
        let mut pts = self.coarse(&self.encode(img)?)?;
        for s in &self.stages {
            pts = s.forward(&pts)?;
        }
        Ok(pts)
    }
}
