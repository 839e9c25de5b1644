//! `query_ball_point` with the exact semantics of PointNet++'s CUDA kernel (`tf_grouping_g.cu`).
//!
//! For each centre: the first `nsample` points **in index order** whose distance
//! `d = max(sqrtf(dx*dx + dy*dy + dz*dz), 1e-20f)` is **strictly** below `radius` (f32, non-squared,
//! `dx = centre - point`, summed left to right without FMA). All slots are pre-filled with the first
//! hit, so a short ball repeats its first hit; `count = min(hits, nsample)`. A centre with no hit
//! gets all-zero indices and count 0 (the TF op leaves zeros there too).
//!
//! The fast path buckets the points on a uniform grid with cells a hair larger than `radius`
//! (counting sort, so each cell lists its points in index order), so a ball only touches the
//! 3×3×3 cells around its centre. Centres are visited cell by cell; the centres of one cell share
//! one gathered candidate list, sorted by index once, and each scans it in index order with the
//! very same f32 expression as the brute force ([`cuda_ball_hit`]), stopping at its k-th hit: the
//! brute force's loop over a superset of the centre's hits, so exactly its result. When a
//! neighbourhood holds more than 512 candidates (dense clouds, huge radii), each centre instead
//! scans the cells in index order and stops at the current k-th smallest hit, so a dense ball (all
//! points within `radius`) costs O(k) per centre, not O(N).
//! Centres outside the grid (not points of the cloud) are handled one by one the same way.
//! Cost: O(N + M·candidates), no N×M work. The runs of centres (one cell's, or one outside
//! centre) are spread over the threads, each centre computed exactly as on one.

use rayon::prelude::*;

use crate::Point;
use crate::error::{PointError, check_finite, check_u32_len};

/// The output of a ball query for one cloud.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BallQuery {
    /// Slots per centre (`nsample`).
    pub nsample: usize,
    /// `centres.len() × nsample`, row-major: row `i` holds centre `i`'s indices into `xyz`.
    pub idx: Vec<u32>,
    /// `min(hits, nsample)` per centre (the CUDA `pts_cnt`).
    pub count: Vec<u32>,
}

impl BallQuery {
    /// The `nsample` indices of centre `i`.
    pub fn row(&self, i: usize) -> &[u32] {
        &self.idx[i * self.nsample..(i + 1) * self.nsample]
    }
}

/// The CUDA hit test, verbatim in f32: `max(sqrtf(dx*dx+dy*dy+dz*dz), 1e-20f) < radius`.
#[inline(always)]
pub fn cuda_ball_hit(centre: &Point, p: &Point, radius: f32) -> bool {
    let dx = centre[0] - p[0];
    let dy = centre[1] - p[1];
    let dz = centre[2] - p[2];
    let d = (dx * dx + dy * dy + dz * dz).sqrt().max(1e-20_f32);
    d < radius
}

fn validate(
    xyz: &[Point],
    centres: &[Point],
    radius: f32,
    nsample: usize,
) -> Result<(), PointError> {
    if nsample == 0 {
        return Err(PointError::InvalidParameter {
            name: "nsample",
            reason: "must be at least 1".into(),
        });
    }
    if radius.is_nan() {
        return Err(PointError::InvalidParameter { name: "radius", reason: "is NaN".into() });
    }
    if xyz.is_empty() && !centres.is_empty() {
        return Err(PointError::Empty { what: "ball_query xyz" });
    }
    check_u32_len(xyz, "ball_query xyz")?;
    check_finite(xyz, "ball_query xyz")?;
    check_finite(centres, "ball_query centres")
}

/// Writes one centre's slots from its sorted hit list.
#[inline]
fn emit(hits: &[u32], idx: &mut [u32]) {
    let first = hits.first().copied().unwrap_or(0);
    idx.fill(first);
    idx[..hits.len()].copy_from_slice(hits);
}

