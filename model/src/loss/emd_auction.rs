//! Evaluation EMD: Bertsekas' forward auction with ε-scaling, bids found on a k-d tree that carries
//! per-node minimum prices, and a **certified** optimality gap. Bounded memory: no n×n matrix,
//! costs computed on the fly; about 130 bytes per point (≈ 2 MiB at n = 16384).
//!
//! Minimisation form: person `i` (a point of `a`) bids for an object `j` (a point of `b`) of
//! (near-)minimal value `c_ij + p_j`, `c_ij = |a_i − b_j|`, and raises `p_j`. The search is a
//! branch-and-bound descent of a k-d tree over `b` whose nodes bound `c_ij + p_j` from below by
//! `dist(a_i, box) + min price in the node` (prices only rise; a bid updates one leaf-to-root
//! path), so it covers **all** objects, not a candidate list. Bids run on an f32 mirror of the tree
//! and stop as soon as the best found is within ε/2 of everything unexplored (pruning at
//! `second − ε/2`): the bidder takes an object within ε/2 of its best and sets its value to
//! `second − ε/2 + ε`, a raise of at least ε/2, which keeps ε-complementary slackness (ε-CS) and
//! guarantees progress. The Euclidean (W1) duals are degenerate along transport rays, where many
//! objects tie within ε; the early stop is what keeps a bid cheap there. Persons are served
//! last-in first-out (a displaced person bids again at once, while its neighbourhood is in cache).
//!
//! Small problems (`n ≤ dense_max_points`, 1024 by default: the coarse level of the evaluation)
//! skip the tree while f32 resolves ε: the f32 cost matrix (4 MiB at 1024) is built once, a bid is
//! one branch-free scan of a row for the exact best and second-best value (the standard auction
//! raise, `second − best + ε`), and the certificate's `u_i` is the row minimum scaled down by
//! `1 − 2⁻²⁰`, a rigorous lower bound on the f64 value (see [`F32_LOWER`]). Once prices spread, a
//! tree descent visits many leaves per bid; the row scan does a fixed 1024 adds, and is 2× faster
//! overall at n = 1024 (BENCHMARKS.md).
//!
//! After each ε phase, with the **exact** f64 search:
//!
//! - **upper bound** `UB = Σ_i c_{i,σ(i)}`, the cost of the bijection found;
//! - **lower bound** `LB = Σ_i u_i − Σ_j p_j` with `u_i = min_j (c_ij + p_j)`: `(u, −p)` is dual
//!   feasible for any prices, so `LB ≤ OPT` (weak duality) whatever the bids did; ε-CS makes
//!   `UB − LB ≤ n·ε`.
//!
//! The solver stops at the first phase with `UB − LB ≤ rel_gap · LB`, so the returned bijection is
//! **provably** within `rel_gap` of the exact EMD (up to f64 rounding in the sums). ε starts at
//! `eps0_factor ×` the mean nearest-neighbour distance and is divided by `eps_scale` per phase (by
//! less when the gap is already near the target, so the last phase does not overshoot).
//!
//! Measured (tests/emd_gap.rs, shape-like unit-box clouds): the actual gap to the exact optimum is
//! 20–50× below the certified one (e.g. 6e-4 actual vs 8.7e-3 certified at n = 16384).

use std::collections::VecDeque;

use crate::Point;
use crate::error::PointError;
use crate::loss::emd_exact::{check_pair, cost64};

/// Auction parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AuctionOptions {
    /// Stop when `(UB − LB) / LB ≤ rel_gap` (the certified relative gap to the exact EMD).
    pub rel_gap: f64,
    /// First ε as a multiple of the mean nearest-neighbour distance a→b.
    pub eps0_factor: f64,
    /// ε is divided by this after every phase (> 1).
    pub eps_scale: f64,
    /// Give up after this many phases (the result still carries its certified gap).
    pub max_phases: usize,
    /// Up to this many points the bids and certificates scan a dense f32 cost matrix
    /// (`n² × 4` bytes, 4 MiB at 1024) instead of descending the tree; 0 disables it.
    pub dense_max_points: usize,
}

