//! Fan et al.'s `approxmatch` + `matchcost` (PSGN / latent_3d_points `tf_approxmatch_g.cu`), the EMD
//! DensePCR trains with (docs/model.md §5), reproducing the kernel's schedule:
//!
//! - remaining masses `remL = multiL`, `remR = multiR` (1 and n/m, or m/n and 1);
//! - 10 levels `-4^j`, j = 7..-1, then 0; per level, with `E_kl = exp(level · d2_kl)` and
//!   `d2 = (dx*dx + dy*dy) + dz*dz` from coordinate differences (the fixture's `d2="diff"`):
//!   1. `ratioL_k = remL_k / (1e-9 + Σ_l E_kl remR_l)`
//!   2. `sumr_l = remR_l · Σ_k E_kl ratioL_k`; `ratioR_l = min(remR_l / (sumr_l + 1e-9), 1) · remR_l`;
//!      `remR_l = max(0, remR_l - sumr_l)`
//!   3. `w_kl = E_kl ratioL_k ratioR_l`; `match_kl += w_kl`; `remL_k = max(0, remL_k - Σ_l w_kl)`
//! - `match_cost = Σ_kl match_kl · sqrt(d2_kl)`: a **sum** over the match (divide by n per point).
//!
//! The gradient is the CUDA `matchcostgrad`: the match held constant,
//! `∂/∂a_k = Σ_l match_kl (a_k - b_l) / sqrt(max(d2, 1e-20))`, and the opposite sign for `b_l`.
//!
//! Differences from the kernel, all below the f32-vs-f64 spread of the fixture (≤ 7e-7 relative):
//! `exp` is a vectorisable Cephes-style polynomial (max 0.95 ulp measured; CUDA uses the cruder `__expf`, the
//! torch reference a 1-ulp exp); weights `E < e^-69 ≈ 1e-30` are flushed to 0 (they stay below
//! 1e-21 after the ratios, and would otherwise breed slow subnormals); sums are f32 lanes in a
//! different order. For `n != m` the masses use the real ratio n/m, as the torch reference does; the
//! CUDA kernel computes `n/m` in **integer** division, which differs unless m divides n.
//!
//! Memory (`ApproxOptions::max_cache_bytes`, default 64 MiB):
//! - `E` of the current level is cached when `4·n·m` bytes fit (4 MiB at 1024², 64 MiB at 4096²);
//!   otherwise every pass recomputes `exp` on the fly (O(n + m) memory, 3× the exps);
//! - when `8·n·m` bytes fit (1024²: 8 MiB), the dense match is accumulated as the kernel does and the
//!   cost (and gradient) are taken from it once at the end; otherwise they are accumulated during
//!   pass 3 of every level from the increments, and no match is stored.
//!
//! [`approx_match`] always returns the dense match (4·n·m bytes, refused above [`MAX_DENSE_MATCH`]).

use std::sync::Barrier;
use std::sync::atomic::{AtomicU32, Ordering};

use crate::error::{PointError, check_cloud};
use crate::{Point, loss::default_threads};

/// The 10 annealing levels of the kernel: `-4^j` for j = 7..-1, then 0.
pub const LEVELS: [f32; 10] =
    [-16384.0, -4096.0, -1024.0, -256.0, -64.0, -16.0, -4.0, -1.0, -0.25, 0.0];

/// Largest dense match [`approx_match`] will allocate (entries; 1 GiB of f32).
pub const MAX_DENSE_MATCH: usize = 1 << 28;

/// Tuning knobs (results do not depend on them beyond f32 rounding of the gradient sums).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ApproxOptions {
    /// Worker threads (≥ 1).
    pub threads: usize,
    /// Cache one level's `exp` matrix when `4·n·m` bytes fit in this.
    pub max_cache_bytes: usize,
    /// Run the AVX2 build of the loops when the CPU has AVX2 (the same operations in the same
    /// order: bit-identical results, about twice the lanes of the baseline SSE2 build).
    pub simd: bool,
}

