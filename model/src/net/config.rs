//! Network configuration with named presets, in the candle-transformers manner.
//!
//! The `paper` preset is the network of the authors' released code (docs/model.md §1–2): 16 convs,
//! FC-512, FC decoder [256, 256, 1024·3], then two dense stages ×4 with radii 0.1 and 0.05.

use serde::{Deserialize, Serialize};

/// One conv layer of the image encoder.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ConvSpec {
    pub out_channels: usize,
    pub kernel: usize,
    pub stride: usize,
}

/// Where a dense stage's local features line up with its input points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum CentreOrder {
    /// Row i of the local features belongs to input point i, as the paper intends.
    #[default]
    Aligned,
    /// The released code: rows come out in farthest-point-sampling order but are concatenated
    /// with the input points in their own order (docs/model.md §2 step 5).
    Fps,
}

/// One N → 4N dense reconstruction stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DenseSpec {
    /// Ball-query radius on the input cloud.
    pub radius: f32,
    /// Ball-query group size (`nsample`).
    pub k: usize,
}

/// Which decoder the image latent feeds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Arch {
    /// FC decoder to the coarse cloud, then the dense stages.
    DensePcr,
    /// PSGN-FC: one FC decoder straight to the final cloud, no dense stages.
    PsgnFc,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Config {
    /// Preset name this config came from (or a user's name for it).
    pub name: String,
    pub arch: Arch,
    /// Input image side (square).
    pub image_side: usize,
    pub convs: Vec<ConvSpec>,
    /// Latent size: the FC after the convs (ReLU).
    pub bottleneck: usize,
    /// Hidden FC widths of the point decoder (ReLU each).
    pub decoder_hidden: Vec<usize>,
    /// Points out of the FC decoder: 1024 for DensePCR, 16384 for PSGN-FC.
    pub coarse_points: usize,
    /// Dense stages, each ×`upsample`.
    pub dense: Vec<DenseSpec>,
    pub upsample: usize,
    /// Half the side of the 2-D folding grid (the grid is linspace(-g, g, 2)²).
    pub grid_half_side: f32,
    pub centre_order: CentreOrder,
    /// Dense stages output their input point plus the decoder's value (PCN's `fine = mlp + center`)
    /// instead of absolute xyz. Not in the released code (docs/model.md §2 step 7); the `residual`
    /// preset. Absent from older checkpoints' JSON, which read as `false`.
    #[serde(default)]
    pub residual: bool,
    /// The frame the network predicts in and its training targets are in. Absent from older
    /// checkpoints' JSON, which read as `object`.
    #[serde(default)]
    pub frame: CloudFrame,
}

/// The frame of a network's clouds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CloudFrame {
    /// The object's canonical frame: y up, front +z, bounding box centred at the origin, longest
    /// side 1 (the paper's targets).
    #[default]
    Object,
    /// Viewer-centred: the canonical cloud rotated into the view's camera frame (OpenCV optical
    /// axes: x right, y down, z forward), still centred at the origin and of the same scale, so
    /// the network predicts the object as the camera sees it. Not in the paper.
    Viewer,
}

impl CloudFrame {
    pub fn as_str(self) -> &'static str {
        match self {
            CloudFrame::Object => "object",
            CloudFrame::Viewer => "viewer",
        }
    }
}

/// Side of the paper network's square input image (`Config::image_side` of every preset).
pub const INPUT_SIDE: usize = 128;

/// The 16 convs of the released code (and of PSGN's 128×128 R2N2 model).
fn paper_convs(div: usize) -> Vec<ConvSpec> {
    let spec =
        |c: usize, kernel: usize, stride: usize| ConvSpec { out_channels: c / div, kernel, stride };
    vec![
        spec(32, 3, 1),
        spec(32, 3, 1),
        spec(64, 3, 2),
        spec(64, 3, 1),
        spec(64, 3, 1),
        spec(128, 3, 2),
        spec(128, 3, 1),
        spec(128, 3, 1),
        spec(256, 3, 2),
        spec(256, 3, 1),
        spec(256, 3, 1),
        spec(512, 3, 2),
        spec(512, 3, 1),
        spec(512, 3, 1),
        spec(512, 3, 1),
        spec(512, 5, 2),
    ]
}

impl Config {
    /// The paper's network, features aligned to the input points.
    pub fn paper() -> Self {
        Self::paper_div(1)
    }

