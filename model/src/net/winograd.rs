//! Winograd F(2×2, 3×3) for the stride-1 3×3 convs at inference (Lavin & Gray, 2016).
//!
//! Each 2×2 block of outputs is 16 products in a transformed space instead of 36, so the
//! GEMMs do 2.25× fewer multiply-adds than im2col's: one `[tiles, C] · [C, N]` product per
//! transformed position. Worth it where `C` is wide enough for the GEMM to run near peak
//! (BENCHMARKS.md, "Winograd"); the narrow first layers keep im2col. The transformed weights
//! (16/9 the size of the kernel) are built once per loaded layer. Inference only: training
//! keeps the im2col op and its exact gradient. Written by hand: no Rust crate does this.
//!
//! Transforms (F(2,3)): `V = Bᵀ d B` on each 4×4 input tile `d`, `U = G g Gᵀ` on each kernel,
//! `Y = Aᵀ (U ⊙ V) A`, with
//! `Bᵀ = [1 0 -1 0; 0 1 1 0; 0 -1 1 0; 0 1 0 -1]`, `G = [1 0 0; ½ ½ ½; ½ -½ ½; 0 0 1]`,
//! `Aᵀ = [1 1 1 0; 0 1 -1 -1]`.

use rayon::prelude::*;

use super::conv_geom::ConvGeom;
use super::sgemm::{self, GemmError, Mat};

/// A kernel or input that does not fit the transform, or a product that failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WinogradError {
    #[error("winograd: {0}")]
    Shape(String),
    #[error(transparent)]
    Gemm(#[from] GemmError),
}

/// Transformed positions per tile.
const POS: usize = 16;
/// Roughly the values of one tile block's transformed input and products (1 MiB), so a block
/// stays in L2 or close to it (`POS · tiles · (C + N)` ≤ this; measured best of 2¹⁷–2²⁰).
const BLOCK_VALUES: usize = 1 << 18;
/// The fewest tiles a block may have, so each GEMM still amortises packing `U`.
const MIN_BLOCK_TILES: usize = 16;

/// `U = G g Gᵀ` of a `[3, 3, C, N]` (HWIO) kernel, stored `[16, C, N]`.
pub struct WinogradWeights {
    u: Vec<f32>,
    c: usize,
    n: usize,
}

impl std::fmt::Debug for WinogradWeights {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "WinogradWeights {{ 16 × {} × {} }}", self.c, self.n)
    }
}

impl WinogradWeights {
    pub fn new(w: &[f32], c: usize, n: usize) -> Result<Self, WinogradError> {
        if w.len() != 9 * c * n {
            return Err(WinogradError::Shape(format!(
                "a 3×3×{c}×{n} kernel has {} values, not {}",
                w.len(),
                9 * c * n
            )));
        }
        let mut u = vec![0f32; POS * c * n];
        let tap = |ky: usize, kx: usize, ci: usize| {
            &w[((ky * 3 + kx) * c + ci) * n..((ky * 3 + kx) * c + ci + 1) * n]
        };
        for ci in 0..c {
            for j in 0..n {
                let g = |ky, kx| tap(ky, kx, ci)[j];
                // G g: 4 × 3.
                let gg: [[f32; 3]; 4] = {
                    let col = |kx| {
                        let (g0, g1, g2) = (g(0, kx), g(1, kx), g(2, kx));
                        [g0, 0.5 * (g0 + g1 + g2), 0.5 * (g0 - g1 + g2), g2]
                    };
                    let cols = [col(0), col(1), col(2)];
                    std::array::from_fn(|r| [cols[0][r], cols[1][r], cols[2][r]])
                };
                // (G g) Gᵀ: 4 × 4.
                for (r, row) in gg.iter().enumerate() {
                    let (a0, a1, a2) = (row[0], row[1], row[2]);
                    let vals = [a0, 0.5 * (a0 + a1 + a2), 0.5 * (a0 - a1 + a2), a2];
                    for (s, v) in vals.into_iter().enumerate() {
                        u[((r * 4 + s) * c + ci) * n + j] = v;
                    }
                }
            }
        }
        Ok(Self { u, c, n })
    }
}

/// Tiles of 2×2 outputs over the whole batch.
struct Tiling {
    ty: usize,
    tx: usize,
    total: usize,
}

impl Tiling {
    fn of(g: &ConvGeom) -> Self {
        let (ty, tx) = (g.out_h.div_ceil(2), g.out_w.div_ceil(2));
        Self { ty, tx, total: g.batch * ty * tx }
    }

    /// (image, tile row, tile column) of tile `t`.
    fn at(&self, t: usize) -> (usize, usize, usize) {
        (t / (self.ty * self.tx), (t / self.tx) % self.ty, t % self.tx)
    }
}