impl Default for ApproxOptions {
    fn default() -> Self {
        ApproxOptions { threads: default_threads(), max_cache_bytes: 64 << 20, simd: true }
    }
}

/// A dense soft match, row-major `n × m`: `data[k*m + l]` couples `a_k` and `b_l`.
/// (The CUDA kernel stores the transpose, `match[l*n + k]`.)
#[derive(Debug, Clone, PartialEq)]
pub struct ApproxMatch {
    /// Points in the first cloud.
    pub n: usize,
    /// Points in the second cloud.
    pub m: usize,
    /// The match, `n × m`.
    pub data: Vec<f32>,
}

/// The EMD cost with its gradient w.r.t. both clouds.
#[derive(Debug, Clone, PartialEq)]
pub struct EmdGrad {
    /// `match_cost`: the sum over the match (not divided by n).
    pub cost: f32,
    /// d cost / d a (the match held constant).
    pub grad_a: Vec<Point>,
    /// d cost / d b (the match held constant).
    pub grad_b: Vec<Point>,
}

/// `exp(x)` in f32, branch-free and vectorisable: Cody–Waite reduction to `r ∈ [-ln2/2, ln2/2]`, the
/// Cephes `expf` polynomial, scaling by 2^n through the exponent bits. Max error 0.95 ulp measured on [-87.3, 88];
/// returns 0 below -87.3 (results within 4 % of the smallest normal, never subnormal) and saturates
/// above 88.7.
#[inline(always)]
#[allow(clippy::excessive_precision)]
pub fn exp_f32(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_375;
    const LN2_LO: f32 = -2.121_944_4e-4;
    const MAGIC: f32 = 12_582_912.0; // 1.5·2^23: adding and subtracting rounds to nearest integer
    // Below -87.3 the result would be within 4 % of FLT_MIN: return 0, and clamp the argument so the
    // (discarded) lanes never compute a subnormal, which costs a ~100-cycle microcode assist.
    let under = x < -87.3;
    let xc = if under {
        -87.3
    } else if x > 88.722_83 {
        88.722_83
    } else {
        x
    };
    let t = xc * LOG2E + MAGIC;
    let n = t - MAGIC;
    // n as an integer from t's mantissa bits (t = 1.5·2^23 + n exactly): no float→int cast,
    // whose saturating semantics would keep the loop scalar.
    let ni = (t.to_bits() as i32).wrapping_sub(MAGIC.to_bits() as i32);
    let r = (xc - n * LN2_HI) - n * LN2_LO;
    let mut p = 1.987_569_1e-4_f32;
    p = p * r + 1.398_2e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 5.000_000_1e-1;
    let e = p * (r * r) + r + 1.0;
    // n ∈ [-126, 128]; split 2^n = 2^(n/2)·2^(n - n/2) so n = 128 cannot overflow the exponent field.
    let h = ni >> 1;
    let s1 = f32::from_bits(((h + 127) as u32) << 23);
    let s2 = f32::from_bits((((ni - h) + 127) as u32) << 23);
    let v = e * s1 * s2;
    if under { 0.0 } else { v }
}

/// Coordinates split per axis, for vectorised rows.
struct Soa {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
}

impl Soa {
    fn new(p: &[Point]) -> Soa {
        Soa {
            x: p.iter().map(|q| q[0]).collect(),
            y: p.iter().map(|q| q[1]).collect(),
            z: p.iter().map(|q| q[2]).collect(),
        }
    }
}