impl Default for AuctionOptions {
    fn default() -> Self {
        AuctionOptions {
            rel_gap: 0.01,
            eps0_factor: 2.0,
            eps_scale: 6.0,
            max_phases: 40,
            dense_max_points: 1024,
        }
    }
}

/// An auction bijection with its certificate.
#[derive(Debug, Clone, PartialEq)]
pub struct AuctionEmd {
    /// `a[i] ↔ b[assignment[i]]`.
    pub assignment: Vec<u32>,
    /// `UB`: the total cost of the bijection.
    pub total: f64,
    /// `LB`: a lower bound on the exact total (dual objective).
    pub lower_bound: f64,
    /// The last ε.
    pub eps: f64,
    /// ε phases run.
    pub phases: usize,
    /// Bids made.
    pub bids: u64,
    /// Bids made in each phase.
    pub phase_bids: Vec<u64>,
}

impl AuctionEmd {
    /// Mean matched distance (the EMD per point; ×100 for the reported figure).
    pub fn mean(&self) -> f64 {
        self.total / self.assignment.len() as f64
    }

    /// Certified relative gap `(UB − LB) / LB` (0 when both are 0).
    pub fn certified_gap(&self) -> f64 {
        if self.lower_bound > 0.0 {
            ((self.total - self.lower_bound) / self.lower_bound).max(0.0)
        } else if self.total <= 0.0 {
            0.0
        } else {
            f64::INFINITY
        }
    }
}

const LEAF: usize = 16;

/// A k-d tree over the objects with a minimum price per node (heap layout, root 1).
struct PriceTree {
    depth: u32,
    /// Position → object id.
    order: Vec<u32>,
    /// Coordinates and prices by position.
    xs: Vec<f64>,
    ys: Vec<f64>,
    zs: Vec<f64>,
    price: Vec<f64>,
    /// Position → leaf node.
    leaf_of: Vec<u32>,
    /// Per node: position range and bounding box.
    lo_pos: Vec<u32>,
    hi_pos: Vec<u32>,
    /// Box and minimum price per node, packed (one cache line).
    n64: Vec<Node64>,
    /// f32 mirror for the bids (prices rounded down, so node minima stay lower bounds).
    xs32: Vec<f32>,
    ys32: Vec<f32>,
    zs32: Vec<f32>,
    price32: Vec<f32>,
    n32: Vec<Node32>,
}

#[derive(Debug, Clone, Copy, Default)]
#[repr(C, align(64))]
struct Node64 {
    mn: [f64; 3],
    minp: f64,
    mx: [f64; 3],
    _pad: f64,
}

#[derive(Debug, Clone, Copy, Default)]
#[repr(C, align(32))]
struct Node32 {
    mn: [f32; 3],
    minp: f32,
    mx: [f32; 3],
    _pad: f32,
}

/// `x` rounded to an f32 that is ≤ `x`.
#[inline]
fn f32_down(x: f64) -> f32 {
    let f = x as f32;
    if f as f64 > x { f.next_down() } else { f }
}