/// `V` of tiles `first..first + tiles` into `v` `[16, tiles, C]`, a whole channel vector at
/// a time (slice arithmetic the compiler vectorises).
fn input_transform(
    g: &ConvGeom,
    tl: &Tiling,
    x: &[f32],
    first: usize,
    tiles: usize,
    v: &mut [f32],
) {
    let c = g.channels;
    let zeros = vec![0f32; c];
    let mut r = vec![0f32; POS * c]; // Bᵀ d, row-major 4 × 4 of channel vectors
    for t in 0..tiles {
        let (b, ty, tx) = tl.at(first + t);
        let image = &x[b * g.height * g.width * c..(b + 1) * g.height * g.width * c];
        // The 4×4 input patch at rows 2ty − 1 .. 2ty + 2 (SAME padding of 1), zero outside.
        let px = |i: usize, j: usize| -> &[f32] {
            let (y, xx) = ((2 * ty + i).wrapping_sub(1), (2 * tx + j).wrapping_sub(1));
            if y < g.height && xx < g.width {
                &image[(y * g.width + xx) * c..(y * g.width + xx + 1) * c]
            } else {
                &zeros
            }
        };
        // Bᵀ d, column by column: rows d0 − d2, d1 + d2, d2 − d1, d1 − d3.
        for j in 0..4 {
            let (d0, d1, d2, d3) = (px(0, j), px(1, j), px(2, j), px(3, j));
            let (r01, r23) = r.split_at_mut(8 * c);
            let (r0, r1) = r01.split_at_mut(4 * c);
            let (r2, r3) = r23.split_at_mut(4 * c);
            let s = j * c..(j + 1) * c;
            for ((((((o0, o1), o2), o3), &a), &b), (&cc, &d)) in r0[s.clone()]
                .iter_mut()
                .zip(&mut r1[s.clone()])
                .zip(&mut r2[s.clone()])
                .zip(&mut r3[s])
                .zip(d0)
                .zip(d1)
                .zip(d2.iter().zip(d3))
            {
                *o0 = a - cc;
                *o1 = b + cc;
                *o2 = cc - b;
                *o3 = b - d;
            }
        }
        // (Bᵀ d) B, row by row, into V.
        for i in 0..4 {
            let row = &r[i * 4 * c..(i + 1) * 4 * c];
            let (e0, e1, e2, e3) = (&row[..c], &row[c..2 * c], &row[2 * c..3 * c], &row[3 * c..]);
            let at = |j: usize| ((i * 4 + j) * tiles + t) * c;
            // Positions i·4 + 0..4 are `tiles · c` apart: four disjoint channel vectors.
            let (lo, hi) = v.split_at_mut(at(2));
            let (v0, v1) = lo.split_at_mut(at(1));
            let (v2, v3) = hi.split_at_mut(at(3) - at(2));
            let (v0, v1, v2, v3) =
                (&mut v0[at(0)..at(0) + c], &mut v1[..c], &mut v2[..c], &mut v3[..c]);
            for ((((((o0, o1), o2), o3), &a), &b), (&cc, &d)) in v0
                .iter_mut()
                .zip(v1.iter_mut())
                .zip(v2.iter_mut())
                .zip(v3.iter_mut())
                .zip(e0)
                .zip(e1)
                .zip(e2.iter().zip(e3))
            {
                *o0 = a - cc;
                *o1 = b + cc;
                *o2 = cc - b;
                *o3 = b - d;
            }
        }
    }
}