/// `out[l - l0] = exp(level · d2(a_k, b_l))` for `l ∈ [l0, l0 + out.len())`.
#[inline]
fn e_row(a: &[Point], b: &Soa, k: usize, level: f32, l0: usize, out: &mut [f32]) {
    let [x1, y1, z1] = a[k];
    let l1 = l0 + out.len();
    for (((o, &x2), &y2), &z2) in
        out.iter_mut().zip(&b.x[l0..l1]).zip(&b.y[l0..l1]).zip(&b.z[l0..l1])
    {
        let dx = x2 - x1;
        let dy = y2 - y1;
        let dz = z2 - z1;
        let x = level * (dx * dx + dy * dy + dz * dz);
        // Below e^-69 ≈ 1e-30 a weight stays < 1e-21 after the ×1e9 ratios: flush it, so that no
        // subnormal ever enters the passes (subnormal arithmetic is ~100× slower on x86).
        *o = if x < E_FLUSH { 0.0 } else { exp_f32(x) };
    }
}

/// Exponents below this give E = 0 (see [`e_row`]).
const E_FLUSH: f32 = -69.0;

/// `Σ_l x_l y_l` in 8 f32 lanes, combined in a fixed order.
#[inline]
fn dot(x: &[f32], y: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let mut xc = x.chunks_exact(8);
    let mut yc = y.chunks_exact(8);
    for (xs, ys) in (&mut xc).zip(&mut yc) {
        for l in 0..8 {
            acc[l] += xs[l] * ys[l];
        }
    }
    let mut tail = 0.0f32;
    for (a, b) in xc.remainder().iter().zip(yc.remainder()) {
        tail += a * b;
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// Splits `0..len` into `parts` contiguous ranges.
fn ranges(len: usize, parts: usize) -> Vec<(usize, usize)> {
    let parts = parts.clamp(1, len.max(1));
    (0..parts).map(|t| (len * t / parts, len * (t + 1) / parts)).collect()
}

/// What pass 3 accumulates.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Sink {
    Cost,
    Grad,
    Match,
}

/// f32 values written by one worker and read by all after a barrier (relaxed atomics: the
/// barrier orders them). Readers copy them into plain vectors before the vectorised loops.
struct SharedF32(Vec<AtomicU32>);

impl SharedF32 {
    fn new(n: usize, v: f32) -> SharedF32 {
        SharedF32((0..n).map(|_| AtomicU32::new(v.to_bits())).collect())
    }
    #[inline]
    fn store(&self, i: usize, v: f32) {
        self.0[i].store(v.to_bits(), Ordering::Relaxed);
    }
    #[inline]
    fn load(&self, i: usize) -> f32 {
        f32::from_bits(self.0[i].load(Ordering::Relaxed))
    }
    fn load_into(&self, dst: &mut [f32]) {
        for (d, a) in dst.iter_mut().zip(&self.0) {
            *d = f32::from_bits(a.load(Ordering::Relaxed));
        }
    }
}

/// The state the workers share: the column-side masses and each worker's partial column sums.
struct Shared {
    ratio_r: SharedF32,
    rem_r: SharedF32,
    partial: Vec<SharedF32>,
}

/// The fixed inputs of a run.
struct Job<'a> {
    a: &'a [Point],
    bs: &'a Soa,
    m: usize,
    sink: Sink,
    dense: bool,
    multi_l: f32,
    multi_r: f32,
    simd: bool,
}

/// What a worker returns: its cost share and, for the gradient, its rows of `grad_a` and its
/// partial `grad_b` (SoA: x[0..m], y[m..2m], z[2m..3m]).
struct WorkerOut {
    cost: f64,
    ga: Vec<[f64; 3]>,
    gb: Vec<f64>,
}

/// [`worker`] for the CPU at hand: the AVX2 build where there is AVX2 and `simd` is on.
#[allow(clippy::too_many_arguments)]
fn run_worker(
    job: &Job,
    t: usize,
    rows: (usize, usize),
    cols: (usize, usize),
    cache: Option<&mut [f32]>,
    mrows: Option<&mut [f32]>,
    shared: &Shared,
    barrier: &Barrier,
) -> WorkerOut {
    #[cfg(target_arch = "x86_64")]
    if job.simd && std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the only contract of a `#[target_feature]` function is that the CPU has the
        // feature, checked on the line above.
        #[allow(unsafe_code)]
        return unsafe { worker_avx2(job, t, rows, cols, cache, mrows, shared, barrier) };
    }
    worker(job, t, rows, cols, cache, mrows, shared, barrier)
}

