//! The dense stage's inference path: every layer of a block of centres in one pass.
//!
//! The tensor path ([`super::dense::DenseStage::forward_autograd`]) runs each layer over the
//! whole cloud: at 16384 output points every intermediate is a fresh 8 MiB tensor written
//! once and read once, and the group gather, the offsets, the two group maxima and the
//! factorised first decoder layer are passes of their own. Here one task takes a block of
//! centres through the local MLP, its group max, the decoder's first layer for the four
//! copies and the rest of the decoder while everything is in L2 (the largest buffer is
//! `[64·k, 64]`, 128 KiB), and writes the block's output points once. Same arithmetic as the
//! tensor path up to the order of additions; `tests/dense_infer.rs` holds them to each other.
//! Written by hand: no crate has this stage.

use rayon::prelude::*;

use super::sgemm::{self, GemmError, Mat};

/// Weights or groups that do not fit the stage, or a product that failed.
#[derive(Debug, thiserror::Error)]
pub enum FusedError {
    #[error("fused dense stage: {0}")]
    Layout(String),
    #[error(transparent)]
    Gemm(#[from] GemmError),
}

/// Centres per task: 512 group rows at k = 8, 256 output rows at 4 copies.
const CENTRES_PER_BLOCK: usize = 64;
/// Rows per task of the global PointNet.
const GLOBAL_ROWS_PER_BLOCK: usize = 512;

/// One fully connected layer as plain values: `weight` `[out, in]` row-major, `bias` `[out]`.
#[derive(Debug, Clone)]
pub(crate) struct Dense {
    weight: Vec<f32>,
    /// `[in, out]`, for the layers with K ≤ 4 whose inner loop runs along the outputs.
    weight_t: Vec<f32>,
    bias: Vec<f32>,
    relu: bool,
}

impl Dense {
    pub fn new(weight: Vec<f32>, bias: Vec<f32>, relu: bool) -> Self {
        let (c_out, c_in) = (bias.len(), weight.len() / bias.len().max(1));
        let weight_t = (0..c_in * c_out).map(|i| weight[(i % c_out) * c_in + i / c_out]).collect();
        Self { weight, weight_t, bias, relu }
    }

    fn c_out(&self) -> usize {
        self.bias.len()
    }

    fn c_in(&self) -> usize {
        self.weight.len() / self.bias.len().max(1)
    }

