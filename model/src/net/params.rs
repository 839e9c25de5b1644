//! Parameter counts per part, from the configuration alone.

use serde::Serialize;

use super::config::{Arch, Config};

#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ParamCounts {
    /// The 16 convs.
    pub convs: usize,
    /// FC from the flattened conv features to the latent.
    pub latent_fc: usize,
    /// FC decoder to the coarse cloud.
    pub decoder: usize,
    /// Each dense stage.
    pub dense: Vec<usize>,
    pub total: usize,
}

impl ParamCounts {
    pub fn of(cfg: &Config) -> Self {
        let mut c_in = 3;
        let mut convs = 0;
        for c in &cfg.convs {
            convs += c.kernel * c.kernel * c_in * c.out_channels + c.out_channels;
            c_in = c.out_channels;
        }
        let fc = |i: usize, o: usize| i * o + o;
        let latent_fc = fc(cfg.flat_features(), cfg.bottleneck);
        let mut decoder = 0;
        let mut d_in = cfg.bottleneck;
        for &h in &cfg.decoder_hidden {
            decoder += fc(d_in, h);
            d_in = h;
        }
        decoder += fc(d_in, cfg.coarse_points * 3);
        let stage = fc(3, 32) + fc(32, 64) + fc(64, 64) // global
            + fc(3, 32) + fc(32, 32) + fc(32, 64) // local
            + fc(133, 64) + fc(64, 128) + fc(128, 128) + fc(128, 3); // decoder
        let dense = match cfg.arch {
            Arch::DensePcr => vec![stage; cfg.dense.len()],
            Arch::PsgnFc => vec![],
        };
        let total = convs + latent_fc + decoder + dense.iter().sum::<usize>();
        Self { convs, latent_fc, decoder, dense, total }
    }

    /// What the paper counts: everything after the 16 convs (docs/model.md §4).
    pub fn without_convs(&self) -> usize {
        self.total - self.convs
    }
}