/// [`worker`] (inlined, with every loop it calls) compiled with AVX2: the crate is built for
/// baseline x86-64, whose 4-lane SSE2 halves the 8-lane loops below. No FMA contraction (Rust
/// never fuses `a * b + c` by itself), so the results are the baseline build's bit for bit
/// (test `approxmatch_avx2_build_is_bit_identical`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
fn worker_avx2(
    job: &Job,
    t: usize,
    rows: (usize, usize),
    cols: (usize, usize),
    cache: Option<&mut [f32]>,
    mrows: Option<&mut [f32]>,
    shared: &Shared,
    barrier: &Barrier,
) -> WorkerOut {
    worker(job, t, rows, cols, cache, mrows, shared, barrier)
}

#[allow(clippy::needless_range_loop)]
/// One worker: owns rows `rows` (their E cache and match rows) and columns `cols` (pass 2's final
/// step); runs all 10 levels, meeting the others at two barriers per level.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn worker(
    job: &Job,
    t: usize,
    rows: (usize, usize),
    cols: (usize, usize),
    mut cache: Option<&mut [f32]>,
    mut mrows: Option<&mut [f32]>,
    shared: &Shared,
    barrier: &Barrier,
) -> WorkerOut {
    let (a, bs, m) = (job.a, job.bs, job.m);
    let (s, e) = rows;
    let nr = e - s;
    let fused_grad = job.sink == Sink::Grad && !job.dense;
    let mut out = WorkerOut {
        cost: 0.0,
        ga: if job.sink == Sink::Grad { vec![[0.0; 3]; nr] } else { Vec::new() },
        gb: if job.sink == Sink::Grad { vec![0.0; 3 * m] } else { Vec::new() },
    };
    let mut rem_l = vec![job.multi_l; nr];
    let mut ratio_l = vec![0.0f32; nr];
    let mut rem_r = vec![job.multi_r; m];
    let mut ratio_r = vec![0.0f32; m];
    let mut buf = if cache.is_some() { Vec::new() } else { vec![0.0f32; m] };
    let mut part = vec![0.0f32; m];
    let mut wrow = vec![0.0f32; m];
    let (bx, by, bz) = (&bs.x[..m], &bs.y[..m], &bs.z[..m]);
    let body = m - m % 8;
    for &level in &LEVELS {
        // Steps 1-2, one sweep while each row is hot: the level's E row (cached or not), pass 1's
        // ratioL_k = remL_k / (1e-9 + Σ_l E_kl remR_l), and this worker's share of pass 2's
        // column sums Σ_k E_kl ratioL_k (its rows, in order).
        part.fill(0.0);
        for r in 0..nr {
            let row: &mut [f32] = match cache.as_deref_mut() {
                Some(c) => &mut c[r * m..(r + 1) * m],
                None => &mut buf,
            };
            e_row(a, bs, s + r, level, 0, row);
            let rl = rem_l[r] / (dot(row, &rem_r) + 1e-9);
            ratio_l[r] = rl;
            for (p, &ev) in part.iter_mut().zip(row.iter()) {
                *p += ev * rl;
            }
        }
        for (l, &p) in part.iter().enumerate() {
            shared.partial[t].store(l, p);
        }
        barrier.wait();
        // Step 3: the rest of pass 2 on this worker's columns (partials summed in worker order).
        for l in cols.0..cols.1 {
            let sum = shared.partial.iter().fold(0.0f32, |acc, p| acc + p.load(l));
            let sumr = sum * rem_r[l];
            let consumption = (rem_r[l] / (sumr + 1e-9)).min(1.0);
            shared.ratio_r.store(l, consumption * rem_r[l]);
            shared.rem_r.store(l, (rem_r[l] - sumr).max(0.0));
        }
        barrier.wait();
        shared.ratio_r.load_into(&mut ratio_r);
        shared.rem_r.load_into(&mut rem_r);
        // Step 4: pass 3 on this worker's rows: w_kl = E_kl ratioL_k ratioR_l, consumed at once.
        for r in 0..nr {
            let k = s + r;
            let row: &[f32] = match cache.as_deref() {
                Some(c) => &c[r * m..(r + 1) * m],
                None => {
                    e_row(a, bs, k, level, 0, &mut buf);
                    &buf
                }
            };
            let rl = ratio_l[r];
            for ((w, &ev), &rr) in wrow.iter_mut().zip(row).zip(&ratio_r) {
                *w = ev * rl * rr;
            }
            let mut lanes = [0.0f32; 8];
            if let Some(mr) = mrows.as_deref_mut() {
                // Dense: match += w (as the kernel), cost and gradient come from it at the end.
                let dst = &mut mr[r * m..(r + 1) * m];
                let mut dc = dst.chunks_exact_mut(8);
                let mut wc = wrow.chunks_exact(8);
                for (d8, w8) in (&mut dc).zip(&mut wc) {
                    for q in 0..8 {
                        d8[q] += w8[q];
                        lanes[q] += w8[q];
                    }
                }
                for (d, &w) in dc.into_remainder().iter_mut().zip(wc.remainder()) {
                    *d += w;
                    lanes[0] += w;
                }
            } else {
                // Σ_l w and Σ_l w·|a_k − b_l| in 8 f32 lanes.
                let [x1, y1, z1] = a[k];
                let mut cl = [0.0f32; 8];
                for c0 in (0..body).step_by(8) {
                    let (w8, x8, y8, z8) =
                        (&wrow[c0..c0 + 8], &bx[c0..c0 + 8], &by[c0..c0 + 8], &bz[c0..c0 + 8]);
                    for q in 0..8 {
                        let dx = x8[q] - x1;
                        let dy = y8[q] - y1;
                        let dz = z8[q] - z1;
                        lanes[q] += w8[q];
                        cl[q] += w8[q] * (dx * dx + dy * dy + dz * dz).sqrt();
                    }
                }
                for l in body..m {
                    let dx = bx[l] - x1;
                    let dy = by[l] - y1;
                    let dz = bz[l] - z1;
                    lanes[0] += wrow[l];
                    cl[0] += wrow[l] * (dx * dx + dy * dy + dz * dz).sqrt();
                }
                out.cost += cl.iter().map(|&c| c as f64).sum::<f64>();
                if fused_grad {
                    grad_row(&[x1, y1, z1], &wrow, bx, by, bz, &mut out.ga[r], &mut out.gb);
                }
            }
            let suml = ((lanes[0] + lanes[4]) + (lanes[1] + lanes[5]))
                + ((lanes[2] + lanes[6]) + (lanes[3] + lanes[7]));
            rem_l[r] = (rem_l[r] - suml).max(0.0);
        }
    }
    if job.dense
        && job.sink != Sink::Match
        && let Some(mr) = mrows.as_deref()
    {
        {
            for r in 0..nr {
                let k = s + r;
                let row = &mr[r * m..(r + 1) * m];
                let [x1, y1, z1] = a[k];
                let mut cl = [0.0f32; 8];
                for c0 in (0..body).step_by(8) {
                    let (w8, x8, y8, z8) =
                        (&row[c0..c0 + 8], &bx[c0..c0 + 8], &by[c0..c0 + 8], &bz[c0..c0 + 8]);
                    for q in 0..8 {
                        let dx = x8[q] - x1;
                        let dy = y8[q] - y1;
                        let dz = z8[q] - z1;
                        cl[q] += w8[q] * (dx * dx + dy * dy + dz * dz).sqrt();
                    }
                }
                for l in body..m {
                    let dx = bx[l] - x1;
                    let dy = by[l] - y1;
                    let dz = bz[l] - z1;
                    cl[0] += row[l] * (dx * dx + dy * dy + dz * dz).sqrt();
                }
                out.cost += cl.iter().map(|&c| c as f64).sum::<f64>();
                if job.sink == Sink::Grad {
                    grad_row(&[x1, y1, z1], row, bx, by, bz, &mut out.ga[r], &mut out.gb);
                }
            }
        }
    }
    out
}

