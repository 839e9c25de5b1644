//! Evaluation metrics (docs/model.md §6, after 3D-LMNet's `metrics.py` / `utils/metrics_utils.py`).
//!
//! 1. [`renormalise_unit_box`]: per cloud, bounding box centred at 0, longest side 1.
//! 2. Optional ICP ([`icp`], point-to-point: nearest neighbour + Horn's closed-form quaternion
//!    rotation, hand-written 4×4 Jacobi eigen-solver; no SVD crate needed).
//! 3. [`chamfer_x100`]: `100·(mean √NN(gt→pred) + mean √NN(pred→gt))`, non-squared.
//! 4. [`emd_x100`]: `100·mean |gt_i − pred_σ(i)|` over a bijection σ: the certified auction
//!    ([`crate::loss::emd_auction()`]) by default, or the exact Hungarian.
//! 5. [`fscore`]: F-score at a distance threshold τ (Tatarchenko et al., CVPR 2019), reported at
//!    τ = 1 % and 2 % of the unit box's side.
//! 6. [`per_category_means`] / [`mean_over_categories`].

use std::collections::BTreeMap;

use crate::Point;
use crate::error::{PointError, check_cloud};
use crate::loss::chamfer::nn_pairs;
use crate::loss::emd_auction::{AuctionOptions, emd_auction};
use crate::loss::emd_exact::emd_exact;
use crate::ops::knn::NnIndex;

/// Centres the cloud's axis-aligned bounding box at 0 and scales its longest side to `side`,
/// computed as the torch reference does, in f32: `(p − (min+max)/2) · (side / max_a(max−min))`.
/// Errors: empty or non-finite cloud, a zero-extent box, non-positive `side`.
pub fn renormalise_box(pc: &[Point], side: f32) -> Result<Vec<Point>, PointError> {
    check_cloud(pc, "renormalise cloud")?;
    if !(side > 0.0 && side.is_finite()) {
        return Err(PointError::InvalidParameter {
            name: "side",
            reason: format!("must be positive and finite, got {side}"),
        });
    }
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in pc {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let centre = [0, 1, 2].map(|a| (lo[a] + hi[a]) / 2.0);
    let size = (0..3).map(|a| hi[a] - lo[a]).fold(0.0f32, f32::max);
    if size.is_nan() || size <= 0.0 {
        return Err(PointError::InvalidParameter {
            name: "cloud",
            reason: "bounding box has zero extent".into(),
        });
    }
    let s = side / size;
    Ok(pc
        .iter()
        .map(|p| [(p[0] - centre[0]) * s, (p[1] - centre[1]) * s, (p[2] - centre[2]) * s])
        .collect())
}

/// [`renormalise_box`] with side 1 (→ [-0.5, 0.5] on the longest axis), as 3D-LMNet's `scale()`.
pub fn renormalise_unit_box(pc: &[Point]) -> Result<Vec<Point>, PointError> {
    renormalise_box(pc, 1.0)
}

/// Chamfer metric ×100 (non-squared, mean per direction, summed).
pub fn chamfer_x100(gt: &[Point], pred: &[Point]) -> Result<f64, PointError> {
    Ok(chamfer_x100_of(&nn_pairs(gt, pred)?))
}

/// [`chamfer_x100`] from a nearest-neighbour pass already made (both directions non-empty:
/// `nn_pairs` checks the clouds).
fn chamfer_x100_of(nn: &crate::loss::chamfer::NnPairs) -> f64 {
    let mean_dist =
        |d2: &[f32]| d2.iter().map(|&d| f64::from(d).sqrt()).sum::<f64>() / d2.len() as f64;
    100.0 * (mean_dist(&nn.ab_d2) + mean_dist(&nn.ba_d2))
}

/// F-score at threshold `tau` (Tatarchenko et al., "What do single-view 3D reconstruction
/// networks learn?", CVPR 2019): precision is the share of predicted points within `tau` of the
/// ground truth, recall the share of ground-truth points within `tau` of the prediction, and
/// F = 2PR / (P + R) (0 when both are 0). Distances are plain Euclidean, `<= tau` counts.
pub fn fscore(gt: &[Point], pred: &[Point], tau: f32) -> Result<f64, PointError> {
    Ok(fscores(&nn_pairs(gt, pred)?, &[tau])[0])
}

/// F-scores at several thresholds from one nearest-neighbour pass.
fn fscores(nn: &crate::loss::chamfer::NnPairs, taus: &[f32]) -> Vec<f64> {
    taus.iter()
        .map(|&tau| {
            let t2 = tau * tau;
            let share = |d2: &[f32]| {
                d2.iter().filter(|&&d| d <= t2).count() as f64 / d2.len().max(1) as f64
            };
            let (recall, precision) = (share(&nn.ab_d2), share(&nn.ba_d2));
            if precision + recall > 0.0 {
                2.0 * precision * recall / (precision + recall)
            } else {
                0.0
            }
        })
        .collect()
}

/// The thresholds of [`CloudMetrics`]' F-scores, as fractions of the unit box's side.
pub const FSCORE_TAUS: [f32; 2] = [0.01, 0.02];

/// Which EMD solver [`emd_x100`] uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EmdSolver {
    /// The certified auction (bounded memory, any size).
    Auction(AuctionOptions),
    /// The exact Hungarian (O(n³); practical to a few thousand points).
    Exact,
}

