//! Adam with its state in the open, so a checkpoint can hold it and `--resume` continues the
//! exact same trajectory (candle-nn's AdamW keeps its moments private).

use std::collections::HashMap;

use candle_core::{DType, Result, Tensor, Var, backprop::GradStore};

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
            // Detached: a gradient can carry the op graph of its own computation, and moments
            // built from it would then chain every past step's graph (a leak of ~1 GB a step).
            let Some(g) = grads.get(var.as_tensor()).map(Tensor::detach) else { continue };
            let (Some(m), Some(v)) = (self.m.get(name), self.v.get(name)) else { continue };
            let m = m.affine(b1, 0.0)?.add(&g.affine(1.0 - b1, 0.0)?)?;
            let v = v.affine(b2, 0.0)?.add(&g.sqr()?.affine(1.0 - b2, 0.0)?)?;
            let update = m.div(&v.sqrt()?.affine(1.0, self.cfg.eps)?)?.affine(lr_t, 0.0)?;
            var.set(&var.as_tensor().sub(&update)?)?;
            self.m.insert(name.clone(), m.detach());
            self.v.insert(name.clone(), v.detach());
        }
        Ok(())
    }

    /// The moments as named tensors (`adam.m.<var>`, `adam.v.<var>`), for a checkpoint.
    pub fn state(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::with_capacity(2 * self.vars.len());
        for (name, _) in &self.vars {
            if let (Some(m), Some(v)) = (self.m.get(name), self.v.get(name)) {
                out.push((format!("adam.m.{name}"), m.clone()));
                out.push((format!("adam.v.{name}"), v.clone()));
            }
        }
        out
    }

    /// Restores moments saved by [`Adam::state`]; every variable must be present.
    pub fn load_state(&mut self, tensors: &HashMap<String, Tensor>, step: u64) -> Result<()> {
        for (name, var) in &self.vars {
            for (key, slot) in [(format!("adam.m.{name}"), &mut self.m), (format!("adam.v.{name}"), &mut self.v)] {
                let t = tensors.get(&key).ok_or_else(|| candle_core::Error::CannotFindTensor { path: key.clone() })?;
                if t.dims() != var.dims() {
                    return Err(candle_core::Error::Msg(format!("{key}: shape {:?}, variable has {:?}", t.dims(), var.dims())));
                }
                slot.insert(name.clone(), t.to_dtype(DType::F32)?);
            }
        }
        self.step = step;
        Ok(())
    }
}