/// `matchcostgrad` for one row: `Σ_l w_l (a_k − b_l) / sqrt(max(d2, 1e-20))` into `ga`, the
/// opposite into `gb` (SoA, f64).
#[inline]
fn grad_row(
    p: &Point,
    w: &[f32],
    bx: &[f32],
    by: &[f32],
    bz: &[f32],
    ga: &mut [f64; 3],
    gb: &mut [f64],
) {
    let m = w.len();
    let [x1, y1, z1] = *p;
    let (gbx, rest) = gb.split_at_mut(m);
    let (gby, gbz) = rest.split_at_mut(m);
    let mut g = [[0.0f32; 8]; 3];
    let body = m - m % 8;
    let term = |l: usize| {
        let dx = x1 - bx[l];
        let dy = y1 - by[l];
        let dz = z1 - bz[l];
        let inv = w[l] / (dx * dx + dy * dy + dz * dz).max(1e-20).sqrt();
        (dx * inv, dy * inv, dz * inv)
    };
    for c0 in (0..body).step_by(8) {
        let (gx8, gy8, gz8) = (&mut gbx[c0..c0 + 8], &mut gby[c0..c0 + 8], &mut gbz[c0..c0 + 8]);
        for q in 0..8 {
            let (ux, uy, uz) = term(c0 + q);
            g[0][q] += ux;
            g[1][q] += uy;
            g[2][q] += uz;
            gx8[q] -= ux as f64;
            gy8[q] -= uy as f64;
            gz8[q] -= uz as f64;
        }
    }
    for l in body..m {
        let (ux, uy, uz) = term(l);
        g[0][0] += ux;
        g[1][0] += uy;
        g[2][0] += uz;
        gbx[l] -= ux as f64;
        gby[l] -= uy as f64;
        gbz[l] -= uz as f64;
    }
    for c in 0..3 {
        ga[c] += g[c].iter().map(|&v| v as f64).sum::<f64>();
    }
}