impl Default for EmdSolver {
    fn default() -> Self {
        EmdSolver::Auction(AuctionOptions::default())
    }
}

/// EMD metric ×100: mean distance of the bijection between two equal-size clouds.
pub fn emd_x100(gt: &[Point], pred: &[Point], solver: &EmdSolver) -> Result<f64, PointError> {
    let mean = match solver {
        EmdSolver::Auction(o) => emd_auction(gt, pred, o)?.mean(),
        EmdSolver::Exact => emd_exact(gt, pred)?.mean(),
    };
    Ok(100.0 * mean)
}

/// A rigid motion `p ↦ R p + t` (f64).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidTransform {
    /// Rotation, row-major.
    pub rotation: [[f64; 3]; 3],
    /// Translation.
    pub translation: [f64; 3],
}

impl Default for RigidTransform {
    fn default() -> Self {
        RigidTransform {
            rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            translation: [0.0; 3],
        }
    }
}

impl RigidTransform {
    /// `R p + t` in f64.
    #[inline]
    pub fn apply64(&self, p: [f64; 3]) -> [f64; 3] {
        let r = &self.rotation;
        [0, 1, 2].map(|i| r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2] + self.translation[i])
    }

    /// `R p + t`, rounded to f32.
    #[inline]
    pub fn apply(&self, p: &Point) -> Point {
        self.apply64([p[0] as f64, p[1] as f64, p[2] as f64]).map(|x| x as f32)
    }

    /// Applies the motion to every point.
    pub fn apply_all(&self, pts: &[Point]) -> Vec<Point> {
        pts.iter().map(|p| self.apply(p)).collect()
    }
}

/// Eigen-decomposition of a symmetric 4×4 matrix by cyclic Jacobi rotations.
/// Returns the eigenvalues and the eigenvectors as the columns of the second matrix.
#[allow(clippy::needless_range_loop)]
pub fn jacobi_eigen_sym4(mut a: [[f64; 4]; 4]) -> ([f64; 4], [[f64; 4]; 4]) {
    let mut v = [[0.0f64; 4]; 4];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    let norm2: f64 = a.iter().flatten().map(|x| x * x).sum();
    for _sweep in 0..64 {
        let off: f64 = (0..4)
            .flat_map(|p| (p + 1..4).map(move |q| (p, q)))
            .map(|(p, q)| a[p][q] * a[p][q])
            .sum();
        if off <= 1e-32 * norm2 || off == 0.0 {
            break;
        }
        for p in 0..4 {
            for q in p + 1..4 {
                if a[p][q] == 0.0 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for row in a.iter_mut() {
                    let (akp, akq) = (row[p], row[q]);
                    row[p] = c * akp - s * akq;
                    row[q] = s * akp + c * akq;
                }
                for k in 0..4 {
                    let (apk, aqk) = (a[p][k], a[q][k]);
                    a[p][k] = c * apk - s * aqk;
                    a[q][k] = s * apk + c * aqk;
                }
                for row in v.iter_mut() {
                    let (vkp, vkq) = (row[p], row[q]);
                    row[p] = c * vkp - s * vkq;
                    row[q] = s * vkp + c * vkq;
                }
            }
        }
    }
    ([a[0][0], a[1][1], a[2][2], a[3][3]], v)
}