    /// `out [rows, out] = act(x [rows, in] · Wᵀ + b)` on the calling thread.
    fn apply(&self, x: &[f32], rows: usize, out: &mut [f32]) -> Result<(), GemmError> {
        let (c_in, c_out) = (self.c_in(), self.c_out());
        let out = &mut out[..rows * c_out];
        if c_in <= 4 {
            // K = 3 (xyz in): a GEMM would spend more on packing than on the product.
            for (o, xr) in out.chunks_exact_mut(c_out).zip(x.chunks_exact(c_in)) {
                o.copy_from_slice(&self.bias);
                for (&xv, wrow) in xr.iter().zip(self.weight_t.chunks_exact(c_out)) {
                    for (ov, w) in o.iter_mut().zip(wrow) {
                        *ov += xv * w;
                    }
                }
                if self.relu {
                    o.iter_mut().for_each(|v| *v = v.max(0.0));
                }
            }
            return Ok(());
        }
        if c_out <= 4 {
            // N = 3 (xyz out): dot products along the contiguous rows of both operands.
            for (o, xr) in out.chunks_exact_mut(c_out).zip(x.chunks_exact(c_in)) {
                for ((ov, w), b) in o.iter_mut().zip(self.weight.chunks_exact(c_in)).zip(&self.bias)
                {
                    let s = dot(xr, w) + b;
                    *ov = if self.relu { s.max(0.0) } else { s };
                }
            }
            return Ok(());
        }
        let wt = Mat::row_major(&self.weight, c_out, c_in)?.t();
        sgemm::matmul_into_serial(out, Mat::row_major(&x[..rows * c_in], rows, c_in)?, wt, false)?;
        super::conv_geom::bias_act_rows(out, &self.bias, self.relu);
        Ok(())
    }
}

/// A dot product in eight lanes, so the compiler can keep it in vector registers.
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// A dense stage's weights, copied out of its tensors.
#[derive(Debug, Clone)]
pub(crate) struct StageWeights {
    pub global: Vec<Dense>,
    pub local: Vec<Dense>,
    /// The decoder; its first layer reads `[xyz | global | grid | local]`.
    pub decoder: Vec<Dense>,
    /// The folding grid, `[upsample, 2]`.
    pub grid: Vec<f32>,
    pub upsample: usize,
    pub k: usize,
    /// Add each copy's input point to the decoder's output (`Config::residual`).
    pub residual: bool,
}

/// Scratch buffers of one task, reused across its blocks.
#[derive(Default)]
struct Scratch {
    input: Vec<f32>,
    a: Vec<f32>,
    b: Vec<f32>,
    local: Vec<f32>,
    per_point: Vec<f32>,
}

fn grow(v: &mut Vec<f32>, len: usize) -> &mut [f32] {
    if v.len() < len {
        v.resize(len, 0.0);
    }
    &mut v[..len]
}

/// Runs `layers` over `x` (`rows` rows) through the two ping-pong buffers; the result is in
/// the returned buffer.
fn run_layers<'s>(
    layers: &[Dense],
    x: &[f32],
    rows: usize,
    a: &'s mut Vec<f32>,
    b: &'s mut Vec<f32>,
) -> Result<&'s [f32], GemmError> {
    let widest = layers.iter().map(Dense::c_out).max().unwrap_or(0).max(x.len() / rows.max(1));
    grow(a, rows * widest);
    grow(b, rows * widest);
    let Some((first, rest)) = layers.split_first() else {
        a[..x.len()].copy_from_slice(x);
        return Ok(&a[..x.len()]);
    };
    first.apply(x, rows, a)?;
    let (mut src, mut dst, mut width) = (a, b, first.c_out());
    for l in rest {
        l.apply(&src[..rows * width], rows, dst)?;
        width = l.c_out();
        std::mem::swap(&mut src, &mut dst);
    }
    Ok(&src[..rows * width])
}

impl StageWeights {
    /// (global width, local width, first decoder width), checked against each other.
    fn check(&self) -> Result<(usize, usize, usize), FusedError> {
        let g = self.global.last().map_or(0, Dense::c_out);
        let l = self.local.last().map_or(0, Dense::c_out);
        let first =
            self.decoder.first().ok_or_else(|| FusedError::Layout("no decoder layers".into()))?;
        if first.c_in() != 3 + g + 2 + l
            || self.grid.len() != self.upsample * 2
            || self.decoder.last().map(Dense::c_out) != Some(3)
        {
            return Err(FusedError::Layout(format!(
                "decoder input {} for xyz 3 + global {g} + grid 2 + local {l}, grid of {} values for {} copies, output {:?}",
                first.c_in(),
                self.grid.len(),
                self.upsample,
                self.decoder.last().map(Dense::c_out)
            )));
        }
        Ok((g, l, first.c_out()))
    }