    /// The released code literally, with its FPS-order feature misalignment.
    pub fn paper_literal() -> Self {
        Self { name: "paper-literal".into(), centre_order: CentreOrder::Fps, ..Self::paper() }
    }

    /// The paper's network with encoder and FC decoder widths divided by `div` (for tests and
    /// quick training); the dense stages are full width.
    pub fn paper_div(div: usize) -> Self {
        let div = div.max(1);
        Self {
            name: if div == 1 { "paper".into() } else { format!("paper-div{div}") },
            arch: Arch::DensePcr,
            image_side: INPUT_SIDE,
            convs: paper_convs(div),
            bottleneck: 512 / div,
            decoder_hidden: vec![256 / div, 256 / div],
            coarse_points: 1024,
            dense: vec![DenseSpec { radius: 0.1, k: 8 }, DenseSpec { radius: 0.05, k: 8 }],
            upsample: 4,
            grid_half_side: 0.1,
            centre_order: CentreOrder::Aligned,
            residual: false,
            frame: CloudFrame::Object,
        }
    }

    /// `paper` with residual dense stages: each copy is its input point plus a learned offset,
    /// so a stage starts near the surface it is given instead of learning xyz through its MLP.
    pub fn residual() -> Self {
        Self { name: "residual".into(), residual: true, ..Self::paper() }
    }

    /// `residual` trained on viewer-centred targets ([`CloudFrame::Viewer`]).
    pub fn residual_viewer() -> Self {
        Self { name: "residual-viewer".into(), frame: CloudFrame::Viewer, ..Self::residual() }
    }

    /// PSGN-FC as DensePCR compares against it: the same encoder, FC [256, 256, 16384·3].
    pub fn psgn_fc() -> Self {
        Self::psgn_fc_div(1)
    }

    pub fn psgn_fc_div(div: usize) -> Self {
        let base = Self::paper_div(div);
        Self {
            name: if div.max(1) == 1 {
                "psgn-fc".into()
            } else {
                format!("psgn-fc-div{}", div.max(1))
            },
            arch: Arch::PsgnFc,
            coarse_points: 16384,
            dense: vec![],
            ..base
        }
    }

    /// A preset by name: `paper`, `paper-literal`, `residual`, `residual-viewer`, `psgn-fc`,
    /// `paper-divN`, `psgn-fc-divN`.
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "paper-literal" => Some(Self::paper_literal()),
            "residual" => Some(Self::residual()),
            "residual-viewer" => Some(Self::residual_viewer()),
            "psgn-fc" => Some(Self::psgn_fc()),
            _ => {
                if let Some(d) = name.strip_prefix("paper-div") {
                    d.parse().ok().filter(|&d| d > 0).map(Self::paper_div)
                } else if let Some(d) = name.strip_prefix("psgn-fc-div") {
                    d.parse().ok().filter(|&d| d > 0).map(Self::psgn_fc_div)
                } else {
                    None
                }
            }
        }
    }

    /// The preset names `preset` knows (with example divisors).
    pub const PRESETS: [&'static str; 8] = [
        "paper",
        "paper-literal",
        "residual",
        "residual-viewer",
        "psgn-fc",
        "paper-div4",
        "paper-div8",
        "psgn-fc-div8",
    ];

    /// Point count at every level: [1024, 4096, 16384] for the paper.
    pub fn levels(&self) -> Vec<usize> {
        let mut n = self.coarse_points;
        let mut out = vec![n];
        for _ in &self.dense {
            n *= self.upsample;
            out.push(n);
        }
        out
    }

    /// Values of one input image: side × side × 3 (HWC, raw 0..255).
    pub fn input_len(&self) -> usize {
        self.image_side * self.image_side * 3
    }

    /// Spatial side after the convs (TF SAME: ceil(side / stride) per layer).
    pub fn feature_side(&self) -> usize {
        self.convs.iter().fold(self.image_side, |s, c| s.div_ceil(c.stride))
    }

    /// Inputs of the latent FC: the NHWC-flattened last feature map.
    pub fn flat_features(&self) -> usize {
        let side = self.feature_side();
        side * side * self.convs.last().map_or(3, |c| c.out_channels)
    }

    /// Appends a dense stage, e.g. for a 65536-point level.
    pub fn with_extra_stage(mut self, radius: f32) -> Self {
        self.dense.push(DenseSpec { radius, k: 8 });
        self
    }
}