/// Least-squares rigid motion taking `src[i]` onto `dst[i]` (Horn 1987, unit quaternions):
/// the rotation is the eigenvector of the largest eigenvalue of Horn's 4×4 matrix built from the
/// cross-covariance, so it is always proper (det +1), like Kabsch with the reflection fix.
pub fn best_fit_transform(
    src: &[[f64; 3]],
    dst: &[[f64; 3]],
) -> Result<RigidTransform, PointError> {
    if src.is_empty() {
        return Err(PointError::Empty { what: "best_fit_transform src" });
    }
    if src.len() != dst.len() {
        return Err(PointError::SizeMismatch {
            what: "best_fit_transform dst",
            expected: src.len(),
            got: dst.len(),
        });
    }
    let n = src.len() as f64;
    let mut cs = [0.0f64; 3];
    let mut cd = [0.0f64; 3];
    for (p, q) in src.iter().zip(dst) {
        for a in 0..3 {
            cs[a] += p[a];
            cd[a] += q[a];
        }
    }
    cs = cs.map(|x| x / n);
    cd = cd.map(|x| x / n);
    let mut s = [[0.0f64; 3]; 3];
    for (p, q) in src.iter().zip(dst) {
        let pc = [p[0] - cs[0], p[1] - cs[1], p[2] - cs[2]];
        let qc = [q[0] - cd[0], q[1] - cd[1], q[2] - cd[2]];
        for i in 0..3 {
            for j in 0..3 {
                s[i][j] += pc[i] * qc[j];
            }
        }
    }
    let [[sxx, sxy, sxz], [syx, syy, syz], [szx, szy, szz]] = s;
    let nmat = [
        [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
        [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
        [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
        [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
    ];
    let (vals, vecs) = jacobi_eigen_sym4(nmat);
    let mut best = 0;
    for i in 1..4 {
        if vals[i] > vals[best] {
            best = i;
        }
    }
    let mut q = [vecs[0][best], vecs[1][best], vecs[2][best], vecs[3][best]];
    let qn = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    q = q.map(|x| x / qn);
    let [w, x, y, z] = q;
    let rotation = [
        [w * w + x * x - y * y - z * z, 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
        [2.0 * (x * y + w * z), w * w - x * x + y * y - z * z, 2.0 * (y * z - w * x)],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), w * w - x * x - y * y + z * z],
    ];
    let rc =
        [0, 1, 2].map(|i| rotation[i][0] * cs[0] + rotation[i][1] * cs[1] + rotation[i][2] * cs[2]);
    Ok(RigidTransform { rotation, translation: [cd[0] - rc[0], cd[1] - rc[1], cd[2] - rc[2]] })
}

/// ICP stopping rule (3D-LMNet `metrics.py` calls `icp(..., tolerance=1e-10, max_iterations=1000)`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpOptions {
    /// Upper bound on iterations.
    pub max_iterations: usize,
    /// Stop when the mean nearest-neighbour distance changes by less than this.
    pub tolerance: f64,
}

impl Default for IcpOptions {
    fn default() -> Self {
        IcpOptions { max_iterations: 1000, tolerance: 1e-10 }
    }
}

/// What [`icp`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct IcpResult {
    /// The motion taking `source` onto `target`.
    pub transform: RigidTransform,
    /// Iterations run.
    pub iterations: usize,
    /// Mean nearest-neighbour distance at the last iteration (before its update).
    pub mean_error: f64,
}

/// Point-to-point ICP taking `source` onto `target`, the loop of 3D-LMNet's `utils/icp.py`: per
/// iteration, nearest neighbours source→target, best-fit motion, apply; stop when the mean
/// distance changes by less than `tolerance`; the result is the best fit from the original source
/// to its final position. (Clouds may differ in size.)
pub fn icp(source: &[Point], target: &[Point], opts: &IcpOptions) -> Result<IcpResult, PointError> {
    check_cloud(source, "icp source")?;
    let index = NnIndex::new(target)?;
    let orig: Vec<[f64; 3]> = source.iter().map(|p| p.map(|x| x as f64)).collect();
    let mut src = orig.clone();
    let mut matched = vec![[0.0f64; 3]; src.len()];
    let mut prev_error = 0.0f64;
    let mut mean_error = 0.0f64;
    let mut iterations = 0;
    for it in 0..opts.max_iterations.max(1) {
        iterations = it + 1;
        let mut sum = 0.0f64;
        for (s, m) in src.iter().zip(matched.iter_mut()) {
            let q = [s[0] as f32, s[1] as f32, s[2] as f32];
            let (j, _) = index.nearest(&q);
            let t = target[j as usize];
            *m = t.map(|x| x as f64);
            sum += ((s[0] - m[0]).powi(2) + (s[1] - m[1]).powi(2) + (s[2] - m[2]).powi(2)).sqrt();
        }
        let t = best_fit_transform(&src, &matched)?;
        for s in src.iter_mut() {
            *s = t.apply64(*s);
        }
        mean_error = sum / src.len() as f64;
        if (prev_error - mean_error).abs() < opts.tolerance {
            break;
        }
        prev_error = mean_error;
    }
    let transform = best_fit_transform(&orig, &src)?;
    Ok(IcpResult { transform, iterations, mean_error })
}

/// `pred` moved onto `gt` by [`icp`] (the geometrically consistent alignment).
pub fn icp_align(
    gt: &[Point],
    pred: &[Point],
    opts: &IcpOptions,
) -> Result<Vec<Point>, PointError> {
    Ok(icp(pred, gt, opts)?.transform.apply_all(pred))
}

/// 3D-LMNet's literal use (`metrics.py`): `T = icp(gt, pred)` (gt onto pred), then
/// `pred @ T[:3,:3] − T[:3,3]`, i.e. `Rᵀ p − t`. That is the inverse motion only when `t = 0`
/// (the exact inverse is `Rᵀ (p − t)`); kept for reproducing their numbers.
pub fn icp_align_3dlmnet_literal(
    gt: &[Point],
    pred: &[Point],
    opts: &IcpOptions,
) -> Result<Vec<Point>, PointError> {
    let t = icp(gt, pred, opts)?.transform;
    let r = t.rotation;
    Ok(pred
        .iter()
        .map(|p| {
            let p = p.map(|x| x as f64);
            [0, 1, 2].map(|j| {
                (p[0] * r[0][j] + p[1] * r[1][j] + p[2] * r[2][j] - t.translation[j]) as f32
            })
        })
        .collect())
}

/// ICP choice for [`evaluate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum IcpMode {
    /// Proper alignment of the prediction onto the GT ([`icp_align`]).
    Align(IcpOptions),
    /// 3D-LMNet's literal formula ([`icp_align_3dlmnet_literal`]).
    Lmnet3dLiteral(IcpOptions),
}

