//! The point losses as differentiable candle ops over a batch, on top of the hand-written
//! slice implementations in [`crate::loss`].

use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp2, Layout, Result, Shape, Tensor};

use crate::Point;

fn points_of(
    storage: &CpuStorage,
    layout: &Layout,
    what: &str,
) -> Result<(usize, usize, Vec<Point>)> {
    let CpuStorage::F32(data) = storage else {
        return Err(candle_core::Error::Msg(format!("{what}: point losses take f32 clouds")));
    };
    let dims = layout.dims();
    let [b, n, 3] = dims else {
        return Err(candle_core::Error::Msg(format!("{what}: expected [B, N, 3], got {dims:?}")));
    };
    let (start, end) = layout
        .contiguous_offsets()
        .ok_or_else(|| candle_core::Error::Msg(format!("{what}: cloud must be contiguous")))?;
    let pts = data[start..end].chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
    Ok((*b, *n, pts))
}

fn point_err(e: crate::PointError) -> candle_core::Error {
    candle_core::Error::Msg(e.to_string())
}

/// Which per-cloud loss a [`PairLoss`] computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    /// mean_a min‖a−b‖² + mean_b min‖a−b‖² (tf_nndistance, the training Chamfer).
    ChamferSquared,
    /// approxmatch + matchcost: Σ match·‖a−b‖ (Fan et al.), the raw sum per cloud.
    ApproxEmd,
}

/// A per-cloud loss `[B, N, 3] × [B, M, 3] → [B]`, with its gradient computed in the forward
/// pass and kept for the backward (both are one pass over the same neighbour structure).
struct PairLoss {
    kind: Kind,
    grads: Mutex<Option<(Vec<Point>, Vec<Point>)>>,
}

impl CustomOp2 for PairLoss {
    fn name(&self) -> &'static str {
        match self.kind {
            Kind::ChamferSquared => "chamfer-squared",
            Kind::ApproxEmd => "approxmatch-emd",
        }
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (b, n, a) = points_of(s1, l1, self.name())?;
        let (b2, m, g) = points_of(s2, l2, self.name())?;
        if b != b2 {
            return Err(candle_core::Error::Msg(format!(
                "{}: batch sizes differ ({b} vs {b2})",
                self.name()
            )));
        }
        let mut losses = Vec::with_capacity(b);
        let mut ga = Vec::with_capacity(b * n);
        let mut gb = Vec::with_capacity(b * m);
        for i in 0..b {
            let (pa, pb) = (&a[i * n..(i + 1) * n], &g[i * m..(i + 1) * m]);
            let (loss, da, db) = match self.kind {
                Kind::ChamferSquared => {
                    let r = crate::loss::chamfer_squared_with_grad(pa, pb).map_err(point_err)?;
                    (r.loss, r.grad_a, r.grad_b)
                }
                Kind::ApproxEmd => {
                    let r = crate::loss::approxmatch_emd_with_grad(pa, pb).map_err(point_err)?;
                    (r.cost, r.grad_a, r.grad_b)
                }
            };
            losses.push(loss);
            ga.extend(da);
            gb.extend(db);
        }
        if let Ok(mut slot) = self.grads.lock() {
            *slot = Some((ga, gb));
        }
        Ok((CpuStorage::F32(losses), Shape::from(b)))
    }

    fn bwd(
        &self,
        a: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let slot = self
            .grads
            .lock()
            .map_err(|_| candle_core::Error::Msg("loss gradient lock poisoned".into()))?;
        let Some((ga, gb)) = slot.as_ref() else {
            return Err(candle_core::Error::Msg(format!(
                "{}: backward before forward",
                self.name()
            )));
        };
        let flat = |g: &[Point], like: &Tensor| -> Result<Tensor> {
            let v: Vec<f32> = g.iter().flat_map(|p| p.iter().copied()).collect();
            Tensor::from_vec(v, like.shape(), like.device())
        };
        let scale = grad_res.reshape((grad_res.elem_count(), 1, 1))?; // [B, 1, 1]
        let da = flat(ga, a)?.broadcast_mul(&scale)?;
        let db = flat(gb, b)?.broadcast_mul(&scale)?;
        Ok((Some(da), Some(db)))
    }
}

fn pair_loss(kind: Kind, pred: &Tensor, gt: &Tensor) -> Result<Tensor> {
    pred.contiguous()?.apply_op2(&gt.contiguous()?, PairLoss { kind, grads: Mutex::new(None) })
}

/// Squared Chamfer per cloud, `[B]`: the training loss of the dense stages (take `.mean(0)`).
pub fn chamfer_squared(pred: &Tensor, gt: &Tensor) -> Result<Tensor> {
    pair_loss(Kind::ChamferSquared, pred, gt)
}

/// approxmatch EMD per cloud (raw sum over the match), `[B]`: stage 1's training loss.
pub fn approx_emd(pred: &Tensor, gt: &Tensor) -> Result<Tensor> {
    pair_loss(Kind::ApproxEmd, pred, gt)
}