    /// `pts` `[B·N, 3]` (batch-major), the ball-query groups (`centres` `[B·N]`, `members`
    /// `[B·N·k]`, indices into the flat cloud) → `[B·N·upsample, 3]`, output `upsample·i + g`.
    pub fn forward(
        &self,
        pts: &[f32],
        batch: usize,
        centres: &[u32],
        members: &[u32],
    ) -> Result<Vec<f32>, FusedError> {
        let (gw, lw, c1) = self.check()?;
        let (k, up) = (self.k, self.upsample);
        let total = pts.len() / 3;
        let n = total / batch.max(1);
        if centres.len() != total
            || members.len() != total * k
            || n * batch != total
            || pts.len() != total * 3
        {
            return Err(FusedError::Layout(format!(
                "{} values for {batch} clouds, {} centres, {} group members (k = {k})",
                pts.len(),
                centres.len(),
                members.len()
            )));
        }
        // Every index is checked once here, so the block loop can index freely.
        if let Some(&bad) = centres.iter().chain(members).find(|&&i| i as usize >= total) {
            return Err(FusedError::Layout(format!(
                "group index {bad} outside the {total} points"
            )));
        }
        let first = &self.decoder[0];
        let cin1 = first.c_in();
        let w_at = |j: usize, c: usize| first.weight[j * cin1 + c];
        // The grid part of the first decoder layer, one row per copy: [up, c1].
        let per_copy: Vec<f32> = (0..up)
            .flat_map(|g| (0..c1).map(move |j| (g, j)))
            .map(|(g, j)| {
                self.grid[2 * g] * w_at(j, 3 + gw) + self.grid[2 * g + 1] * w_at(j, 3 + gw + 1)
            })
            .collect();
        // The local part's weight as a [lw, c1] view of the first layer (its transpose in place).
        let w_loc = Mat::strided(&first.weight[3 + gw + 2..], c1, lw, cin1, 1)?.t();

        let mut out = vec![0f32; total * up * 3];
        out.par_chunks_mut(n * up * 3).zip(pts.par_chunks(n * 3)).enumerate().try_for_each(
            |(bi, (out_b, pts_b))| {
                // Global feature of this cloud, then its part of the first decoder layer plus the
                // bias: [c1], shared by every point of the cloud.
                let global = self.global_feature(pts_b, n)?;
                let shared: Vec<f32> = (0..c1)
                    .map(|j| {
                        first.bias[j] + (0..gw).map(|c| global[c] * w_at(j, 3 + c)).sum::<f32>()
                    })
                    .collect();
                let base = bi * n;
                out_b.par_chunks_mut(CENTRES_PER_BLOCK * up * 3).enumerate().try_for_each_init(
                    Scratch::default,
                    |s, (blk, out_blk)| {
                        let i0 = base + blk * CENTRES_PER_BLOCK;
                        let cn = out_blk.len() / (up * 3);
                        let rows = cn * k;
                        // Offsets of each group member from its centre: [cn·k, 3].
                        let offsets = grow(&mut s.input, rows * 3);
                        for i in 0..cn {
                            let c = centres[i0 + i] as usize;
                            for (j, &m) in
                                members[(i0 + i) * k..(i0 + i + 1) * k].iter().enumerate()
                            {
                                for t in 0..3 {
                                    offsets[(i * k + j) * 3 + t] =
                                        pts[m as usize * 3 + t] - pts[c * 3 + t];
                                }
                            }
                        }
                        let feat = run_layers(
                            &self.local,
                            &s.input[..rows * 3],
                            rows,
                            &mut s.a,
                            &mut s.b,
                        )?; // [cn·k, lw]
                        // Max over each group: [cn, lw].
                        let local = grow(&mut s.local, cn * lw);
                        for (l, group) in local.chunks_exact_mut(lw).zip(feat.chunks_exact(k * lw))
                        {
                            l.copy_from_slice(&group[..lw]);
                            for row in group.chunks_exact(lw).skip(1) {
                                l.iter_mut().zip(row).for_each(|(a, &b)| *a = a.max(b));
                            }
                        }
                        // First decoder layer per point: xyz part + local part + the shared part.
                        let pp = grow(&mut s.per_point, cn * c1);
                        sgemm::matmul_into_serial(
                            pp,
                            Mat::row_major(local, cn, lw)?,
                            w_loc,
                            false,
                        )?;
                        for (i, row) in pp.chunks_exact_mut(c1).enumerate() {
                            let p = &pts[(i0 + i) * 3..(i0 + i) * 3 + 3];
                            for (j, v) in row.iter_mut().enumerate() {
                                *v += shared[j]
                                    + p[0] * w_at(j, 0)
                                    + p[1] * w_at(j, 1)
                                    + p[2] * w_at(j, 2);
                            }
                        }
                        // The copies: h[up·i + g] = relu(pp[i] + per_copy[g]), [cn·up, c1].
                        let h = grow(&mut s.input, cn * up * c1);
                        for (i, row) in pp.chunks_exact(c1).enumerate() {
                            for g in 0..up {
                                let dst = &mut h[(i * up + g) * c1..(i * up + g + 1) * c1];
                                for ((d, &a), &b) in
                                    dst.iter_mut().zip(row).zip(&per_copy[g * c1..(g + 1) * c1])
                                {
                                    *d = (a + b).max(0.0);
                                }
                            }
                        }
                        let xyz = run_layers(
                            &self.decoder[1..],
                            &s.input[..cn * up * c1],
                            cn * up,
                            &mut s.a,
                            &mut s.b,
                        )?;
                        out_blk.copy_from_slice(xyz);
                        if self.residual {
                            for (i, copies) in out_blk.chunks_exact_mut(up * 3).enumerate() {
                                let p = &pts[(i0 + i) * 3..(i0 + i) * 3 + 3];
                                copies
                                    .chunks_exact_mut(3)
                                    .for_each(|q| q.iter_mut().zip(p).for_each(|(q, &p)| *q += p));
                            }
                        }
                        Ok::<_, FusedError>(())
                    },
                )
            },
        )?;
        Ok(out)
    }