impl PriceTree {
    fn new(b: &[Point]) -> PriceTree {
        let n = b.len();
        let mut depth = 0u32;
        while (n >> depth) > LEAF {
            depth += 1;
        }
        let nodes = 2usize << depth;
        let mut order: Vec<u32> = (0..n as u32).collect();
        let mut t = PriceTree {
            depth,
            order: Vec::new(),
            xs: Vec::new(),
            ys: Vec::new(),
            zs: Vec::new(),
            price: vec![0.0; n],
            leaf_of: vec![0; n],
            lo_pos: vec![0; nodes],
            hi_pos: vec![0; nodes],
            n64: vec![Node64::default(); nodes],
            xs32: Vec::new(),
            ys32: Vec::new(),
            zs32: Vec::new(),
            price32: vec![0.0; n],
            n32: Vec::new(),
        };
        // Top-down median splits on the widest axis.
        t.lo_pos[1] = 0;
        t.hi_pos[1] = n as u32;
        for node in 1..nodes {
            let (lo, hi) = (t.lo_pos[node] as usize, t.hi_pos[node] as usize);
            let mut mn = [f64::INFINITY; 3];
            let mut mx = [f64::NEG_INFINITY; 3];
            for &j in &order[lo..hi] {
                for a in 0..3 {
                    mn[a] = mn[a].min(b[j as usize][a] as f64);
                    mx[a] = mx[a].max(b[j as usize][a] as f64);
                }
            }
            t.n64[node].mn = mn;
            t.n64[node].mx = mx;
            if node >= nodes / 2 {
                for p in lo..hi {
                    t.leaf_of[p] = node as u32;
                }
                continue;
            }
            let axis = (0..3)
                .fold(0, |best, a| if mx[a] - mn[a] > mx[best] - mn[best] { a } else { best });
            let mid = lo + (hi - lo) / 2;
            if hi - lo > 1 {
                order[lo..hi].select_nth_unstable_by(mid - lo, |&x, &y| {
                    b[x as usize][axis].total_cmp(&b[y as usize][axis])
                });
            }
            t.lo_pos[2 * node] = lo as u32;
            t.hi_pos[2 * node] = mid as u32;
            t.lo_pos[2 * node + 1] = mid as u32;
            t.hi_pos[2 * node + 1] = hi as u32;
        }
        t.xs = order.iter().map(|&j| b[j as usize][0] as f64).collect();
        t.ys = order.iter().map(|&j| b[j as usize][1] as f64).collect();
        t.zs = order.iter().map(|&j| b[j as usize][2] as f64).collect();
        t.xs32 = order.iter().map(|&j| b[j as usize][0]).collect();
        t.ys32 = order.iter().map(|&j| b[j as usize][1]).collect();
        t.zs32 = order.iter().map(|&j| b[j as usize][2]).collect();
        // The boxes come from f32 coordinates, so the f32 copies are exact.
        t.n32 = t
            .n64
            .iter()
            .map(|d| Node32 {
                mn: d.mn.map(|x| x as f32),
                minp: 0.0,
                mx: d.mx.map(|x| x as f32),
                _pad: 0.0,
            })
            .collect();
        t.order = order;
        // Empty nodes (possible for tiny n) never win: +inf minimum price.
        for node in 1..nodes {
            if t.lo_pos[node] == t.hi_pos[node] {
                t.n64[node].minp = f64::INFINITY;
                t.n32[node].minp = f32::INFINITY;
            }
        }
        t
    }

    #[inline(always)]
    fn cost(&self, q: &[f64; 3], p: usize) -> f64 {
        let dx = q[0] - self.xs[p];
        let dy = q[1] - self.ys[p];
        let dz = q[2] - self.zs[p];
        (dx * dx + dy * dy + dz * dz).sqrt()
    }

    #[inline(always)]
    fn bound(&self, q: &[f64; 3], node: usize) -> f64 {
        let d = &self.n64[node];
        let (mn, mx) = (&d.mn, &d.mx);
        let mut s = 0.0;
        for a in 0..3 {
            let d = (mn[a] - q[a]).max(q[a] - mx[a]).max(0.0);
            s += d * d;
        }
        s.sqrt() + d.minp
    }

