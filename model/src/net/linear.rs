//! A fully connected layer with its bias and ReLU fused into one op: the dense stages' MLPs.
//!
//! candle's `Linear` on `[B, N, C]` is a batched matmul against a broadcast transposed weight,
//! then a broadcast bias add and a ReLU, each a pass over a `[B·N, C_out]` tensor (8 MiB per
//! layer at 16384 points); its backward adds as many again. Here the product goes straight to
//! the `gemm` crate with the weight's transpose read in place, in row blocks that get their
//! bias and ReLU while they are in cache (BENCHMARKS.md, "AVX-512 GEMM"). The variables and
//! their initialisation are candle's `linear` (`weight` `[out, in]`, `bias` `[out]`), so
//! checkpoints are unchanged.

use candle_core::{CpuStorage, CustomOp2, CustomOp3, DType, Layout, Module, Result, Shape, Tensor};
use candle_nn::VarBuilder;

use super::conv::{ColumnSum, ReluMask};
use super::conv_geom::{bias_act, bias_act_rows, contiguous_f32, gemm_err, rows_per_task};
use super::sgemm::{self, GemmError, Mat};

/// Rows per block when a product is split into row blocks (one thread each).
const BLOCK_ROWS: usize = 256;

/// `y = act(x·Wᵀ + b)` on the last dimension of `x`.
#[derive(Debug, Clone)]
pub struct FusedLinear {
    weight: Tensor,
    bias: Tensor,
    relu: bool,
}

impl FusedLinear {
    /// candle's `linear(c_in, c_out, vb)` variables, with or without a ReLU after.
    pub fn new(c_in: usize, c_out: usize, relu: bool, vb: VarBuilder) -> Result<Self> {
        let l = candle_nn::linear(c_in, c_out, vb)?;
        let bias =
            l.bias().cloned().ok_or_else(|| candle_core::Error::Msg("linear: no bias".into()))?;
        Ok(Self { weight: l.weight().clone(), bias, relu })
    }

    /// `[out, in]`.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    pub fn bias(&self) -> &Tensor {
        &self.bias
    }

    /// Whether a ReLU follows.
    pub fn relu(&self) -> bool {
        self.relu
    }

    /// candle's `Linear` then ReLU, under candle's autograd: the reference this op is tested
    /// against.
    pub fn forward_reference(&self, xs: &Tensor) -> Result<Tensor> {
        let y = candle_nn::Linear::new(self.weight.clone(), Some(self.bias.clone())).forward(xs)?;
        if self.relu { y.relu() } else { Ok(y) }
    }
}

impl Module for FusedLinear {
    /// `[…, in]` → `[…, out]`.
    fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        if xs.dtype() != DType::F32 || self.weight.dtype() != DType::F32 || !xs.device().is_cpu() {
            // The fused op is f32 on the CPU (the f64 gradient checks take candle's path).
            return self.forward_reference(xs);
        }
        let (c_out, c_in) = self.weight.dims2()?;
        let dims = xs.dims();
        if dims.last() != Some(&c_in) {
            return Err(candle_core::Error::Msg(format!(
                "linear: input {dims:?}, weight expects {c_in} features"
            )));
        }
        let mut out_dims = dims.to_vec();
        if let Some(last) = out_dims.last_mut() {
            *last = c_out;
        }
        let rows = xs.elem_count() / c_in.max(1);
        let xs = xs.contiguous()?.reshape((rows, c_in))?;
        let op = LinearOp { relu: self.relu };
        let ys = if self.weight.is_variable() || self.bias.is_variable() || xs.track_op() {
            xs.apply_op3(&self.weight, &self.bias, op)?
        } else {
            xs.apply_op3_no_bwd(&self.weight.contiguous()?, &self.bias.contiguous()?, &op)?
        };
        ys.reshape(out_dims)
    }
}

/// `x [M, in]`, `w [out, in]`, `b [out]` → `act(x·wᵀ + b)` `[M, out]`.
fn linear_forward(
    x: &[f32],
    w: &[f32],
    bias: &[f32],
    relu: bool,
) -> std::result::Result<Vec<f32>, GemmError> {
    use rayon::prelude::*;
    let n = bias.len();
    let c_in = w.len() / n.max(1);
    let m = x.len() / c_in.max(1);
    let wt = Mat::row_major(w, n, c_in)?.t();
    let threads = rayon::current_num_threads();
    if m < 2 * threads * BLOCK_ROWS {
        let mut y = sgemm::matmul(Mat::row_major(x, m, c_in)?, wt)?;
        bias_act(&mut y, bias, relu);
        return Ok(y);
    }
    let mut y = vec![0f32; m * n];
    y.par_chunks_mut(BLOCK_ROWS * n).zip(x.par_chunks(BLOCK_ROWS * c_in)).try_for_each(
        |(out, x)| {
            sgemm::matmul_into_serial(out, Mat::row_major(x, x.len() / c_in, c_in)?, wt, false)?;
            bias_act_rows(out, bias, relu);
            Ok::<_, GemmError>(())
        },
    )?;
    Ok(y)
}