    /// Max over the points of the global PointNet's output: `[gw]`.
    fn global_feature(&self, pts: &[f32], n: usize) -> Result<Vec<f32>, GemmError> {
        let gw = self.global.last().map_or(0, Dense::c_out);
        pts[..n * 3]
            .par_chunks(GLOBAL_ROWS_PER_BLOCK * 3)
            .try_fold(
                || (vec![f32::NEG_INFINITY; gw], Scratch::default()),
                |(mut best, mut s), chunk| {
                    let feat =
                        run_layers(&self.global, chunk, chunk.len() / 3, &mut s.a, &mut s.b)?;
                    for row in feat.chunks_exact(gw) {
                        best.iter_mut().zip(row).for_each(|(a, &b)| *a = a.max(b));
                    }
                    Ok((best, s))
                },
            )
            .map(|r| r.map(|(best, _)| best))
            .try_reduce(
                || vec![f32::NEG_INFINITY; gw],
                |mut a, b| {
                    a.iter_mut().zip(&b).for_each(|(a, &b)| *a = a.max(b));
                    Ok(a)
                },
            )
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    fn layer(c_in: usize, c_out: usize, relu: bool) -> Dense {
        Dense::new(
            (0..c_in * c_out).map(|i| (i as f32 * 0.37).sin()).collect(),
            vec![0.1; c_out],
            relu,
        )
    }

    fn stage() -> StageWeights {
        StageWeights {
            global: vec![layer(3, 4, true)],
            local: vec![layer(3, 4, true)],
            decoder: vec![layer(3 + 4 + 2 + 4, 5, true), layer(5, 3, false)],
            grid: vec![-0.1, -0.1, 0.1, -0.1, -0.1, 0.1, 0.1, 0.1],
            upsample: 4,
            k: 2,
            residual: false,
        }
    }

    #[test]
    fn groups_and_weights_that_do_not_fit_are_errors() {
        let s = stage();
        let pts = [0.0, 0.0, 0.0, 0.1, 0.0, 0.0];
        assert_eq!(s.forward(&pts, 1, &[0, 1], &[0, 1, 1, 0]).unwrap().len(), 2 * 4 * 3);
        let err = s.forward(&pts, 1, &[0, 1], &[0, 1, 1, 5]).unwrap_err().to_string();
        assert!(err.contains("group index 5"), "{err}");
        assert!(s.forward(&pts, 1, &[0, 1], &[0, 1, 1]).is_err());
        assert!(s.forward(&pts[..5], 1, &[0, 1], &[0, 1, 1, 0]).is_err());
        assert!(s.forward(&pts, 2, &[0, 1], &[0, 1, 1, 0]).is_ok(), "two clouds of one point");
        assert!(s.forward(&pts, 3, &[0, 1], &[0, 1, 1, 0]).is_err());
        let bad = StageWeights { decoder: vec![layer(12, 5, true), layer(5, 3, false)], ..stage() };
        assert!(
            bad.forward(&pts, 1, &[0, 1], &[0, 1, 1, 0])
                .unwrap_err()
                .to_string()
                .contains("decoder input 12")
        );
    }
}