    /// Raises the price at position `p` and repairs the minima (f64 and f32) up to the root.
    fn set_price(&mut self, p: usize, v: f64) {
        self.price[p] = v;
        self.price32[p] = f32_down(v);
        let leaf = self.leaf_of[p] as usize;
        let (lo, hi) = (self.lo_pos[leaf] as usize, self.hi_pos[leaf] as usize);
        let m = self.price[lo..hi].iter().copied().fold(f64::INFINITY, f64::min);
        let m32 = self.price32[lo..hi].iter().copied().fold(f32::INFINITY, f32::min);
        if m == self.n64[leaf].minp && m32 == self.n32[leaf].minp {
            return;
        }
        self.n64[leaf].minp = m;
        self.n32[leaf].minp = m32;
        let mut node = leaf / 2;
        while node >= 1 {
            let m = self.n64[2 * node].minp.min(self.n64[2 * node + 1].minp);
            let m32 = self.n32[2 * node].minp.min(self.n32[2 * node + 1].minp);
            if m == self.n64[node].minp && m32 == self.n32[node].minp {
                break;
            }
            self.n64[node].minp = m;
            self.n32[node].minp = m32;
            node /= 2;
        }
    }

    /// Sets the price at position `p` without repairing the node minima (dense bids do not read
    /// them); [`Self::refresh_minima`] must run before the next tree search.
    #[inline(always)]
    fn set_price_flat(&mut self, p: usize, v: f64) {
        self.price[p] = v;
        self.price32[p] = f32_down(v);
    }

    /// Recomputes every node's minimum price (f64 and f32) from the prices, bottom-up.
    fn refresh_minima(&mut self) {
        let nodes = self.n64.len();
        for node in (1..nodes).rev() {
            let (m, m32) = if node >= nodes / 2 {
                let (lo, hi) = (self.lo_pos[node] as usize, self.hi_pos[node] as usize);
                (
                    self.price[lo..hi].iter().copied().fold(f64::INFINITY, f64::min),
                    self.price32[lo..hi].iter().copied().fold(f32::INFINITY, f32::min),
                )
            } else {
                (
                    self.n64[2 * node].minp.min(self.n64[2 * node + 1].minp),
                    self.n32[2 * node].minp.min(self.n32[2 * node + 1].minp),
                )
            };
            self.n64[node].minp = m;
            self.n32[node].minp = m32;
        }
    }

    #[inline(always)]
    fn bound32(&self, q: &[f32; 3], node: usize) -> f32 {
        let d = &self.n32[node];
        let (mn, mx) = (&d.mn, &d.mx);
        let mut s = 0.0f32;
        for a in 0..3 {
            let d = (mn[a] - q[a]).max(q[a] - mx[a]).max(0.0);
            s += d * d;
        }
        s.sqrt() + d.minp
    }

    /// A bid search on the f32 mirror: returns `(position j, value v_j, w)` such that `v_j` is
    /// within `delta` of the best value over all objects and `w = second − delta` is a lower bound
    /// on every other object's value. Nodes are pruned once their bound reaches `second − delta`,
    /// which stops the search early among near-ties (the Euclidean EMD's duals are degenerate along
    /// transport rays). f32 rounding (~1e-7 relative) is far below ε; the certificate never uses it.
    fn query32(&self, q: &[f32; 3], delta: f32, stack: &mut Vec<(u32, f32)>) -> (usize, f32, f32) {
        let (mut bp, mut bv, mut sv) = (0usize, f32::INFINITY, f32::INFINITY);
        let leaf_base = 1usize << self.depth;
        stack.clear();
        stack.push((1, self.bound32(q, 1)));
        let mut vals = [f32::INFINITY; 2 * LEAF + 2];
        while let Some((node, bnd)) = stack.pop() {
            if bnd >= sv - delta {
                continue;
            }
            let node = node as usize;
            if node >= leaf_base {
                let (lo, hi) = (self.lo_pos[node] as usize, self.hi_pos[node] as usize);
                let len = (hi - lo).min(vals.len());
                let (xs, ys, zs, ps) = (
                    &self.xs32[lo..lo + len],
                    &self.ys32[lo..lo + len],
                    &self.zs32[lo..lo + len],
                    &self.price32[lo..lo + len],
                );
                for t in 0..len {
                    let dx = q[0] - xs[t];
                    let dy = q[1] - ys[t];
                    let dz = q[2] - zs[t];
                    vals[t] = (dx * dx + dy * dy + dz * dz).sqrt() + ps[t];
                }
                for (t, &v) in vals[..len].iter().enumerate() {
                    if v < bv {
                        sv = bv;
                        bv = v;
                        bp = lo + t;
                    } else if v < sv {
                        sv = v;
                    }
                }
                continue;
            }
            let (l, r) = (2 * node, 2 * node + 1);
            let (bl, br) = (self.bound32(q, l), self.bound32(q, r));
            let (first, fb, second, sb) = if bl <= br { (r, br, l, bl) } else { (l, bl, r, br) };
            if fb < sv - delta {
                stack.push((first as u32, fb));
            }
            if sb < sv - delta {
                stack.push((second as u32, sb));
            }
        }
        (bp, bv, sv - delta)
    }