/// Brute-force reference: a literal transcription of the CUDA loop, O(N·M).
pub fn ball_query_brute_force(
    xyz: &[Point],
    centres: &[Point],
    radius: f32,
    nsample: usize,
) -> Result<BallQuery, PointError> {
    validate(xyz, centres, radius, nsample)?;
    let mut idx = vec![0u32; centres.len() * nsample];
    let mut count = vec![0u32; centres.len()];
    let mut hits = Vec::with_capacity(nsample);
    for (j, c) in centres.iter().enumerate() {
        hits.clear();
        for (k, p) in xyz.iter().enumerate() {
            if hits.len() == nsample {
                break;
            }
            if cuda_ball_hit(c, p, radius) {
                hits.push(k as u32);
            }
        }
        emit(&hits, &mut idx[j * nsample..(j + 1) * nsample]);
        count[j] = hits.len() as u32;
    }
    Ok(BallQuery { nsample, idx, count })
}

/// Uniform grid over `xyz`, points bucketed per cell in index order.
struct Grid {
    min: [f64; 3],
    inv_h: f64,
    dims: [usize; 3],
    /// `starts[c]..starts[c+1]` is cell `c`'s range in `pts`/`ids`.
    starts: Vec<u32>,
    pts: Vec<Point>,
    ids: Vec<u32>,
}