struct Output {
    cost: f64,
    grad_a: Vec<[f64; 3]>,
    grad_b: Vec<[f64; 3]>,
    matching: Vec<f32>,
}

#[allow(clippy::needless_range_loop)]
fn run(a: &[Point], b: &[Point], opts: &ApproxOptions, sink: Sink) -> Result<Output, PointError> {
    check_cloud(a, "approxmatch a")?;
    check_cloud(b, "approxmatch b")?;
    if opts.threads == 0 {
        return Err(PointError::InvalidParameter {
            name: "threads",
            reason: "must be at least 1".into(),
        });
    }
    let (n, m) = (a.len(), b.len());
    let nm = n.checked_mul(m).ok_or(PointError::TooLarge {
        what: "approxmatch n·m",
        got: usize::MAX,
        max: MAX_DENSE_MATCH,
    })?;
    if sink == Sink::Match && nm > MAX_DENSE_MATCH {
        return Err(PointError::TooLarge {
            what: "approx_match dense match n·m",
            got: nm,
            max: MAX_DENSE_MATCH,
        });
    }
    let (multi_l, multi_r) =
        if n >= m { (1.0f32, n as f32 / m as f32) } else { (m as f32 / n as f32, 1.0f32) };
    let bs = Soa::new(b);
    let cached = nm.saturating_mul(4) <= opts.max_cache_bytes;
    // With room for the dense match too, accumulate it (as the kernel does) and take cost and
    // gradient from it once at the end, instead of per level.
    let dense = sink == Sink::Match || (cached && nm.saturating_mul(8) <= opts.max_cache_bytes);
    let mut cache: Vec<f32> = if cached { vec![0.0; nm] } else { Vec::new() };
    let mut matching: Vec<f32> = if dense { vec![0.0; nm] } else { Vec::new() };
    let row_rs = ranges(n, opts.threads);
    let col_rs = ranges(m, row_rs.len());
    let workers = row_rs.len();
    let shared = Shared {
        ratio_r: SharedF32::new(m, 0.0),
        rem_r: SharedF32::new(m, multi_r),
        partial: (0..workers).map(|_| SharedF32::new(m, 0.0)).collect(),
    };
    let job = Job { a, bs: &bs, m, sink, dense, multi_l, multi_r, simd: opts.simd };
    // Each worker gets its rows of the E cache and of the match.
    fn split<'v>(
        v: &'v mut [f32],
        on: bool,
        row_rs: &[(usize, usize)],
        m: usize,
    ) -> Vec<Option<&'v mut [f32]>> {
        let mut out: Vec<Option<&mut [f32]>> = Vec::new();
        if on {
            let mut rest = v;
            for &(s, e) in row_rs {
                let (head, tail) = rest.split_at_mut((e - s) * m);
                out.push(Some(head));
                rest = tail;
            }
        } else {
            out.resize_with(row_rs.len(), || None);
        }
        out
    }
    let cache_parts = split(&mut cache, cached, &row_rs, m);
    let match_parts = split(&mut matching, dense, &row_rs, m);
    let barrier = Barrier::new(workers);
    let outs: Vec<WorkerOut> = std::thread::scope(|sc| {
        let (job, shared, barrier, row_rs, col_rs) = (&job, &shared, &barrier, &row_rs, &col_rs);
        let mut it = cache_parts.into_iter().zip(match_parts).enumerate();
        let first = it.next();
        let handles: Vec<_> = it
            .map(|(t, (c, mr))| {
                sc.spawn(move || run_worker(job, t, row_rs[t], col_rs[t], c, mr, shared, barrier))
            })
            .collect();
        let mut outs = Vec::with_capacity(workers);
        if let Some((t, (c, mr))) = first {
            outs.push(run_worker(job, t, row_rs[t], col_rs[t], c, mr, shared, barrier));
        }
        for h in handles {
            outs.push(h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)));
        }
        outs
    });
    let mut cost = 0.0f64;
    let mut grad_a = Vec::new();
    let mut grad_b = if sink == Sink::Grad { vec![[0.0f64; 3]; m] } else { Vec::new() };
    for o in outs {
        cost += o.cost;
        if sink == Sink::Grad {
            grad_a.extend(o.ga);
            for (l, g) in grad_b.iter_mut().enumerate() {
                for c in 0..3 {
                    g[c] += o.gb[c * m + l];
                }
            }
        }
    }
    if sink != Sink::Match {
        matching = Vec::new();
    }
    Ok(Output { cost, grad_a, grad_b, matching })
}

