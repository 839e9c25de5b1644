//! Adam with its state in the open, so a checkpoint can hold it and `--resume` continues the
//! exact same trajectory (candle-nn's AdamW keeps its moments private).

use std::collections::HashMap;

use crate::net::conv_geom::{contiguous_f32, contiguous_f32_mut};
use candle_core::{
    CpuStorage, DType, InplaceOp2, InplaceOp3, Layout, Result, Tensor, Var, backprop::GradStore,
};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamConfig {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
}

impl Default for AdamConfig {
    /// The released code: Adam(lr 5e-5, β1 0.9), TF's defaults otherwise.
    fn default() -> Self {
        Self { lr: 5e-5, beta1: 0.9, beta2: 0.999, eps: 1e-8 }
    }
}

/// Adam over named variables.
pub struct Adam {
    pub cfg: AdamConfig,
    vars: Vec<(String, Var)>,
    m: HashMap<String, Tensor>,
    v: HashMap<String, Tensor>,
    /// Steps taken.
    pub step: u64,
}

impl Adam {
    pub fn new(vars: Vec<(String, Var)>, cfg: AdamConfig) -> Result<Self> {
        let mut m = HashMap::new();
        let mut v = HashMap::new();
        for (name, var) in &vars {
            m.insert(name.clone(), var.zeros_like()?);
            v.insert(name.clone(), var.zeros_like()?);
        }
        Ok(Self { cfg, vars, m, v, step: 0 })
    }

    /// One update from `grads`; variables without a gradient are left alone.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.step += 1;
        let t = self.step as f64;
        let (b1, b2) = (self.cfg.beta1, self.cfg.beta2);
        let lr_t = self.cfg.lr * (1.0 - b2.powf(t)).sqrt() / (1.0 - b1.powf(t));
        for (name, var) in &self.vars {
            let Some(g) = grads.get(var.as_tensor()) else { continue };
            let g = g.contiguous()?;
            let (Some(m), Some(v)) = (self.m.get(name), self.v.get(name)) else { continue };
            // In place, one parallel pass each: as candle tensor ops the update was ten
            // allocating passes over all 22 M parameters (≈ 0.3 s of a step). The arithmetic,
            // and its order, is the same as `m·β₁ + g·(1-β₁)` etc. with candle's `affine`.
            m.inplace_op2(&g, &Moment { beta: b1 as f32, square: false })?;
            v.inplace_op2(&g, &Moment { beta: b2 as f32, square: true })?;
            var.as_tensor().inplace_op3(
                m,
                v,
                &Apply { lr: lr_t as f32, eps: self.cfg.eps as f32 },
            )?;
        }
        Ok(())
    }

    /// The moments as named tensors (copies: the optimiser updates its own in place) (`adam.m.<var>`, `adam.v.<var>`), for a checkpoint.
    pub fn state(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::with_capacity(2 * self.vars.len());
        for (name, _) in &self.vars {
            if let (Some(m), Some(v)) = (self.m.get(name), self.v.get(name)) {
                out.push((format!("adam.m.{name}"), m.copy().unwrap_or_else(|_| m.clone())));
                out.push((format!("adam.v.{name}"), v.copy().unwrap_or_else(|_| v.clone())));
            }
        }
        out
    }

    /// Restores moments saved by [`Adam::state`]; every variable must be present.
    pub fn load_state(&mut self, tensors: &HashMap<String, Tensor>, step: u64) -> Result<()> {
        for (name, var) in &self.vars {
            for (key, slot) in
                [(format!("adam.m.{name}"), &mut self.m), (format!("adam.v.{name}"), &mut self.v)]
            {
                let t = tensors
                    .get(&key)
                    .ok_or_else(|| candle_core::Error::CannotFindTensor { path: key.clone() })?;
                if t.dims() != var.dims() {
                    return Err(candle_core::Error::Msg(format!(
                        "{key}: shape {:?}, variable has {:?}",
                        t.dims(),
                        var.dims()
                    )));
                }
                // A copy of its own: the moments are updated in place.
                slot.insert(name.clone(), t.to_dtype(DType::F32)?.copy()?);
            }
        }
        self.step = step;
        Ok(())
    }
}

/// Elements per parallel task of the update passes.
const CHUNK: usize = 1 << 16;

/// `moment = moment·β + x·(1-β)`, with `x = g` or `g²`, in place.
struct Moment {
    beta: f32,
    square: bool,
}

impl InplaceOp2 for Moment {
    fn name(&self) -> &'static str {
        if self.square { "adam-second-moment" } else { "adam-first-moment" }
    }

    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<()> {
        use rayon::prelude::*;
        let g = contiguous_f32(s2, l2, self.name())?;
        let m = contiguous_f32_mut(s1, l1, self.name())?;
        if m.len() != g.len() {
            return Err(candle_core::Error::Msg(format!(
                "{}: {} moments for {} gradients",
                self.name(),
                m.len(),
                g.len()
            )));
        }
        let (beta, rest, square) = (self.beta, 1.0 - self.beta, self.square);
        m.par_chunks_mut(CHUNK).zip(g.par_chunks(CHUNK)).for_each(|(m, g)| {
            for (m, &g) in m.iter_mut().zip(g) {
                let x = if square { g * g } else { g };
                *m = *m * beta + x * rest;
            }
        });
        Ok(())
    }
}

/// `w = w - (m / (√v + ε))·lr`, in place.
struct Apply {
    lr: f32,
    eps: f32,
}

impl InplaceOp3 for Apply {
    fn name(&self) -> &'static str {
        "adam-apply"
    }

    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<()> {
        use rayon::prelude::*;
        let m = contiguous_f32(s2, l2, self.name())?;
        let v = contiguous_f32(s3, l3, self.name())?;
        let w = contiguous_f32_mut(s1, l1, self.name())?;
        if w.len() != m.len() || w.len() != v.len() {
            return Err(candle_core::Error::Msg(format!(
                "{}: {} weights, {} / {} moments",
                self.name(),
                w.len(),
                m.len(),
                v.len()
            )));
        }
        let (lr, eps) = (self.lr, self.eps);
        w.par_chunks_mut(CHUNK).zip(m.par_chunks(CHUNK).zip(v.par_chunks(CHUNK))).for_each(
            |(w, (m, v))| {
                for ((w, &m), &v) in w.iter_mut().zip(m).zip(v) {
                    *w -= (m / (v.sqrt() + eps)) * lr;
                }
            },
        );
        Ok(())
    }
}