impl Grid {
    fn new(xyz: &[Point], radius: f32) -> Grid {
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for p in xyz {
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        let min = [lo[0] as f64, lo[1] as f64, lo[2] as f64];
        let extent = [hi[0] as f64 - min[0], hi[1] as f64 - min[1], hi[2] as f64 - min[2]];
        // A hit has |centre_a - p_a| <= d_true <= d_f32·(1 + 4e-7) < r·(1 + 4e-7): with cells of side
        // h = r·(1 + 1e-4) (or larger) the floor()ed cell coordinates of centre and hit differ by at
        // most 1 on every axis, with a margin far above f64 rounding.
        let h = radius as f64 * (1.0 + 1e-4);
        let mut inv_h = if h.is_finite() { 1.0 / h } else { 0.0 };
        let max_cells = (2 * xyz.len()).max(64) as f64;
        let dims_for = |inv_h: f64| extent.map(|e| (e * inv_h).floor() + 1.0);
        let mut d = dims_for(inv_h);
        while d[0] * d[1] * d[2] > max_cells {
            // Coarser cells (still >= r) until the cell table is O(N).
            inv_h *= (max_cells / (d[0] * d[1] * d[2])).cbrt() * 0.999;
            d = dims_for(inv_h);
        }
        let dims = [d[0] as usize, d[1] as usize, d[2] as usize];
        let ncell = dims[0] * dims[1] * dims[2];
        let mut grid = Grid {
            min,
            inv_h,
            dims,
            starts: vec![0u32; ncell + 1],
            pts: Vec::new(),
            ids: Vec::new(),
        };
        let cell_of: Vec<u32> = xyz
            .iter()
            .map(|p| {
                let c = [0, 1, 2].map(|a| (grid.coord(p[a], a).max(0) as usize).min(dims[a] - 1));
                ((c[2] * dims[1] + c[1]) * dims[0] + c[0]) as u32
            })
            .collect();
        for &c in &cell_of {
            grid.starts[c as usize + 1] += 1;
        }
        for c in 0..ncell {
            grid.starts[c + 1] += grid.starts[c];
        }
        let mut fill: Vec<u32> = grid.starts[..ncell].to_vec();
        grid.pts = vec![[0.0; 3]; xyz.len()];
        grid.ids = vec![0; xyz.len()];
        // Stable counting sort: each cell lists its points in increasing index.
        for (i, (&c, p)) in cell_of.iter().zip(xyz).enumerate() {
            let slot = fill[c as usize] as usize;
            fill[c as usize] += 1;
            grid.pts[slot] = *p;
            grid.ids[slot] = i as u32;
        }
        grid
    }

    /// The cell of a point lying inside the grid (all three cell coordinates in range), if any.
    #[inline]
    fn inside_cell(&self, p: &Point) -> Option<usize> {
        let mut c = [0usize; 3];
        for a in 0..3 {
            let v = self.coord(p[a], a);
            if v < 0 || v >= self.dims[a] as i64 {
                return None;
            }
            c[a] = v as usize;
        }
        Some((c[2] * self.dims[1] + c[1]) * self.dims[0] + c[0])
    }

    /// The ids of the points in the 3×3×3 cells around `cell`, sorted (index order).
    fn gather(&self, cell: usize, cand: &mut Vec<u32>) {
        let [nx, ny, nz] = self.dims;
        let (x, y, z) = (cell % nx, (cell / nx) % ny, cell / (nx * ny));
        cand.clear();
        for zz in z.saturating_sub(1)..=(z + 1).min(nz - 1) {
            for yy in y.saturating_sub(1)..=(y + 1).min(ny - 1) {
                let row = (zz * ny + yy) * nx;
                let (x0, x1) = (x.saturating_sub(1), (x + 1).min(nx - 1));
                // Cells x0..=x1 of one row are contiguous in the bucket arrays.
                let (s, e) = (self.starts[row + x0] as usize, self.starts[row + x1 + 1] as usize);
                cand.extend_from_slice(&self.ids[s..e]);
            }
        }
        // One sort per cell, shared by its centres: each then scans in index order and stops at
        // its k-th hit, exactly the brute force's loop over a superset of its hits. (A dense
        // neighbourhood is not sorted: its centres take the per-cell scan instead.)
        if cand.len() <= DENSE_CANDIDATES {
            cand.sort_unstable();
        }
    }

    /// Centre indices grouped by the grid cell they fall in (counting sort), with that cell, or
    /// `None` for a centre outside the grid (those come last, one run each).
    fn visit_order(&self, centres: &[Point]) -> (Vec<u32>, Vec<Option<usize>>) {
        let ncell = self.starts.len() - 1;
        let cell: Vec<Option<usize>> = centres.iter().map(|p| self.inside_cell(p)).collect();
        let slot = |c: Option<usize>| c.unwrap_or(ncell);
        let mut start = vec![0u32; ncell + 2];
        for &c in &cell {
            start[slot(c) + 1] += 1;
        }
        for c in 0..=ncell {
            start[c + 1] += start[c];
        }
        let mut order = vec![0u32; centres.len()];
        let mut cells = vec![None; centres.len()];
        for (j, &c) in cell.iter().enumerate() {
            let at = &mut start[slot(c)];
            order[*at as usize] = j as u32;
            cells[*at as usize] = c;
            *at += 1;
        }
        (order, cells)
    }

    #[inline(always)]
    fn coord(&self, v: f32, a: usize) -> i64 {
        // floor() by hand: f64::floor is a libm call on baseline x86-64 (no SSE4.1).
        let t = (v as f64 - self.min[a]) * self.inv_h;
        let i = t as i64;
        if (i as f64) > t { i - 1 } else { i }
    }

    /// Scans one cell for hits below the current limit; `best` is sorted, at most `k` long.
    #[inline(always)]
    fn scan_cell(
        &self,
        cell: usize,
        c: &Point,
        radius: f32,
        k: usize,
        best: &mut [u32],
        len: &mut usize,
    ) {
        let (s, e) = (self.starts[cell] as usize, self.starts[cell + 1] as usize);
        let mut limit = if *len == k { best[k - 1] } else { u32::MAX };
        for (p, &id) in self.pts[s..e].iter().zip(&self.ids[s..e]) {
            if id >= limit {
                break; // the cell is in index order: nothing further can enter the k smallest
            }
            if cuda_ball_hit(c, p, radius) {
                let mut pos = if *len < k { *len } else { k - 1 };
                while pos > 0 && best[pos - 1] > id {
                    best[pos] = best[pos - 1];
                    pos -= 1;
                }
                best[pos] = id;
                if *len < k {
                    *len += 1;
                }
                if *len == k {
                    limit = best[k - 1];
                }
            }
        }
    }

    fn query(&self, c: &Point, radius: f32, k: usize, best: &mut [u32]) -> usize {
        let cc = [self.coord(c[0], 0), self.coord(c[1], 1), self.coord(c[2], 2)];
        let mut lo = [0usize; 3];
        let mut hi = [0usize; 3];
        for a in 0..3 {
            let l = (cc[a] - 1).max(0);
            let h = (cc[a] + 1).min(self.dims[a] as i64 - 1);
            if l > h {
                return 0; // the centre's neighbourhood misses the grid: no point can be within r
            }
            lo[a] = l as usize;
            hi[a] = h as usize;
        }
        let cell_id = |x: usize, y: usize, z: usize| (z * self.dims[1] + y) * self.dims[0] + x;
        let mut len = 0usize;
        // The centre's own cell first (most hits, so the limit tightens early), then the rest.
        let own = if (0..3).all(|a| cc[a] >= 0 && cc[a] < self.dims[a] as i64) {
            let own = cell_id(cc[0] as usize, cc[1] as usize, cc[2] as usize);
            self.scan_cell(own, c, radius, k, best, &mut len);
            Some(own)
        } else {
            None
        };
        for z in lo[2]..=hi[2] {
            for y in lo[1]..=hi[1] {
                for x in lo[0]..=hi[0] {
                    let id = cell_id(x, y, z);
                    if Some(id) != own {
                        self.scan_cell(id, c, radius, k, best, &mut len);
                    }
                }
            }
        }
        len
    }
}

/// Candidates of one cell neighbourhood in index order, coordinates split per axis so the hit
/// test vectorises.
#[derive(Default)]
struct Candidates {
    ids: Vec<u32>,
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    out: Vec<u32>,
}

impl Candidates {
    fn load(&mut self, xyz: &[Point]) {
        for (axis, v) in [&mut self.x, &mut self.y, &mut self.z].into_iter().enumerate() {
            v.clear();
            v.extend(self.ids.iter().map(|&id| xyz[id as usize][axis]));
        }
        if self.out.len() <= self.ids.len() {
            self.out.resize(self.ids.len() + 1, 0);
        }
    }