/// How [`evaluate`] computes the metrics of one cloud pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvalOptions {
    /// Renormalise both clouds into the unit box first (3D-LMNet `scale()`; default on).
    pub renormalise: bool,
    /// ICP alignment of the prediction after renormalising (default off: DensePCR's use unknown).
    pub icp: Option<IcpMode>,
    /// EMD solver; `None` skips the EMD (reported as NaN).
    pub emd: Option<EmdSolver>,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions { renormalise: true, icp: None, emd: Some(EmdSolver::default()) }
    }
}

/// The metrics of one cloud pair.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CloudMetrics {
    /// Chamfer ×100 (non-squared).
    pub chamfer_x100: f64,
    /// EMD ×100 per point (NaN when not computed).
    pub emd_x100: f64,
    /// F-score at τ = 1 % of the unit box's side (F@1%).
    #[serde(default)]
    pub f1: f64,
    /// F-score at τ = 2 % (F@2%).
    #[serde(default)]
    pub f2: f64,
}

/// Renormalise → (ICP) → Chamfer ×100 and EMD ×100 for one GT / prediction pair.
pub fn evaluate(
    gt: &[Point],
    pred: &[Point],
    opts: &EvalOptions,
) -> Result<CloudMetrics, PointError> {
    let (g, p) = if opts.renormalise {
        (renormalise_unit_box(gt)?, renormalise_unit_box(pred)?)
    } else {
        check_cloud(gt, "evaluate gt")?;
        check_cloud(pred, "evaluate pred")?;
        (gt.to_vec(), pred.to_vec())
    };
    let p = match &opts.icp {
        None => p,
        Some(IcpMode::Align(o)) => icp_align(&g, &p, o)?,
        Some(IcpMode::Lmnet3dLiteral(o)) => icp_align_3dlmnet_literal(&g, &p, o)?,
    };
    // One nearest-neighbour pass serves the Chamfer and both F-scores.
    let nn = nn_pairs(&g, &p)?;
    let chamfer_x100 = chamfer_x100_of(&nn);
    let [f1, f2] = <[f64; 2]>::try_from(fscores(&nn, &FSCORE_TAUS)).unwrap_or([f64::NAN; 2]);
    let emd_x100 = match &opts.emd {
        None => f64::NAN,
        Some(s) => emd_x100(&g, &p, s)?,
    };
    Ok(CloudMetrics { chamfer_x100, emd_x100, f1, f2 })
}