struct LinearOp {
    relu: bool,
}

impl CustomOp3 for LinearOp {
    fn name(&self) -> &'static str {
        if self.relu { "linear-relu" } else { "linear" }
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
        bs: &CpuStorage,
        bl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(xs, xl, self.name())?;
        let w = contiguous_f32(ws, wl, self.name())?;
        let bias = contiguous_f32(bs, bl, self.name())?;
        let (m, c_in) = xl.shape().dims2()?;
        let n = bias.len();
        if wl.dims() != [n, c_in] {
            return Err(candle_core::Error::Msg(format!(
                "{}: input {:?} / weight {:?} / bias {n}",
                self.name(),
                xl.dims(),
                wl.dims()
            )));
        }
        let y = linear_forward(x, w, bias, self.relu).map_err(gemm_err)?;
        Ok((CpuStorage::F32(y), Shape::from((m, n))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let dy =
            if self.relu { grad.apply_op2_no_bwd(&res.contiguous()?, &ReluMask)? } else { grad }; // [M, out]
        let db = dy.apply_op1_no_bwd(&ColumnSum)?;
        let dw = dy.apply_op2_no_bwd(&x.detach().contiguous()?, &LinearWeightGrad)?; // [out, in]
        let dx = if x.track_op() {
            Some(dy.apply_op2_no_bwd(&w.detach().contiguous()?, &LinearInputGrad)?)
        } else {
            None
        };
        Ok((dx, Some(dw), Some(db)))
    }
}

/// dW = dY'ᵀ·X `[out, in]`: per-thread partial sums over row blocks when there are many rows
/// (the inner dimension is B·N, up to 262144 at batch 16).
struct LinearWeightGrad;

impl CustomOp2 for LinearWeightGrad {
    fn name(&self) -> &'static str {
        "linear-weight-grad"
    }

    fn cpu_fwd(
        &self,
        ds: &CpuStorage,
        dl: &Layout,
        xs: &CpuStorage,
        xl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        use rayon::prelude::*;
        let dy = contiguous_f32(ds, dl, self.name())?;
        let x = contiguous_f32(xs, xl, self.name())?;
        let (m, n) = dl.shape().dims2()?;
        let (m2, c_in) = xl.shape().dims2()?;
        if m != m2 {
            return Err(candle_core::Error::Msg(format!(
                "{}: grad {:?} / input {:?}",
                self.name(),
                dl.dims(),
                xl.dims()
            )));
        }
        let threads = rayon::current_num_threads();
        let whole = || sgemm::matmul(Mat::row_major(dy, m, n)?.t(), Mat::row_major(x, m, c_in)?);
        let dw = if m < 2 * threads * BLOCK_ROWS || n * c_in > 1 << 18 {
            whole()
        } else {
            let per = rows_per_task(c_in.max(n)).max(BLOCK_ROWS);
            dy.par_chunks(per * n)
                .zip(x.par_chunks(per * c_in))
                .try_fold(
                    || vec![0f32; n * c_in],
                    |mut acc, (dy, x)| {
                        let rows = dy.len() / n;
                        sgemm::matmul_into_serial(
                            &mut acc,
                            Mat::row_major(dy, rows, n)?.t(),
                            Mat::row_major(x, rows, c_in)?,
                            true,
                        )?;
                        Ok(acc)
                    },
                )
                .try_reduce(
                    || vec![0f32; n * c_in],
                    |mut a, b| {
                        a.iter_mut().zip(&b).for_each(|(a, b)| *a += b);
                        Ok(a)
                    },
                )
        }
        .map_err(gemm_err)?;
        Ok((CpuStorage::F32(dw), Shape::from((n, c_in))))
    }
}

/// dX = dY'·W `[M, in]`.
struct LinearInputGrad;

