//! Exact EMD between equal-size clouds: the optimal bijection under the Euclidean ground cost
//! (uniform masses), i.e. what POT's `ot.emd` computes and what 3D-LMNet's auction match
//! approximates.
//!
//! [`emd_exact`] is the Hungarian method in its shortest-augmenting-path form (Kuhn–Munkres with
//! potentials, as in Jonker–Volgenant's augmentation), after a row reduction that pre-assigns every
//! row whose cheapest column is still free. O(n³) worst case, exact up to f64 rounding. Costs are
//! `sqrt(Σ (p - q)²)` in f64 from the f32 coordinates. Memory: a dense f64 cost matrix (8·n² bytes)
//! up to [`DENSE_LIMIT`] points, beyond that costs are recomputed on the fly (O(n) memory, slower).
//!
//! [`emd_brute_force`] enumerates all permutations (n ≤ 9), as independent truth for tests.

use crate::Point;
use crate::error::{PointError, check_cloud};

/// Up to this many points the Hungarian keeps a dense f64 cost matrix (2048 → 32 MiB).
pub const DENSE_LIMIT: usize = 2048;

/// An optimal (or, for the auction, near-optimal) bijection.
#[derive(Debug, Clone, PartialEq)]
pub struct ExactEmd {
    /// `a[i] ↔ b[assignment[i]]`.
    pub assignment: Vec<u32>,
    /// `Σ_i |a_i − b_{assignment[i]}|` (f64).
    pub total: f64,
}

impl ExactEmd {
    /// Mean matched distance (the EMD per point; ×100 for the 3D-LMNet figure).
    pub fn mean(&self) -> f64 {
        self.total / self.assignment.len() as f64
    }
}

/// The ground cost used by the exact and auction solvers: Euclidean distance in f64.
#[inline(always)]
pub fn cost64(p: &Point, q: &Point) -> f64 {
    let dx = p[0] as f64 - q[0] as f64;
    let dy = p[1] as f64 - q[1] as f64;
    let dz = p[2] as f64 - q[2] as f64;
    (dx * dx + dy * dy + dz * dz).sqrt()
}

/// Total cost of a bijection.
pub fn assignment_cost(a: &[Point], b: &[Point], assignment: &[u32]) -> f64 {
    a.iter().zip(assignment).map(|(p, &j)| cost64(p, &b[j as usize])).sum()
}

pub(crate) fn check_pair(a: &[Point], b: &[Point], what: &'static str) -> Result<(), PointError> {
    check_cloud(a, what)?;
    check_cloud(b, what)?;
    if a.len() != b.len() {
        return Err(PointError::SizeMismatch {
            what: "EMD needs clouds of equal size",
            expected: a.len(),
            got: b.len(),
        });
    }
    Ok(())
}

/// Exact EMD (optimal bijection) by the Hungarian method. Errors: empty, non-finite or unequal clouds.
#[allow(clippy::needless_range_loop)]
pub fn emd_exact(a: &[Point], b: &[Point]) -> Result<ExactEmd, PointError> {
    check_pair(a, b, "emd_exact")?;
    let n = a.len();
    let dense: Vec<f64> = if n <= DENSE_LIMIT {
        let mut c = Vec::with_capacity(n * n);
        for p in a {
            c.extend(b.iter().map(|q| cost64(p, q)));
        }
        c
    } else {
        Vec::new()
    };
    // 1-based rows/columns as in the classic formulation; index 0 is the virtual source.
    let cost = |i: usize, j: usize| {
        if dense.is_empty() { cost64(&a[i - 1], &b[j - 1]) } else { dense[(i - 1) * n + (j - 1)] }
    };
    let mut u = vec![0.0f64; n + 1];
    let mut v = vec![0.0f64; n + 1];
    let mut p = vec![0usize; n + 1]; // p[j]: row matched to column j (0 = free)
    let mut way = vec![0usize; n + 1];
    let mut matched = vec![false; n + 1];
    // Row reduction: u_i = min_j c_ij (feasible with v = 0); take the argmin column if free (tight).
    for i in 1..=n {
        let (mut jm, mut cm) = (1usize, f64::INFINITY);
        for j in 1..=n {
            let c = cost(i, j);
            if c < cm {
                cm = c;
                jm = j;
            }
        }
        u[i] = cm;
        if p[jm] == 0 {
            p[jm] = i;
            matched[i] = true;
        }
    }
    let mut minv = vec![f64::INFINITY; n + 1];
    let mut used = vec![false; n + 1];
    for i in 1..=n {
        if matched[i] {
            continue;
        }
        p[0] = i;
        let mut j0 = 0usize;
        minv.fill(f64::INFINITY);
        used.fill(false);
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let mut delta = f64::INFINITY;
            let mut j1 = 0usize;
            let ui0 = u[i0];
            for j in 1..=n {
                if !used[j] {
                    let cur = cost(i0, j) - ui0 - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=n {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut assignment = vec![0u32; n];
    for j in 1..=n {
        assignment[p[j] - 1] = (j - 1) as u32;
    }
    let total = assignment_cost(a, b, &assignment);
    Ok(ExactEmd { assignment, total })
}

/// Largest n [`emd_brute_force`] accepts.
pub const BRUTE_FORCE_MAX: usize = 9;

/// Exact EMD by enumerating all n! bijections (Heap's algorithm); n ≤ [`BRUTE_FORCE_MAX`].
pub fn emd_brute_force(a: &[Point], b: &[Point]) -> Result<ExactEmd, PointError> {
    check_pair(a, b, "emd_brute_force")?;
    let n = a.len();
    if n > BRUTE_FORCE_MAX {
        return Err(PointError::TooLarge {
            what: "emd_brute_force n",
            got: n,
            max: BRUTE_FORCE_MAX,
        });
    }
    let mut perm: Vec<u32> = (0..n as u32).collect();
    let mut best = perm.clone();
    let mut best_cost = assignment_cost(a, b, &perm);
    let mut c = vec![0usize; n];
    let mut i = 1;
    while i < n {
        if c[i] < i {
            if i % 2 == 0 {
                perm.swap(0, i);
            } else {
                perm.swap(c[i], i);
            }
            let cost = assignment_cost(a, b, &perm);
            if cost < best_cost {
                best_cost = cost;
                best.copy_from_slice(&perm);
            }
            c[i] += 1;
            i = 1;
        } else {
            c[i] = 0;
            i += 1;
        }
    }
    Ok(ExactEmd { assignment: best, total: best_cost })
}