fn cast3(v: Vec<[f64; 3]>) -> Vec<Point> {
    v.into_iter().map(|g| g.map(|x| x as f32)).collect()
}

/// approxmatch + matchcost: the EMD training loss of one cloud pair (a sum over the match; divide
/// by n for a per-point value). Does not store the match.
pub fn approxmatch_emd(a: &[Point], b: &[Point]) -> Result<f32, PointError> {
    approxmatch_emd_with(a, b, &ApproxOptions::default())
}

/// [`approxmatch_emd`] with explicit options.
pub fn approxmatch_emd_with(
    a: &[Point],
    b: &[Point],
    opts: &ApproxOptions,
) -> Result<f32, PointError> {
    Ok(run(a, b, opts, Sink::Cost)?.cost as f32)
}

/// approxmatch + matchcost with the `matchcostgrad` gradient (match held constant), accumulated
/// during the match passes: no dense match is stored.
pub fn approxmatch_emd_with_grad(a: &[Point], b: &[Point]) -> Result<EmdGrad, PointError> {
    approxmatch_emd_with_grad_with(a, b, &ApproxOptions::default())
}

/// [`approxmatch_emd_with_grad`] with explicit options.
pub fn approxmatch_emd_with_grad_with(
    a: &[Point],
    b: &[Point],
    opts: &ApproxOptions,
) -> Result<EmdGrad, PointError> {
    let o = run(a, b, opts, Sink::Grad)?;
    Ok(EmdGrad { cost: o.cost as f32, grad_a: cast3(o.grad_a), grad_b: cast3(o.grad_b) })
}