    /// f64 search. `bid == None`: the exact minimum `(position, value, +inf)`. `bid == Some(δ)`: a
    /// bid search like [`Self::query32`]: `(j, v_j, w)` with `v_j` within δ of the best and
    /// `w = second − δ` a lower bound on every other object's value.
    fn query(
        &self,
        q: &[f64; 3],
        bid: Option<f64>,
        stack: &mut Vec<(u32, f64)>,
    ) -> (usize, f64, f64) {
        let (mut bp, mut bv, mut sv) = (0usize, f64::INFINITY, f64::INFINITY);
        let leaf_base = 1usize << self.depth;
        let thr = |bv: f64, sv: f64| match bid {
            None => bv,
            Some(delta) => sv - delta,
        };
        stack.clear();
        stack.push((1, self.bound(q, 1)));
        while let Some((node, bnd)) = stack.pop() {
            if bnd >= thr(bv, sv) {
                continue;
            }
            let node = node as usize;
            if node >= leaf_base {
                for p in self.lo_pos[node] as usize..self.hi_pos[node] as usize {
                    let v = self.cost(q, p) + self.price[p];
                    if v < bv {
                        sv = bv;
                        bv = v;
                        bp = p;
                    } else if v < sv {
                        sv = v;
                    }
                }
                continue;
            }
            let (l, r) = (2 * node, 2 * node + 1);
            let (bl, br) = (self.bound(q, l), self.bound(q, r));
            let t = thr(bv, sv);
            // Push the farther child first so the nearer one is explored first.
            let (first, fb, second, sb) = if bl <= br { (r, br, l, bl) } else { (l, bl, r, br) };
            if fb < t {
                stack.push((first as u32, fb));
            }
            if sb < t {
                stack.push((second as u32, sb));
            }
        }
        match bid {
            None => (bp, bv, f64::INFINITY),
            Some(delta) => (bp, bv, sv - delta),
        }
    }
}

/// Lanes of the dense row scans: independent per-lane minima that the compiler keeps in vector
/// registers, without intrinsics.
const LANES: usize = 8;

/// `1 − 2⁻²⁰`: an f32 value `c32 + p32` (cost computed in f32: ≤ 3.5·2⁻²⁴ relative error; price
/// rounded down; one more rounding in the sum) is at most ≈ 4.5·2⁻²⁴ relative above the f64
/// `c + p` it stands for; scaled by this factor (16·2⁻²⁴) it is a lower bound with a margin over
/// 3×, which is all the certificate needs (a dual `u_i` may be low, never high).
const F32_LOWER: f64 = 1.0 - 1.0 / (1u64 << 20) as f64;

/// The cost matrix of a small problem in f32, row `i` = person `i`, column = tree position: a bid
/// is one branch-free scan of a row (4 KiB at n = 1024) instead of a tree descent whose bounds are
/// weak once prices spread. Written by hand: a lane-wise best/second-best scan has no crate.
struct DenseCosts {
    n: usize,
    c: Vec<f32>,
}