    /// The first `k` hits (in index order) of centre `c`: candidates tested branch-free
    /// (vectorised) 8 at a time and the hits compacted in order, stopping after the chunk that
    /// reaches `k` (index order puts a full ball's k-th hit about halfway down the list).
    #[inline]
    fn scan(&mut self, c: &Point, radius: f32, k: usize, best: &mut [u32]) -> usize {
        const CHUNK: usize = 8;
        let mut len = 0usize;
        let n = self.ids.len();
        let mut at = 0usize;
        while at < n && len < k {
            let end = (at + CHUNK).min(n);
            let mut hit = [false; CHUNK];
            for (((h, &x), &y), &z) in
                hit.iter_mut().zip(&self.x[at..end]).zip(&self.y[at..end]).zip(&self.z[at..end])
            {
                *h = cuda_ball_hit(c, &[x, y, z], radius);
            }
            for (&id, &h) in self.ids[at..end].iter().zip(&hit) {
                self.out[len] = id;
                len += h as usize;
            }
            at = end;
        }
        let len = len.min(k);
        best[..len].copy_from_slice(&self.out[..len]);
        len
    }
}

/// Centres `order[start..end]`, all in one grid cell (`Some`) or one centre outside the grid.
type Run = (usize, usize, Option<usize>);

/// Above this many candidates per cell neighbourhood the per-centre scan with early termination
/// (cells in index order, stop at the k-th smallest hit) is used instead: dense balls stay O(k).
const DENSE_CANDIDATES: usize = 512;

/// Ball query with the CUDA semantics (see the module doc), on a uniform grid.
///
/// `xyz`: the cloud searched; `centres`: the query centres (need not be points of `xyz`).
/// Returns `centres.len() × nsample` indices and the counts. Errors: `nsample == 0`, NaN radius,
/// empty `xyz` with centres to query, non-finite coordinates, more than `u32::MAX` points.
pub fn ball_query(
    xyz: &[Point],
    centres: &[Point],
    radius: f32,
    nsample: usize,
) -> Result<BallQuery, PointError> {
    validate(xyz, centres, radius, nsample)?;
    let mut idx = vec![0u32; centres.len() * nsample];
    let mut count = vec![0u32; centres.len()];
    // d >= 1e-20 always, so a radius <= 1e-20 admits nothing.
    if centres.is_empty() || radius <= 1e-20 {
        return Ok(BallQuery { nsample, idx, count });
    }
    let grid = Grid::new(xyz, radius);
    // Centres inside the grid, grouped by cell: the centres of one cell share one candidate list
    // (the points of the 27 cells around it). Centres outside the grid go one by one.
    let (order, cells) = grid.visit_order(centres);
    let mut runs: Vec<Run> = Vec::new();
    let mut s = 0usize;
    while s < order.len() {
        let cell = cells[s];
        let mut e = s + 1;
        if cell.is_some() {
            while e < order.len() && cells[e] == cell {
                e += 1;
            }
        }
        runs.push((s, e, cell));
        s = e;
    }
    // Runs in parallel, each writing its centres' rows in visit order; then one scatter to the
    // centres' own rows. Every centre's row is computed exactly as on one thread.
    let mut rows = vec![0u32; order.len() * nsample];
    let mut counts = vec![0u32; order.len()];
    let per_task = order.len().div_ceil(4 * rayon::current_num_threads().max(1)).max(256);
    let mut tasks: Vec<(&[Run], &mut [u32], &mut [u32])> = Vec::new();
    let (mut rest_runs, mut rest_rows, mut rest_counts) =
        (&runs[..], &mut rows[..], &mut counts[..]);
    while let Some(&(first, _, _)) = rest_runs.first() {
        let take = rest_runs
            .iter()
            .position(|&(_, e, _)| e - first >= per_task)
            .map_or(rest_runs.len(), |i| i + 1);
        let centres_in = rest_runs[take - 1].1 - first;
        let (r, rr) = rest_runs.split_at(take);
        let (o, ro) = std::mem::take(&mut rest_rows).split_at_mut(centres_in * nsample);
        let (c, rc) = std::mem::take(&mut rest_counts).split_at_mut(centres_in);
        tasks.push((r, o, c));
        (rest_runs, rest_rows, rest_counts) = (rr, ro, rc);
    }
    tasks.into_par_iter().for_each(|(runs, out, cnt)| {
        let base = runs.first().map_or(0, |r| r.0);
        let mut best = vec![0u32; nsample];
        let mut cand = Candidates::default();
        for &(s, e, cell) in runs {
            let dense = match cell {
                Some(cell) => {
                    grid.gather(cell, &mut cand.ids);
                    let dense = cand.ids.len() > DENSE_CANDIDATES;
                    if !dense {
                        cand.load(xyz);
                    }
                    dense
                }
                None => true,
            };
            for (pos, &j) in (s..e).zip(&order[s..e]) {
                let c = centres[j as usize];
                let len = if dense {
                    grid.query(&c, radius, nsample, &mut best)
                } else {
                    cand.scan(&c, radius, nsample, &mut best)
                };
                let at = pos - base;
                emit(&best[..len], &mut out[at * nsample..(at + 1) * nsample]);
                cnt[at] = len as u32;
            }
        }
    });
    for (pos, &j) in order.iter().enumerate() {
        let j = j as usize;
        idx[j * nsample..(j + 1) * nsample]
            .copy_from_slice(&rows[pos * nsample..(pos + 1) * nsample]);
        count[j] = counts[pos];
    }
    Ok(BallQuery { nsample, idx, count })
}