/// The dense approxmatch soft match (4·n·m bytes; refuses above [`MAX_DENSE_MATCH`] entries).
pub fn approx_match(a: &[Point], b: &[Point]) -> Result<ApproxMatch, PointError> {
    approx_match_with(a, b, &ApproxOptions::default())
}

/// [`approx_match`] with explicit options.
pub fn approx_match_with(
    a: &[Point],
    b: &[Point],
    opts: &ApproxOptions,
) -> Result<ApproxMatch, PointError> {
    let o = run(a, b, opts, Sink::Match)?;
    Ok(ApproxMatch { n: a.len(), m: b.len(), data: o.matching })
}

fn check_match(a: &[Point], b: &[Point], mt: &ApproxMatch) -> Result<(), PointError> {
    check_cloud(a, "match_cost a")?;
    check_cloud(b, "match_cost b")?;
    if mt.n != a.len() {
        return Err(PointError::SizeMismatch {
            what: "match rows vs a",
            expected: a.len(),
            got: mt.n,
        });
    }
    if mt.m != b.len() {
        return Err(PointError::SizeMismatch {
            what: "match columns vs b",
            expected: b.len(),
            got: mt.m,
        });
    }
    if mt.data.len() != mt.n * mt.m {
        return Err(PointError::SizeMismatch {
            what: "match data length",
            expected: mt.n * mt.m,
            got: mt.data.len(),
        });
    }
    Ok(())
}

/// `matchcost`: `Σ_kl match_kl · sqrt(d2_kl)` (f64 accumulation).
pub fn match_cost(a: &[Point], b: &[Point], mt: &ApproxMatch) -> Result<f32, PointError> {
    check_match(a, b, mt)?;
    let m = b.len();
    let mut cost = 0.0f64;
    for (k, p) in a.iter().enumerate() {
        for (l, q) in b.iter().enumerate() {
            cost += (mt.data[k * m + l] * crate::ops::knn::sq_dist(q, p).sqrt()) as f64;
        }
    }
    Ok(cost as f32)
}

/// `matchcostgrad`: gradient of [`match_cost`] w.r.t. `a` and `b`, the match held constant.
pub fn match_cost_grad(
    a: &[Point],
    b: &[Point],
    mt: &ApproxMatch,
) -> Result<(Vec<Point>, Vec<Point>), PointError> {
    check_match(a, b, mt)?;
    let m = b.len();
    let mut ga = vec![[0.0f64; 3]; a.len()];
    let mut gb = vec![[0.0f64; 3]; m];
    for (k, p) in a.iter().enumerate() {
        for (l, q) in b.iter().enumerate() {
            let w = mt.data[k * m + l];
            if w == 0.0 {
                continue;
            }
            let d = [p[0] - q[0], p[1] - q[1], p[2] - q[2]];
            let inv =
                w as f64 / ((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).max(1e-20) as f64).sqrt();
            for c in 0..3 {
                ga[k][c] += d[c] as f64 * inv;
                gb[l][c] -= d[c] as f64 * inv;
            }
        }
    }
    Ok((cast3(ga), cast3(gb)))
}