impl DenseCosts {
    fn new(a: &[Point], tree: &PriceTree) -> DenseCosts {
        let n = a.len();
        let mut c = vec![0.0f32; n * n];
        for (row, q) in c.chunks_exact_mut(n).zip(a) {
            for (((v, &x), &y), &z) in
                row.iter_mut().zip(&tree.xs32).zip(&tree.ys32).zip(&tree.zs32)
            {
                let (dx, dy, dz) = (q[0] - x, q[1] - y, q[2] - z);
                *v = (dx * dx + dy * dy + dz * dz).sqrt();
            }
        }
        DenseCosts { n, c }
    }

    /// `(position of the best value, best value, second-best value)` of `c_ip + price_p` over
    /// every position `p` (n ≥ 2).
    #[inline]
    fn best_two(&self, i: usize, price: &[f32]) -> (usize, f32, f32) {
        let row = &self.c[i * self.n..(i + 1) * self.n];
        let mut b1 = [f32::INFINITY; LANES];
        let mut b2 = [f32::INFINITY; LANES];
        let mut i1 = [0u32; LANES];
        let (rc, pc) = (row.chunks_exact(LANES), price.chunks_exact(LANES));
        let (tail_c, tail_p) = (rc.remainder(), pc.remainder());
        for (k, (cr, pr)) in rc.zip(pc).enumerate() {
            for l in 0..LANES {
                let v = cr[l] + pr[l];
                let lt = v < b1[l];
                // b2 = min(b2, max(b1, v)); b1 = min(b1, v), as selects.
                let hi = if lt { b1[l] } else { v };
                b2[l] = if hi < b2[l] { hi } else { b2[l] };
                i1[l] = if lt { (k * LANES + l) as u32 } else { i1[l] };
                b1[l] = if lt { v } else { b1[l] };
            }
        }
        let (mut bp, mut bv, mut sv) = (0usize, f32::INFINITY, f32::INFINITY);
        let base = self.n - tail_c.len();
        let lanes = (0..LANES).map(|l| (i1[l] as usize, b1[l], b2[l]));
        let tail = tail_c
            .iter()
            .zip(tail_p)
            .enumerate()
            .map(|(t, (&c, &p))| (base + t, c + p, f32::INFINITY));
        for (p, v, second) in lanes.chain(tail) {
            if v < bv {
                sv = bv.min(second);
                bv = v;
                bp = p;
            } else {
                sv = sv.min(v);
                sv = sv.min(second);
            }
        }
        (bp, bv, sv)
    }

    /// A lower bound on `min_p (c_ip + price_p)` in f64 terms (see [`F32_LOWER`]).
    fn row_min_lower(&self, i: usize, price: &[f32]) -> f64 {
        let row = &self.c[i * self.n..(i + 1) * self.n];
        let mut m = [f32::INFINITY; LANES];
        let (rc, pc) = (row.chunks_exact(LANES), price.chunks_exact(LANES));
        let tail = rc
            .remainder()
            .iter()
            .zip(pc.remainder())
            .fold(f32::INFINITY, |m, (&c, &p)| m.min(c + p));
        for (cr, pr) in rc.zip(pc) {
            for l in 0..LANES {
                let v = cr[l] + pr[l];
                m[l] = if v < m[l] { v } else { m[l] };
            }
        }
        m.iter().copied().fold(tail, f32::min) as f64 * F32_LOWER
    }
}

const NONE: u32 = u32::MAX;