impl CustomOp2 for LinearInputGrad {
    fn name(&self) -> &'static str {
        "linear-input-grad"
    }

    fn cpu_fwd(
        &self,
        ds: &CpuStorage,
        dl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let dy = contiguous_f32(ds, dl, self.name())?;
        let w = contiguous_f32(ws, wl, self.name())?;
        let (m, n) = dl.shape().dims2()?;
        let (n2, c_in) = wl.shape().dims2()?;
        if n != n2 {
            return Err(candle_core::Error::Msg(format!(
                "{}: grad {:?} / weight {:?}",
                self.name(),
                dl.dims(),
                wl.dims()
            )));
        }
        let dx = sgemm::matmul(
            Mat::row_major(dy, m, n).map_err(gemm_err)?,
            Mat::row_major(w, n, c_in).map_err(gemm_err)?,
        )
        .map_err(gemm_err)?;
        Ok((CpuStorage::F32(dx), Shape::from((m, c_in))))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};
    use candle_nn::VarMap;

    fn values(len: usize, seed: u32) -> Vec<f32> {
        (0..len)
            .map(|i| {
                ((i as u32).wrapping_mul(2654435761).wrapping_add(seed) >> 8) as f32
                    / (1u32 << 24) as f32
                    - 0.5
            })
            .collect()
    }

    fn assert_close(a: &Tensor, b: &Tensor, what: &str) {
        let a: Vec<f32> = a.flatten_all().and_then(|t| t.to_vec1()).unwrap();
        let b: Vec<f32> = b.flatten_all().and_then(|t| t.to_vec1()).unwrap();
        assert_eq!(a.len(), b.len(), "{what}");
        for (i, (x, y)) in a.iter().zip(&b).enumerate() {
            assert!((x - y).abs() <= 1e-4 * (1.0 + y.abs()), "{what} [{i}]: {x} vs {y}");
        }
    }

    /// Output and all three gradients of the fused op against candle's `Linear` + ReLU under
    /// autograd, with few rows (one GEMM), many rows (row blocks, per-thread dW partial sums),
    /// 3-D input, and with and without the ReLU; on a 3-thread pool so blocks are uneven.
    #[test]
    fn fused_linear_matches_candle_linear_and_its_gradients() {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap();
        pool.install(|| {
            for (shape, c_in, c_out, relu) in [
                (vec![5, 3], 3, 32, true),
                (vec![2, 1000, 35], 35, 64, true),
                (vec![3000, 64], 64, 3, false),
                (vec![1, 2049, 128], 128, 128, true),
            ] {
                let vm = VarMap::new();
                let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
                let l = FusedLinear::new(c_in, c_out, relu, vb).unwrap();
                let n: usize = shape.iter().product();
                let x = Var::from_tensor(
                    &Tensor::from_vec(values(n, 7), shape.clone(), &Device::Cpu).unwrap(),
                )
                .unwrap();
                let mut out_shape = shape.clone();
                *out_shape.last_mut().unwrap() = c_out;
                let probe =
                    Tensor::from_vec(values(n / c_in * c_out, 9), out_shape, &Device::Cpu).unwrap();
                let fused = l.forward(x.as_tensor()).unwrap();
                let reference = l.forward_reference(x.as_tensor()).unwrap();
                assert_close(&fused, &reference, "forward");
                let g1 =
                    fused.mul(&probe).and_then(|t| t.sum_all()).and_then(|t| t.backward()).unwrap();
                let g2 = reference
                    .mul(&probe)
                    .and_then(|t| t.sum_all())
                    .and_then(|t| t.backward())
                    .unwrap();
                for (t, what) in [(x.as_tensor(), "dx"), (l.weight(), "dW"), (l.bias(), "db")] {
                    assert_close(g1.get(t).unwrap(), g2.get(t).unwrap(), what);
                }
            }
        });
    }
}

/// `max` over the middle axis of `[R, K, C]` → `[R, C]`, with the gradient of TF's
/// `reduce_max` and PyTorch's `amax` (the released code and the peer): split evenly between
/// tied maxima. candle's `max` gives each tied element the whole gradient, which multiplies the
/// gradient of a ball-query group's padded duplicates (copies of its first member) by their
/// count. One pass each way, where candle's strided reduce was ≈ 9 % of the 16384-point stage.
pub fn max_over_middle(xs: &Tensor) -> Result<Tensor> {
    let (_, k, _) = xs.dims3()?;
    if xs.dtype() != DType::F32 || !xs.device().is_cpu() || k == 0 {
        return xs.max(1);
    }
    xs.contiguous()?.apply_op1(MiddleMax)
}

struct MiddleMax;

impl candle_core::CustomOp1 for MiddleMax {
    fn name(&self) -> &'static str {
        "max-over-middle"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        use rayon::prelude::*;
        let x = contiguous_f32(storage, layout, self.name())?;
        let (r, k, c) = layout.shape().dims3()?;
        let mut out = vec![f32::NEG_INFINITY; r * c];
        out.par_chunks_mut(c.max(1)).zip(x.par_chunks((k * c).max(1))).for_each(|(o, group)| {
            for row in group.chunks_exact(c.max(1)) {
                o.iter_mut().zip(row).for_each(|(o, v)| *o = o.max(*v));
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((r, c))))
    }

