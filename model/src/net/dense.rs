//! The dense reconstruction stage N → 4N (`densenet()` of the released code, docs/model.md §2).
//!
//! Global PointNet feature, per-point local feature from a ball-query group, a 2-D folding
//! grid per copy, and an MLP to absolute xyz. Written by hand: no crate has this stage.

use std::sync::{Arc, OnceLock};

use candle_core::{DType, Device, Module, Result, Tensor};
use candle_nn::VarBuilder;

use super::config::{CentreOrder, Config, DenseSpec};
use super::dense_infer::{Dense, StageWeights};
use super::linear::{FusedLinear, max_over_middle};

/// Widths of the released code: global [32, 64, 64], local [32, 32, 64], decoder [64, 128, 128, 3].
const GLOBAL: [usize; 3] = [32, 64, 64];
const LOCAL: [usize; 3] = [32, 32, 64];
const DECODER: [usize; 4] = [64, 128, 128, 3];

/// Fully connected layers, each with a ReLU but, unless `relu_last`, the last.
fn mlp(widths: &[usize], c_in: usize, relu_last: bool, vb: VarBuilder) -> Result<Vec<FusedLinear>> {
    let mut c = c_in;
    let mut out = Vec::with_capacity(widths.len());
    for (i, &w) in widths.iter().enumerate() {
        out.push(FusedLinear::new(c, w, relu_last || i + 1 < widths.len(), vb.pp(i.to_string()))?);
        c = w;
    }
    Ok(out)
}

fn run_mlp(layers: &[FusedLinear], xs: &Tensor) -> Result<Tensor> {
    layers.iter().try_fold(xs.clone(), |xs, l| l.forward(&xs))
}

/// The ball-query groups of one batch: indices into the flattened `[B·N]` cloud, `[B·N·k]`.
#[derive(Debug, Clone)]
pub struct Groups {
    /// Rows of the centres (aligned: 0..B·N; literal: the FPS permutation), `[B·N]`.
    pub centres: Vec<u32>,
    /// Group members of each centre, `[B·N·k]`.
    pub members: Vec<u32>,
}

#[derive(Debug, Clone)]
pub struct DenseStage {
    global: Vec<FusedLinear>,
    local: Vec<FusedLinear>,
    decoder: Vec<FusedLinear>,
    spec: DenseSpec,
    order: CentreOrder,
    upsample: usize,
    residual: bool,
    grid: Tensor,
    /// The weights as plain values for the fused inference path, copied once: `None` when they
    /// are trained variables (or not f32 on the CPU), which they stay for the stage's life.
    inference: Arc<OnceLock<Option<StageWeights>>>,
}

impl DenseStage {
    pub fn new(cfg: &Config, spec: &DenseSpec, vb: VarBuilder) -> Result<Self> {
        let global = mlp(&GLOBAL, 3, true, vb.pp("global"))?;
        let local = mlp(&LOCAL, 3, true, vb.pp("local"))?;
        let decoder = mlp(&DECODER, 3 + GLOBAL[2] + 2 + LOCAL[2], false, vb.pp("decoder"))?;
        let grid =
            fold_grid(cfg.grid_half_side, cfg.upsample, vb.device())?.to_dtype(vb.dtype())?;
        Ok(Self {
            global,
            local,
            decoder,
            spec: spec.clone(),
            order: cfg.centre_order,
            upsample: cfg.upsample,
            residual: cfg.residual,
            grid,
            inference: Arc::default(),
        })
    }

    /// Ball-query groups of `pts` `[B, N, 3]`, computed on the CPU values (no gradient).
    pub fn groups(&self, pts: &Tensor) -> Result<Groups> {
        let (b, n, _) = pts.dims3()?;
        let flat: Vec<f32> = pts.detach().to_dtype(DType::F32)?.flatten_all()?.to_vec1()?;
        let k = self.spec.k;
        let mut centres = Vec::with_capacity(b * n);
        let mut members = Vec::with_capacity(b * n * k);
        for bi in 0..b {
            let cloud: Vec<[f32; 3]> = flat[bi * n * 3..(bi + 1) * n * 3]
                .chunks_exact(3)
                .map(|p| [p[0], p[1], p[2]])
                .collect();
            let point_err =
                |e: crate::PointError| candle_core::Error::Msg(format!("dense stage: {e}"));
            let order: Vec<u32> = match self.order {
                CentreOrder::Aligned => (0..n as u32).collect(),
                CentreOrder::Fps => {
                    crate::ops::fps::farthest_point_sample(&cloud, n).map_err(point_err)?
                }
            };
            let centre_pts: Vec<[f32; 3]> = order.iter().map(|&i| cloud[i as usize]).collect();
            let groups =
                crate::ops::ball_query::ball_query(&cloud, &centre_pts, self.spec.radius, k)
                    .map_err(point_err)?;
            let base = (bi * n) as u32;
            centres.extend(order.iter().map(|&i| base + i));
            members.extend(groups.idx.iter().map(|&i| base + i));
        }
        Ok(Groups { centres, members })
    }

    /// `[B, N, 3]` → `[B, 4N, 3]`: the fused inference path for constant f32 weights on the
    /// CPU with no gradient to track, the tensor path otherwise.
    pub fn forward_with(&self, pts: &Tensor, groups: &Groups) -> Result<Tensor> {
        match self.inference_weights(pts)? {
            Some(w) => {
                let (b, n, _) = pts.dims3()?;
                let flat: Vec<f32> = pts.flatten_all()?.to_vec1()?;
                let out = w
                    .forward(&flat, b, &groups.centres, &groups.members)
                    .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
                Tensor::from_vec(out, (b, n * self.upsample, 3), pts.device())
            }
            None => self.forward_autograd(pts, groups),
        }
    }

