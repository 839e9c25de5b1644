//! Chamfer distance, exact, on k-d trees (no N×M matrix).
//!
//! - Training loss (`tf_nndistance` + `reduce_mean` both ways, docs/model.md §5):
//!   `mean_i min_j |a_i - b_j|^2 + mean_j min_i |b_j - a_i|^2`, with its exact (sub)gradient: the
//!   nearest neighbours are held fixed, as the TF op's gradient does.
//! - Metric (docs/model.md §6): `mean_i sqrt(min_j |a_i - b_j|^2) + mean_j sqrt(...)`, non-squared
//!   (multiply by 100 for the reported figure; see `metrics`).
//!
//! Squared distances are `(dx*dx + dy*dy) + dz*dz` in f32; the means are accumulated in f64.

use crate::error::{PointError, check_cloud};
use crate::ops::knn::NnIndex;
use crate::{Point, loss::default_threads};

/// Nearest neighbours both ways between two clouds.
#[derive(Debug, Clone, PartialEq)]
pub struct NnPairs {
    /// For each `a_i`: index of its nearest `b`.
    pub ab_idx: Vec<u32>,
    /// For each `a_i`: squared distance to it.
    pub ab_d2: Vec<f32>,
    /// For each `b_j`: index of its nearest `a`.
    pub ba_idx: Vec<u32>,
    /// For each `b_j`: squared distance to it.
    pub ba_d2: Vec<f32>,
}

impl NnPairs {
    /// `mean(ab_d2) + mean(ba_d2)` (f64 accumulation, f32 result): the training Chamfer.
    pub fn chamfer_squared(&self) -> f32 {
        (mean(self.ab_d2.iter().map(|&d| d as f64)) + mean(self.ba_d2.iter().map(|&d| d as f64)))
            as f32
    }

    /// `mean(sqrt ab_d2) + mean(sqrt ba_d2)`: the non-squared Chamfer metric (not ×100).
    pub fn chamfer_metric(&self) -> f32 {
        (mean(self.ab_d2.iter().map(|&d| (d as f64).sqrt()))
            + mean(self.ba_d2.iter().map(|&d| (d as f64).sqrt()))) as f32
    }

    /// Gradient of `grad_out · chamfer_squared` w.r.t. both clouds, nearest neighbours held fixed.
    pub fn chamfer_squared_backward(
        &self,
        a: &[Point],
        b: &[Point],
        grad_out: f32,
    ) -> (Vec<Point>, Vec<Point>) {
        let (n, m) = (a.len(), b.len());
        let mut ga = vec![[0.0f64; 3]; n];
        let mut gb = vec![[0.0f64; 3]; m];
        let sa = 2.0 * grad_out as f64 / n as f64;
        let sb = 2.0 * grad_out as f64 / m as f64;
        for (i, &j) in self.ab_idx.iter().enumerate() {
            let j = j as usize;
            for c in 0..3 {
                let d = (a[i][c] - b[j][c]) as f64;
                ga[i][c] += sa * d;
                gb[j][c] -= sa * d;
            }
        }
        for (j, &i) in self.ba_idx.iter().enumerate() {
            let i = i as usize;
            for c in 0..3 {
                let d = (b[j][c] - a[i][c]) as f64;
                gb[j][c] += sb * d;
                ga[i][c] -= sb * d;
            }
        }
        let cast = |v: Vec<[f64; 3]>| v.into_iter().map(|g| g.map(|x| x as f32)).collect();
        (cast(ga), cast(gb))
    }
}

fn mean(it: impl ExactSizeIterator<Item = f64>) -> f64 {
    let n = it.len();
    it.sum::<f64>() / n as f64
}

fn nn_one_way(query: &[Point], reference: &[Point]) -> Result<(Vec<u32>, Vec<f32>), PointError> {
    let index = NnIndex::new(reference)?;
    Ok(query.iter().map(|q| index.nearest(q)).unzip())
}

/// Nearest neighbours both ways, the two directions on two threads (when available).
/// Errors: empty or non-finite clouds.
pub fn nn_pairs(a: &[Point], b: &[Point]) -> Result<NnPairs, PointError> {
    nn_pairs_with_threads(a, b, default_threads())
}

/// [`nn_pairs`] with an explicit thread count (1 = all on the calling thread).
pub fn nn_pairs_with_threads(
    a: &[Point],
    b: &[Point],
    threads: usize,
) -> Result<NnPairs, PointError> {
    check_cloud(a, "chamfer a")?;
    check_cloud(b, "chamfer b")?;
    let ((ab_idx, ab_d2), (ba_idx, ba_d2)) = if threads >= 2 {
        std::thread::scope(|s| {
            let h = s.spawn(|| nn_one_way(b, a));
            let ab = nn_one_way(a, b);
            let ba = h.join().unwrap_or_else(|p| std::panic::resume_unwind(p));
            Ok::<_, PointError>((ab?, ba?))
        })?
    } else {
        (nn_one_way(a, b)?, nn_one_way(b, a)?)
    };
    Ok(NnPairs { ab_idx, ab_d2, ba_idx, ba_d2 })
}

/// Training Chamfer: `mean_a min_b |a-b|^2 + mean_b min_a |a-b|^2`.
pub fn chamfer_squared(a: &[Point], b: &[Point]) -> Result<f32, PointError> {
    Ok(nn_pairs(a, b)?.chamfer_squared())
}

/// Non-squared Chamfer metric `mean sqrt + mean sqrt` (multiply by 100 for the reported figure).
pub fn chamfer_metric(a: &[Point], b: &[Point]) -> Result<f32, PointError> {
    Ok(nn_pairs(a, b)?.chamfer_metric())
}

/// The training Chamfer with its gradient w.r.t. both clouds.
#[derive(Debug, Clone, PartialEq)]
pub struct ChamferGrad {
    /// The loss value.
    pub loss: f32,
    /// d loss / d a.
    pub grad_a: Vec<Point>,
    /// d loss / d b.
    pub grad_b: Vec<Point>,
}

/// Training Chamfer and its exact gradient (nearest neighbours held fixed).
pub fn chamfer_squared_with_grad(a: &[Point], b: &[Point]) -> Result<ChamferGrad, PointError> {
    let nn = nn_pairs(a, b)?;
    let (grad_a, grad_b) = nn.chamfer_squared_backward(a, b, 1.0);
    Ok(ChamferGrad { loss: nn.chamfer_squared(), grad_a, grad_b })
}