    fn bwd(&self, arg: &Tensor, res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(
            arg.detach()
                .contiguous()?
                .apply_op2_no_bwd(&res.contiguous()?, &MiddleMaxGrad(grad.contiguous()?))?,
        ))
    }
}

/// `(x [R, K, C], max [R, C])` → dx: the gradient split evenly between the tied maxima.
struct MiddleMaxGrad(Tensor);

impl CustomOp2 for MiddleMaxGrad {
    fn name(&self) -> &'static str {
        "max-over-middle-grad"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ms: &CpuStorage,
        ml: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        use rayon::prelude::*;
        let x = contiguous_f32(xs, xl, self.name())?;
        let max = contiguous_f32(ms, ml, self.name())?;
        let (grad_storage, grad_layout) = self.0.storage_and_layout();
        let candle_core::Storage::Cpu(grad_storage) = &*grad_storage else {
            return Err(candle_core::Error::Msg(format!(
                "{}: the gradient is not on the CPU",
                self.name()
            )));
        };
        let grad = contiguous_f32(grad_storage, grad_layout, self.name())?;
        let (r, k, c) = xl.shape().dims3()?;
        if max.len() != r * c || grad.len() != r * c {
            return Err(candle_core::Error::Msg(format!(
                "{}: {:?} vs {:?}",
                self.name(),
                xl.dims(),
                ml.dims()
            )));
        }
        let c1 = c.max(1);
        let mut dx = vec![0f32; r * k * c];
        dx.par_chunks_mut((k * c).max(1))
            .zip(x.par_chunks((k * c).max(1)))
            .zip(max.par_chunks(c1).zip(grad.par_chunks(c1)))
            .for_each_init(
                || vec![0u32; c],
                |ties, ((dx, x), (m, g))| {
                    ties.fill(0);
                    for row in x.chunks_exact(c1) {
                        ties.iter_mut()
                            .zip(row.iter().zip(m))
                            .for_each(|(t, (v, m))| *t += u32::from(v == m));
                    }
                    for (drow, row) in dx.chunks_exact_mut(c1).zip(x.chunks_exact(c1)) {
                        for j in 0..c {
                            if row[j] == m[j] {
                                drow[j] = g[j] / ties[j] as f32;
                            }
                        }
                    }
                },
            );
        Ok((CpuStorage::F32(dx), xl.shape().clone()))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod max_tests {
    use super::*;
    use candle_core::{Device, Var};

    /// Forward equals candle's `max`; the gradient is the even split between ties, checked
    /// against a loop on inputs with deliberate ties (duplicated rows, as padded ball-query
    /// groups have) and without.
    #[test]
    fn max_over_middle_splits_the_gradient_between_ties() {
        let (r, k, c) = (7, 5, 6);
        let mut v: Vec<f32> = (0..r * k * c).map(|i| ((i * 37 % 23) as f32 - 11.0) * 0.5).collect();
        // Rows 0 and 3 of every group are copies of row 1 (three-way ties where row 1 wins).
        for g in 0..r {
            for j in 0..c {
                let src = v[(g * k + 1) * c + j];
                v[(g * k) * c + j] = src;
                v[(g * k + 3) * c + j] = src;
            }
        }
        let x = Var::from_tensor(&Tensor::from_vec(v.clone(), (r, k, c), &Device::Cpu).unwrap())
            .unwrap();
        let y = max_over_middle(x.as_tensor()).unwrap();
        let want = x.as_tensor().max(1).unwrap();
        assert_eq!(y.to_vec2::<f32>().unwrap(), want.to_vec2::<f32>().unwrap());
        let probe: Vec<f32> = (0..r * c).map(|i| (i as f32 * 0.3).sin()).collect();
        let probe_t = Tensor::from_vec(probe.clone(), (r, c), &Device::Cpu).unwrap();
        let grads = y.mul(&probe_t).and_then(|t| t.sum_all()).and_then(|t| t.backward()).unwrap();
        let dx: Vec<f32> =
            grads.get(x.as_tensor()).unwrap().flatten_all().and_then(|t| t.to_vec1()).unwrap();
        let maxes = want.flatten_all().and_then(|t| t.to_vec1::<f32>()).unwrap();
        let mut tied_somewhere = false;
        for g in 0..r {
            for j in 0..c {
                let m = maxes[g * c + j];
                let ties = (0..k).filter(|&i| v[(g * k + i) * c + j] == m).count();
                tied_somewhere |= ties > 1;
                for i in 0..k {
                    let want = if v[(g * k + i) * c + j] == m {
                        probe[g * c + j] / ties as f32
                    } else {
                        0.0
                    };
                    assert_eq!(dx[(g * k + i) * c + j], want, "group {g} row {i} channel {j}");
                }
            }
        }
        assert!(tied_somewhere);
    }
}