    /// The weights as plain values when the fused inference path applies.
    fn inference_weights(&self, pts: &Tensor) -> Result<Option<&StageWeights>> {
        if pts.dtype() != DType::F32 || !pts.device().is_cpu() || pts.track_op() {
            return Ok(None);
        }
        if self.inference.get().is_none() {
            let layers = || self.global.iter().chain(&self.local).chain(&self.decoder);
            let constant_f32 =
                |t: &Tensor| !t.is_variable() && t.dtype() == DType::F32 && t.device().is_cpu();
            let weights = if layers().all(|l| constant_f32(l.weight()) && constant_f32(l.bias())) {
                let plain = |ls: &[FusedLinear]| -> Result<Vec<Dense>> {
                    ls.iter()
                        .map(|l| {
                            Ok(Dense::new(
                                l.weight().flatten_all()?.to_vec1()?,
                                l.bias().to_vec1()?,
                                l.relu(),
                            ))
                        })
                        .collect()
                };
                Some(StageWeights {
                    global: plain(&self.global)?,
                    local: plain(&self.local)?,
                    decoder: plain(&self.decoder)?,
                    grid: self.grid.flatten_all()?.to_vec1()?,
                    upsample: self.upsample,
                    k: self.spec.k,
                    residual: self.residual,
                })
            } else {
                None
            };
            let _ = self.inference.set(weights);
        }
        Ok(self.inference.get().and_then(Option::as_ref))
    }

    /// `[B, N, 3]` → `[B, 4N, 3]` as tensor ops under candle's autograd (training, and the
    /// reference the fused path is tested against).
    pub fn forward_autograd(&self, pts: &Tensor, groups: &Groups) -> Result<Tensor> {
        let (b, n, _) = pts.dims3()?;
        let k = self.spec.k;
        let dev = pts.device();

        // Global feature: PointNet, ReLU on all three layers, max over the points.
        let global = max_over_middle(&run_mlp(&self.global, pts)?)?; // [B, 64]

        // Local feature: offsets of each group from its centre, MLP, max over the group.
        let flat = pts.reshape((b * n, 3))?;
        let centres = Tensor::from_slice(&groups.centres, b * n, dev)?;
        let members = Tensor::from_slice(&groups.members, b * n * k, dev)?;
        let centre_xyz = flat.index_select(&centres, 0)?.reshape((b, n, 1, 3))?;
        let grouped = flat.index_select(&members, 0)?.reshape((b, n, k, 3))?;
        let offsets = grouped.broadcast_sub(&centre_xyz)?; // [B, N, k, 3]
        let local = run_mlp(&self.local, &offsets)?; // [B, N, k, 64]
        let c = local.dim(3)?;
        let local = max_over_middle(&local.reshape((b * n, k, c))?)?.reshape((b, n, c))?; // [B, N, 64]

        // Decoder, first layer factorised: W·[xyz | global | grid | local] + b is a per-point
        // part plus a per-copy grid part, so the 133-wide concat is never built.
        let first = &self.decoder[0];
        let w = first.weight(); // [64, 133]
        let (gw, lw) = (GLOBAL[2], LOCAL[2]);
        let w_xyz = w.narrow(1, 0, 3)?;
        let w_glob = w.narrow(1, 3, gw)?;
        let w_grid = w.narrow(1, 3 + gw, 2)?;
        let w_loc = w.narrow(1, 3 + gw + 2, lw)?;
        let c1 = DECODER[0];
        let per_point = pts
            .broadcast_matmul(&w_xyz.t()?)?
            .add(&local.broadcast_matmul(&w_loc.t()?)?)?
            .broadcast_add(&global.matmul(&w_glob.t()?)?.unsqueeze(1)?)?; // [B, N, 64]
        let per_point = per_point.broadcast_add(first.bias())?;
        let per_copy = self.grid.matmul(&w_grid.t()?)?; // [4, 64]
        let up = self.upsample;
        let h = per_point
            .unsqueeze(2)?
            .broadcast_add(&per_copy.reshape((1, 1, up, c1))?)?
            .relu()?
            .reshape((b, n * up, c1))?; // output j = up·i + g
        let xyz = run_mlp(&self.decoder[1..], &h)?; // [B, 4N, 3] (no ReLU on the last layer)
        if !self.residual {
            return Ok(xyz); // absolute xyz, as the released code
        }
        let centres = pts.unsqueeze(2)?.broadcast_as((b, n, up, 3))?.reshape((b, n * up, 3))?;
        xyz + centres
    }

    pub fn spec(&self) -> &DenseSpec {
        &self.spec
    }
}

impl Module for DenseStage {
    fn forward(&self, pts: &Tensor) -> Result<Tensor> {
        let groups = self.groups(pts)?;
        self.forward_with(pts, &groups)
    }
}

/// The folding grid: `meshgrid(linspace(-g, g, s), linspace(-g, g, s))` stacked and flattened,
/// so copy 0 is (−g, −g), 1 is (g, −g), 2 is (−g, g), 3 is (g, g) for `upsample` 4.
pub fn fold_grid(half_side: f32, upsample: usize, dev: &Device) -> Result<Tensor> {
    let side = (upsample as f64).sqrt().round() as usize;
    let lin: Vec<f32> = (0..side)
        .map(|i| {
            if side == 1 {
                0.0
            } else {
                -half_side + 2.0 * half_side * i as f32 / (side - 1) as f32
            }
        })
        .collect();
    let mut data = Vec::with_capacity(side * side * 2);
    for y in &lin {
        for x in &lin {
            data.extend_from_slice(&[*x, *y]);
        }
    }
    Tensor::from_vec(data, (side * side, 2), dev)
}