/// `u[i] = min_j (c_ij + p_j)` for every person, exactly, on `threads` threads (the tree is only read).
fn certify(tree: &PriceTree, qs: &[[f64; 3]], u: &mut [f64], threads: usize) {
    let run = |qs: &[[f64; 3]], u: &mut [f64]| {
        let mut stack = Vec::with_capacity(64);
        for (q, ui) in qs.iter().zip(u.iter_mut()) {
            *ui = tree.query(q, None, &mut stack).1;
        }
    };
    if threads < 2 || qs.len() < 1024 {
        run(qs, u);
        return;
    }
    let mid = qs.len() / 2;
    let (q0, q1) = qs.split_at(mid);
    let (u0, u1) = u.split_at_mut(mid);
    std::thread::scope(|s| {
        s.spawn(|| run(q1, u1));
        run(q0, u0);
    });
}

/// Near-optimal EMD bijection with a certified gap; see the module doc. `a` and `b` must have the
/// same number of points. Errors: empty, non-finite or unequal clouds; `eps_scale ≤ 1`;
/// `rel_gap < 0`; `eps0_factor ≤ 0`.
#[allow(clippy::needless_range_loop)]
pub fn emd_auction(
    a: &[Point],
    b: &[Point],
    opts: &AuctionOptions,
) -> Result<AuctionEmd, PointError> {
    check_pair(a, b, "emd_auction")?;
    if opts.eps_scale.is_nan() || opts.eps_scale <= 1.0 {
        return Err(PointError::InvalidParameter {
            name: "eps_scale",
            reason: "must be > 1".into(),
        });
    }
    if opts.rel_gap.is_nan() || opts.rel_gap < 0.0 {
        return Err(PointError::InvalidParameter {
            name: "rel_gap",
            reason: "must be >= 0".into(),
        });
    }
    if opts.eps0_factor.is_nan() || opts.eps0_factor <= 0.0 {
        return Err(PointError::InvalidParameter {
            name: "eps0_factor",
            reason: "must be > 0".into(),
        });
    }
    let n = a.len();
    if n == 1 {
        let total = cost64(&a[0], &b[0]);
        return Ok(AuctionEmd {
            assignment: vec![0],
            total,
            lower_bound: total,
            eps: 0.0,
            phases: 0,
            bids: 0,
            phase_bids: Vec::new(),
        });
    }
    let mut tree = PriceTree::new(b);
    let qs: Vec<[f64; 3]> = a.iter().map(|p| p.map(|x| x as f64)).collect();
    let qs32: &[Point] = a;
    let mut stack32: Vec<(u32, f32)> = Vec::with_capacity(64);
    let mut stack = Vec::with_capacity(64);
    let dense = (n <= opts.dense_max_points).then(|| DenseCosts::new(a, &tree));
    // u_i with all prices 0 is the nearest-neighbour distance: the scale of ε.
    let mean_nn = match &dense {
        Some(d) => (0..n).map(|i| d.row_min_lower(i, &tree.price32)).sum::<f64>() / n as f64,
        None => qs.iter().map(|q| tree.query(q, None, &mut stack).1).sum::<f64>() / n as f64,
    };
    let scale = a
        .iter()
        .chain(b)
        .fold(0.0f64, |m, p| m.max(p[0].abs().max(p[1].abs()).max(p[2].abs()) as f64));
    let eps_floor = (scale * 1e-12).max(1e-300);
    let mut eps = (mean_nn * opts.eps0_factor).max(eps_floor);
    // owner[position] = person, assigned[person] = position.
    let mut u = vec![0.0f64; n];
    let threads = crate::loss::default_threads();
    let mut owner = vec![NONE; n];
    let mut assigned = vec![NONE; n];
    let mut queue: VecDeque<u32> = VecDeque::with_capacity(n);
    let (mut bids, mut phases) = (0u64, 0usize);
    let mut best_total = f64::INFINITY;
    let mut phase_bids = Vec::new();
    let mut best_lb = f64::NEG_INFINITY;
    let mut best_assignment = vec![0u32; n];
    loop {
        phases += 1;
        // f32 bids while ε is far above f32 resolution of the values, f64 below.
        let value_scale = scale + tree.price.iter().copied().fold(0.0f64, f64::max);
        let use_f32 = eps > 1e-4 * value_scale;
        // Dense bids and certificates while f32 values resolve ε; the tree's minima are only
        // repaired when a tree search follows.
        let dense_phase = dense.as_ref().filter(|_| use_f32);
        // Keep the pairs that satisfy ε-CS for the new ε.
        queue.clear();
        for i in 0..n {
            let p = assigned[i];
            if p != NONE {
                // u[i] is min_j (c_ij + p_j) from the last certificate (prices unchanged since).
                if tree.cost(&qs[i], p as usize) + tree.price[p as usize] <= u[i] + eps {
                    continue;
                }
                owner[p as usize] = NONE;
                assigned[i] = NONE;
            }
            queue.push_back(i as u32);
        }
        while let Some(i) = queue.pop_back() {
            let i = i as usize;
            // p is within ε/2 of the best; every other object is worth at least w.
            let (p, inc) = if let Some(d) = dense_phase {
                // The exact best and second best over every object: the standard auction raise.
                let (p, bv, sv) = d.best_two(i, &tree.price32);
                (p, (sv - bv) as f64 + eps)
            } else if use_f32 {
                let (p, bv, w) = tree.query32(&qs32[i], (0.5 * eps) as f32, &mut stack32);
                (p, (w - bv) as f64 + eps)
            } else {
                let (p, bv, w) = tree.query(&qs[i], Some(0.5 * eps), &mut stack);
                (p, (w - bv) + eps)
            };
            bids += 1;
            // Person i's value for p becomes w + ε, at least ε/2 above its old value (the floor
            // only guards against f32 rounding): ε-CS holds and every bid makes progress.
            let raised = tree.price[p] + inc.max(0.5 * eps);
            if dense_phase.is_some() {
                tree.set_price_flat(p, raised);
            } else {
                tree.set_price(p, raised);
            }
            let prev = owner[p];
            if prev != NONE {
                assigned[prev as usize] = NONE;
                queue.push_back(prev);
            }
            owner[p] = i as u32;
            assigned[i] = p as u32;
        }
        phase_bids.push(bids - phase_bids.iter().sum::<u64>());
        // Certificate.
        let total: f64 = (0..n).map(|i| tree.cost(&qs[i], assigned[i] as usize)).sum();
        match dense_phase {
            Some(d) => {
                for (i, ui) in u.iter_mut().enumerate() {
                    *ui = d.row_min_lower(i, &tree.price32);
                }
                tree.refresh_minima();
            }
            None => certify(&tree, &qs, &mut u, threads),
        }
        let sum_u: f64 = u.iter().sum();
        let lower_bound = (sum_u - tree.price.iter().sum::<f64>()).min(total);
        best_lb = best_lb.max(lower_bound);
        if total < best_total {
            best_total = total;
            for i in 0..n {
                best_assignment[i] = tree.order[assigned[i] as usize];
            }
        }
        let done = best_total - best_lb <= opts.rel_gap * best_lb
            || phases >= opts.max_phases
            || eps <= eps_floor;
        if done {
            break;
        }
        // Next ε: divide by eps_scale, or by less when the certified gap is already close to the
        // target (the gap scales like n·ε), so the last phase does not overshoot needlessly.
        let gap = if best_lb > 0.0 { (best_total - best_lb) / best_lb } else { f64::INFINITY };
        let div = if opts.rel_gap > 0.0 {
            (gap / (0.6 * opts.rel_gap)).clamp(2.0, opts.eps_scale.max(2.0))
        } else {
            opts.eps_scale
        };
        eps = (eps / div).max(eps_floor);
    }
    Ok(AuctionEmd {
        assignment: best_assignment,
        total: best_total,
        lower_bound: best_lb.min(best_total),
        eps,
        phases,
        bids,
        phase_bids,
    })
}