/// `Y = Aᵀ M A` of tiles `first..` from `m` `[16, tiles, N]`, plus bias and ReLU, into the
/// NHWC output, a whole channel vector at a time.
#[allow(clippy::too_many_arguments)]
fn output_transform(
    g: &ConvGeom,
    tl: &Tiling,
    m: &[f32],
    first: usize,
    tiles: usize,
    bias: &[f32],
    relu: bool,
    y: &mut OutRows,
) {
    let n = bias.len();
    let mut r = vec![0f32; 8 * n]; // Aᵀ M: 2 × 4 of channel vectors
    let mut px = vec![0f32; n];
    for t in 0..tiles {
        let (b, ty, tx) = tl.at(first + t);
        let mrow = |p: usize| &m[(p * tiles + t) * n..(p * tiles + t + 1) * n];
        // Aᵀ M, column by column: m0 + m1 + m2 and m1 − m2 − m3 down each column.
        for col in 0..4 {
            let (m0, m1, m2, m3) = (mrow(col), mrow(4 + col), mrow(8 + col), mrow(12 + col));
            let (top, bottom) = r.split_at_mut(4 * n);
            for ((((o0, o1), &a), &b), (&cc, &d)) in top[col * n..(col + 1) * n]
                .iter_mut()
                .zip(&mut bottom[col * n..(col + 1) * n])
                .zip(m0)
                .zip(m1)
                .zip(m2.iter().zip(m3))
            {
                *o0 = a + b + cc;
                *o1 = b - cc - d;
            }
        }
        for i in 0..2 {
            let oy = 2 * ty + i;
            if oy >= g.out_h {
                continue;
            }
            let row = &r[i * 4 * n..(i + 1) * 4 * n];
            let (e0, e1, e2, e3) = (&row[..n], &row[n..2 * n], &row[2 * n..3 * n], &row[3 * n..]);
            for jj in 0..2 {
                let ox = 2 * tx + jj;
                if ox >= g.out_w {
                    continue;
                }
                for ((((o, &a), &b), &cc), (&d, &bi)) in
                    px.iter_mut().zip(e0).zip(e1).zip(e2).zip(e3.iter().zip(bias))
                {
                    let s = if jj == 0 { a + b + cc } else { b - cc - d } + bi;
                    *o = if relu { s.max(0.0) } else { s };
                }
                y.pixel(b, oy, ox).copy_from_slice(&px);
            }
        }
    }
}

/// The output map, written by tile blocks that each own whole rows of tiles' pixels. Blocks
/// run in parallel over disjoint pixels, so each gets its own `OutRows` over a disjoint slice.
struct OutRows<'a> {
    data: &'a mut [f32],
    /// Index in the whole output of `data[0]`.
    offset: usize,
    g: ConvGeom,
    n: usize,
}

impl OutRows<'_> {
    fn pixel(&mut self, b: usize, oy: usize, ox: usize) -> &mut [f32] {
        let at = ((b * self.g.out_h + oy) * self.g.out_w + ox) * self.n - self.offset;
        &mut self.data[at..at + self.n]
    }
}

/// Tiles per block: the L2 budget, at least [`MIN_BLOCK_TILES`], a whole number of tile rows
/// so that blocks write disjoint output rows.
fn block_tiles(tl: &Tiling, c: usize, n: usize) -> usize {
    let want = (BLOCK_VALUES / (POS * (c + n))).max(MIN_BLOCK_TILES);
    (want / tl.tx).max(1) * tl.tx
}

