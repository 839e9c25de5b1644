//! The paper's training schedule (docs/model.md §5): what each stage optimises and on what input.

use candle_core::{Module as _, Result, Tensor, Var};
use candle_nn::VarMap;
use serde::{Deserialize, Serialize};

use crate::net::{DensePcr, losses};

/// One phase of training.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "stage", content = "index")]
pub enum Stage {
    /// Stage 1 (`train_base.py --loss emd`): image → 1024 points, approxmatch EMD.
    Base,
    /// Dense stage `i` (`train_dense.py`) on ground-truth input, Chamfer.
    Dense(usize),
    /// End-to-end (`finetune.py`): 0.5·(CD₁₀₂₄ + 0.01·EMD₁₀₂₄/1024) + CD₄₀₉₆ + CD₁₆₃₈₄.
    Finetune,
    /// The PSGN-FC baseline: Chamfer at its only level.
    Psgn,
}

impl std::fmt::Display for Stage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Base => write!(f, "base"),
            Self::Dense(i) => write!(f, "dense{i}"),
            Self::Finetune => write!(f, "finetune"),
            Self::Psgn => write!(f, "psgn"),
        }
    }
}

impl std::str::FromStr for Stage {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "base" => Ok(Self::Base),
            "finetune" => Ok(Self::Finetune),
            "psgn" => Ok(Self::Psgn),
            _ => s.strip_prefix("dense").and_then(|i| i.parse().ok()).map(Self::Dense).ok_or_else(
                || format!("unknown stage {s:?} (base, dense0, dense1, finetune, psgn)"),
            ),
        }
    }
}

/// A training batch: images and the ground truth at every level (nested FPS prefixes).
#[derive(Debug, Clone)]
pub struct Batch {
    /// `[B, 128, 128, 3]`, raw 0..255.
    pub images: Tensor,
    /// `[B, n_l, 3]` for every level of the config, coarse to fine.
    pub gt: Vec<Tensor>,
}

/// Variable-name prefixes a stage trains.
pub fn trained_prefixes(stage: Stage) -> Vec<String> {
    match stage {
        Stage::Base => vec!["encoder.".into(), "decoder.".into()],
        Stage::Dense(i) => vec![format!("dense.{i}.")],
        Stage::Finetune | Stage::Psgn => vec![String::new()],
    }
}

/// The variables of `varmap` that `stage` trains, sorted by name.
pub fn trained_vars(varmap: &VarMap, stage: Stage) -> Vec<(String, Var)> {
    let prefixes = trained_prefixes(stage);
    let Ok(data) = varmap.data().lock() else { return Vec::new() };
    let mut vars: Vec<(String, Var)> = data
        .iter()
        .filter(|(n, _)| prefixes.iter().any(|p| n.starts_with(p)))
        .map(|(n, v)| (n.clone(), v.clone()))
        .collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    vars
}

/// tflearn's L2 regulariser as the released code sums it: weight decay 1e-5 on conv kernels,
/// 1e-3 on FC weights of stage 1, each `wd · Σw²/2`, the total scaled by 0.01 (no BN).
pub fn l2_regulariser(vars: &[(String, Var)]) -> Result<Option<Tensor>> {
    let mut total: Option<Tensor> = None;
    for (name, var) in vars {
        let wd = if name.starts_with("encoder.conv.") && name.ends_with(".weight") {
            1e-5
        } else if (name.starts_with("encoder.fc.") || name.starts_with("decoder."))
            && name.ends_with(".weight")
        {
            1e-3
        } else {
            continue;
        };
        let term = var.as_tensor().sqr()?.sum_all()?.affine(0.01 * wd / 2.0, 0.0)?;
        total = Some(match total {
            Some(t) => t.add(&term)?,
            None => term,
        });
    }
    Ok(total)
}

/// The loss of `stage` on `batch`, with its named parts for the log.
pub fn stage_loss(
    model: &DensePcr,
    stage: Stage,
    batch: &Batch,
    vars: &[(String, Var)],
) -> Result<(Tensor, Vec<(String, f32)>)> {
    let level = |i: usize| {
        batch.gt.get(i).ok_or_else(|| {
            candle_core::Error::Msg(format!("batch has no ground truth for level {i}"))
        })
    };
    let mut parts = Vec::new();
    let mut scalar = |name: &str, t: &Tensor| -> Result<()> {
        parts.push((name.to_owned(), t.to_scalar::<f32>()?));
        Ok(())
    };
    let loss = match stage {
        Stage::Base => {
            let pred = model.coarse(&model.encode(&batch.images)?)?;
            let emd = losses::approx_emd(&pred, level(0)?)?.mean(0)?;
            scalar("emd_1024", &emd)?;
            match l2_regulariser(vars)? {
                Some(reg) => {
                    scalar("reg", &reg)?;
                    emd.add(&reg)?
                }
                None => emd,
            }
        }
        Stage::Dense(i) => {
            let out = model.densify(i, level(i)?)?;
            let cd = losses::chamfer_squared(&out, level(i + 1)?)?.mean(0)?;
            scalar(&format!("cd_{}", out.dim(1)?), &cd)?;
            cd
        }
        Stage::Finetune => {
            let levels = model.forward_levels(&batch.images)?;
            let mut total: Option<Tensor> = None;
            for (i, pred) in levels.iter().enumerate() {
                let n = pred.dim(1)?;
                let cd = losses::chamfer_squared(pred, level(i)?)?.mean(0)?;
                scalar(&format!("cd_{n}"), &cd)?;
                let term = if i == 0 {
                    let emd = losses::approx_emd(pred, level(0)?)?.mean(0)?;
                    scalar(&format!("emd_{n}"), &emd)?;
                    cd.add(&emd.affine(0.01 / n as f64, 0.0)?)?.affine(0.5, 0.0)?
                } else {
                    cd
                };
                total = Some(match total {
                    Some(t) => t.add(&term)?,
                    None => term,
                });
            }
            total.ok_or_else(|| candle_core::Error::Msg("model has no levels".into()))?
        }
        Stage::Psgn => {
            let pred = model.forward(&batch.images)?;
            let last = batch.gt.len().saturating_sub(1);
            let cd = losses::chamfer_squared(&pred, level(last)?)?.mean(0)?;
            scalar(&format!("cd_{}", pred.dim(1)?), &cd)?;
            cd
        }
    };
    parts.push(("loss".into(), loss.to_scalar::<f32>()?));
    Ok((loss, parts))
}
