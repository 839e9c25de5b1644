//! Farthest point sampling with the semantics of PointNet++'s `tf_sampling_g.cu` (and the torch
//! reference `farthest_point_sample`): start at index 0; keep, per point, the running minimum of the
//! squared distance `(dx*dx + dy*dy) + dz*dz` (f32, no FMA) to the points chosen so far (initial
//! 1e38); pick the arg-max, ties going to the **first** index. Exact greedy, O(N·m).

use crate::Point;
use crate::error::{PointError, check_finite, check_u32_len};

const LANES: usize = 8;

fn validate(xyz: &[Point], m: usize) -> Result<(), PointError> {
    if xyz.is_empty() && m > 0 {
        return Err(PointError::Empty { what: "farthest_point_sample xyz" });
    }
    check_u32_len(xyz, "farthest_point_sample xyz")?;
    check_finite(xyz, "farthest_point_sample xyz")
}

/// Exact FPS: `m` indices into `xyz`, the first being 0. With `m > N` the tail repeats index 0
/// (all running minima are 0 by then), as the torch reference and the CUDA kernel do.
pub fn farthest_point_sample(xyz: &[Point], m: usize) -> Result<Vec<u32>, PointError> {
    validate(xyz, m)?;
    if m == 0 {
        return Ok(Vec::new());
    }
    let n = xyz.len();
    let xs: Vec<f32> = xyz.iter().map(|p| p[0]).collect();
    let ys: Vec<f32> = xyz.iter().map(|p| p[1]).collect();
    let zs: Vec<f32> = xyz.iter().map(|p| p[2]).collect();
    let mut dist = vec![1e38_f32; n];
    let mut out = Vec::with_capacity(m);
    let mut cur = 0usize;
    out.push(0u32);
    for _ in 1..m {
        let (cx, cy, cz) = (xs[cur], ys[cur], zs[cur]);
        // Pass 1: running minima (element-wise: vectorises).
        for (((d, &x), &y), &z) in dist.iter_mut().zip(&xs).zip(&ys).zip(&zs) {
            let dx = x - cx;
            let dy = y - cy;
            let dz = z - cz;
            let nd = dx * dx + dy * dy + dz * dz;
            *d = if nd < *d { nd } else { *d };
        }
        // Their maximum, in LANES independent lanes (vectorises without fast-math).
        let mut lane_max = [-1.0_f32; LANES];
        let mut dc = dist.chunks_exact(LANES);
        for ds in &mut dc {
            for l in 0..LANES {
                lane_max[l] = if ds[l] > lane_max[l] { ds[l] } else { lane_max[l] };
            }
        }
        let mut best = lane_max.iter().copied().fold(-1.0_f32, |a, b| if b > a { b } else { a });
        for &d in dc.remainder() {
            best = if d > best { d } else { best };
        }
        // Pass 2: the first index holding the maximum (ties to the first, like argmax), chunked.
        let mut found = 0usize;
        for (c, chunk) in dist.chunks(4 * LANES).enumerate() {
            if chunk.iter().fold(false, |acc, &d| acc | (d == best)) {
                found = c * 4 * LANES + chunk.iter().position(|&d| d == best).unwrap_or(0);
                break;
            }
        }
        cur = found;
        out.push(found as u32);
    }
    Ok(out)
}

/// Brute-force reference: the torch loop transcribed (`dist = min(dist, d); cur = argmax(dist)`).
pub fn farthest_point_sample_brute_force(xyz: &[Point], m: usize) -> Result<Vec<u32>, PointError> {
    validate(xyz, m)?;
    if m == 0 {
        return Ok(Vec::new());
    }
    let mut dist = vec![1e38_f32; xyz.len()];
    let mut out = vec![0u32];
    let mut cur = 0usize;
    for _ in 1..m {
        let c = xyz[cur];
        for (dd, p) in dist.iter_mut().zip(xyz) {
            let d = (p[0] - c[0]) * (p[0] - c[0])
                + (p[1] - c[1]) * (p[1] - c[1])
                + (p[2] - c[2]) * (p[2] - c[2]);
            *dd = dd.min(d);
        }
        let mut best = 0usize;
        for (i, &d) in dist.iter().enumerate() {
            if d > dist[best] {
                best = i;
            }
        }
        cur = best;
        out.push(best as u32);
    }
    Ok(out)
}