/// Conv 3×3, stride 1, TF SAME, NHWC `x` `[B, H, W, C]` → `[B, H, W, N]`, with bias and ReLU.
pub fn conv3x3(
    g: &ConvGeom,
    x: &[f32],
    w: &WinogradWeights,
    bias: &[f32],
    relu: bool,
) -> Result<Vec<f32>, WinogradError> {
    let (c, n) = (w.c, w.n);
    if g.kernel != 3
        || g.stride != 1
        || g.channels != c
        || bias.len() != n
        || x.len() != g.batch * g.height * g.width * c
    {
        return Err(WinogradError::Shape(format!(
            "{g:?} with {} input values and {} biases does not fit a 3×3 stride-1 {c}→{n} kernel",
            x.len(),
            bias.len()
        )));
    }
    let tl = Tiling::of(g);
    let mut y = vec![0f32; g.batch * g.out_h * g.out_w * n];
    let per = block_tiles(&tl, c, n);
    let threads = rayon::current_num_threads().max(1);
    let u = |p: usize| Mat::row_major(&w.u[p * c * n..(p + 1) * c * n], c, n);
    if tl.total >= 2 * threads * per {
        // Many blocks: one per task, each end to end on its thread while it is in cache.
        // A block of whole tile rows covers output rows 2·ty0 .. 2·ty1 of one image.
        let rows_per_block = 2 * per / tl.tx; // output rows
        let row_len = g.out_w * n;
        let image_rows = g.out_h;
        let blocks_per_image = tl.ty.div_ceil(per / tl.tx);
        let mut chunks: Vec<(usize, &mut [f32])> = Vec::new();
        for (b, image) in y.chunks_mut(image_rows * row_len).enumerate() {
            for (k, part) in image.chunks_mut(rows_per_block * row_len).enumerate() {
                chunks.push((b * blocks_per_image + k, part));
            }
        }
        chunks.into_par_iter().try_for_each_init(
            || (vec![0f32; POS * per * c], vec![0f32; POS * per * n]),
            |(v, m), (blk, out)| {
                let (b, k) = (blk / blocks_per_image, blk % blocks_per_image);
                let first = b * tl.ty * tl.tx + k * per;
                let tiles = per.min((b + 1) * tl.ty * tl.tx - first);
                let (v, m) = (&mut v[..POS * tiles * c], &mut m[..POS * tiles * n]);
                input_transform(g, &tl, x, first, tiles, v);
                for p in 0..POS {
                    let vp = Mat::row_major(&v[p * tiles * c..(p + 1) * tiles * c], tiles, c)?;
                    sgemm::matmul_into_serial(
                        &mut m[p * tiles * n..(p + 1) * tiles * n],
                        vp,
                        u(p)?,
                        false,
                    )?;
                }
                let offset = (b * image_rows + k * rows_per_block) * row_len;
                output_transform(
                    g,
                    &tl,
                    m,
                    first,
                    tiles,
                    bias,
                    relu,
                    &mut OutRows { data: out, offset, g: *g, n },
                );
                Ok::<_, WinogradError>(())
            },
        )?;
    } else {
        // Few tiles (the 16² and 8² maps): all of them at once, the 16 products in parallel.
        let tiles = tl.total;
        let mut v = vec![0f32; POS * tiles * c];
        let mut m = vec![0f32; POS * tiles * n];
        input_transform(g, &tl, x, 0, tiles, &mut v);
        m.par_chunks_mut(tiles * n).zip(v.par_chunks(tiles * c)).enumerate().try_for_each(
            |(p, (mp, vp))| {
                sgemm::matmul_into_serial(mp, Mat::row_major(vp, tiles, c)?, u(p)?, false)
            },
        )?;
        output_transform(
            g,
            &tl,
            &m,
            0,
            tiles,
            bias,
            relu,
            &mut OutRows { data: &mut y, offset: 0, g: *g, n },
        );
    }
    Ok(y)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::net::conv::conv_gemm;
    use crate::net::conv_geom::bias_act_rows;

    fn values(len: usize, seed: u32) -> Vec<f32> {
        (0..len)
            .map(|i| {
                ((i as u32).wrapping_mul(2654435761).wrapping_add(seed) >> 8) as f32
                    / (1u32 << 24) as f32
                    - 0.5
            })
            .collect()
    }

    /// Winograd against the im2col product (itself checked against candle's conv2d in
    /// tests/conv.rs), on both schedules (all tiles at once, and blocks of tile rows on a
    /// 3-thread pool), odd sizes (a half-empty last tile row and column) and a batch of two.
    #[test]
    fn winograd_matches_im2col() {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap();
        pool.install(|| {
            for (b, h, w, c, n) in [
                (1, 8, 8, 16, 8),
                (2, 9, 7, 5, 6),
                (2, 20, 20, 300, 300),
                (1, 21, 19, 300, 260),
                (3, 1, 1, 4, 3),
            ] {
                let g = ConvGeom::same(b, h, w, c, 3, 1);
                let x = values(b * h * w * c, 1);
                let wt = values(9 * c * n, 2);
                let bias = values(n, 3);
                let want =
                    conv_gemm(&g, &x, &wt, n, &|rows| bias_act_rows(rows, &bias, false)).unwrap();
                let ww = WinogradWeights::new(&wt, c, n).unwrap();
                let got = conv3x3(&g, &x, &ww, &bias, false).unwrap();
                let scale = want.iter().fold(0f32, |m, v| m.max(v.abs()));
                let err = got.iter().zip(&want).fold(0f32, |m, (a, b)| m.max((a - b).abs()));
                assert!(
                    err <= 2e-6 * scale.max(1.0) * (c as f32).sqrt(),
                    "{b}×{h}×{w}×{c}→{n}: max error {err} (scale {scale})"
                );
                let relu = conv3x3(&g, &x, &ww, &bias, true).unwrap();
                assert!(relu.iter().zip(&got).all(|(r, v)| *r == v.max(0.0)), "ReLU");
            }
        });
    }

    #[test]
    fn shapes_that_do_not_fit_are_errors() {
        assert!(WinogradWeights::new(&[0.0; 10], 1, 1).is_err());
        let ww = WinogradWeights::new(&[0.0; 9 * 2 * 3], 2, 3).unwrap();
        let g = ConvGeom::same(1, 4, 4, 2, 3, 1);
        assert!(conv3x3(&g, &[0.0; 31], &ww, &[0.0; 3], true).is_err());
        assert!(conv3x3(&g, &[0.0; 32], &ww, &[0.0; 2], true).is_err());
        assert!(
            conv3x3(&ConvGeom::same(1, 4, 4, 2, 3, 2), &[0.0; 32], &ww, &[0.0; 3], true).is_err()
        );
        assert_eq!(conv3x3(&g, &[0.0; 32], &ww, &[1.0; 3], true).unwrap(), vec![1.0; 48]);
    }
}