/// Mean metrics over a set of clouds.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct MeanMetrics {
    /// Clouds averaged.
    pub count: usize,
    /// Mean Chamfer ×100.
    pub chamfer_x100: f64,
    /// Mean EMD ×100.
    pub emd_x100: f64,
    /// Mean F@1%.
    #[serde(default)]
    pub f1: f64,
    /// Mean F@2%.
    #[serde(default)]
    pub f2: f64,
}

/// Per-category means of per-cloud metrics (categories sorted by name).
pub fn per_category_means<'a, I>(records: I) -> BTreeMap<String, MeanMetrics>
where
    I: IntoIterator<Item = (&'a str, CloudMetrics)>,
{
    let mut sums: BTreeMap<String, (usize, [f64; 4])> = BTreeMap::new();
    for (cat, m) in records {
        let e = sums.entry(cat.to_string()).or_insert((0, [0.0; 4]));
        e.0 += 1;
        for (s, v) in e.1.iter_mut().zip([m.chamfer_x100, m.emd_x100, m.f1, m.f2]) {
            *s += v;
        }
    }
    sums.into_iter()
        .map(|(k, (c, [cd, emd, f1, f2]))| {
            let n = c as f64;
            (
                k,
                MeanMetrics {
                    count: c,
                    chamfer_x100: cd / n,
                    emd_x100: emd / n,
                    f1: f1 / n,
                    f2: f2 / n,
                },
            )
        })
        .collect()
}

/// The unweighted mean over categories (the "mean" row of the papers' tables); `count` is the
/// total number of clouds.
pub fn mean_over_categories(per_cat: &BTreeMap<String, MeanMetrics>) -> MeanMetrics {
    let k = per_cat.len();
    if k == 0 {
        return MeanMetrics::default();
    }
    let mean = |f: fn(&MeanMetrics) -> f64| per_cat.values().map(f).sum::<f64>() / k as f64;
    MeanMetrics {
        count: per_cat.values().map(|m| m.count).sum(),
        chamfer_x100: mean(|m| m.chamfer_x100),
        emd_x100: mean(|m| m.emd_x100),
        f1: mean(|m| m.f1),
        f2: mean(|m| m.f2),
    }
}

/// p-th percentile (0..=100) by nearest rank; `None` when empty. Latency reports and loss-curve
/// smoothing both use it.
pub fn percentile(values: &[f64], p: f64) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let rank = ((p / 100.0) * v.len() as f64).ceil() as usize;
    Some(v[rank.clamp(1, v.len()) - 1])
}
