//! Weight averaging of the snapshots one training run passed through (tail or Polyak
//! averaging, the "W" of SWA). Not in the paper: with batch 16 and a small learning rate the
//! weights wander around a minimum from step to step, and the mean of the last stretch's
//! snapshots sits nearer its centre than any one of them.
//!
//! A snapshot is either a training state (`train --state`: `model.*` tensors, the Adam
//! moments, which are ignored, and the state's meta) or a released checkpoint (`--export`).
//! The network has no batch-norm statistics, so averaging the variables is the whole job.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use safetensors::SafeTensors;

use super::state;
use crate::net::checkpoint::{self, Checkpoint, CheckpointError, StoredDtype};
use crate::net::{Config, DensePcr};

/// Metadata key of an averaged checkpoint: how many snapshots it is the mean of.
pub const AVERAGE_COUNT_KEY: &str = "densepcr.average.count";
/// Metadata key of an averaged checkpoint: the training step of each snapshot, in input order.
pub const AVERAGE_STEPS_KEY: &str = "densepcr.average.steps";

#[derive(Debug, thiserror::Error)]
pub enum AverageError {
    #[error("nothing to average: give at least one snapshot")]
    Empty,
    #[error("cannot read {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path} is not a valid safetensors file: {reason}")]
    NotSafetensors { path: PathBuf, reason: String },
    #[error("{path}: {reason}")]
    BadState { path: PathBuf, reason: String },
    #[error(
        "{path} is a {found:?} snapshot but {first} is {expected:?}: only snapshots of one configuration can be averaged"
    )]
    ConfigMismatch { path: PathBuf, first: PathBuf, expected: String, found: String },
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("averaging: {0}")]
    Candle(#[from] candle_core::Error),
}

/// The model weights of one snapshot, as f32 by variable name.
#[derive(Debug, Clone)]
pub struct Snapshot {
    pub path: PathBuf,
    pub config: Config,
    pub tensors: HashMap<String, Tensor>,
    /// Training provenance (`densepcr.train.*`): the state's meta or the checkpoint's metadata.
    pub provenance: BTreeMap<String, String>,
}

impl Snapshot {
    /// The optimiser step the snapshot was taken at, when it records one.
    pub fn step(&self) -> Option<u64> {
        self.provenance.get("densepcr.train.steps").and_then(|s| s.parse().ok())
    }
}

/// Reads a training state or a released checkpoint, checking that it holds every tensor its
/// config builds, in the right shape (for a state, as `train` does when it resumes).
pub fn load_snapshot(path: &Path) -> Result<Snapshot, AverageError> {
    let bytes =
        std::fs::read(path).map_err(|source| AverageError::Io { path: path.into(), source })?;
    let (_, header) = SafeTensors::read_metadata(&bytes)
        .map_err(|e| AverageError::NotSafetensors { path: path.into(), reason: e.to_string() })?;
    let is_state = header.metadata().as_ref().is_some_and(|m| m.contains_key(state::META_KEY));
    if !is_state {
        let ck = Checkpoint::from_bytes(&bytes, path, None)?;
        let provenance =
            ck.metadata.into_iter().filter(|(k, _)| k.starts_with("densepcr.train.")).collect();
        return Ok(Snapshot {
            path: path.into(),
            config: ck.config,
            tensors: ck.tensors,
            provenance,
        });
    }
    let bad = |reason: String| AverageError::BadState { path: path.into(), reason };
    let (meta, tensors) = state::state_from_bytes(&bytes, path).map_err(|e| bad(e.to_string()))?;
    drop(bytes);
    let config = meta
        .config
        .clone()
        .ok_or_else(|| bad("the training state records no model config".into()))?;
    // The weights as `train` resumes them: every variable the config builds, shape-checked.
    let varmap = model_vars(&config)?;
    state::restore_model(&varmap, &tensors).map_err(|e| bad(format!("model weights: {e}")))?;
    let weights = varmap
        .data()
        .lock()
        .map_err(|_| candle_core::Error::Msg("varmap lock poisoned".into()))?
        .iter()
        .map(|(name, var)| (name.clone(), var.as_tensor().clone()))
        .collect();
    Ok(Snapshot {
        path: path.into(),
        config,
        tensors: weights,
        provenance: state::provenance(&meta),
    })
}

/// The element-wise mean of the snapshots' weights, all of one config. Its provenance is the
/// latest snapshot's (the most steps: the images it has seen are the run's), plus how many
/// snapshots went in and their steps.
pub fn average(snapshots: &[Snapshot]) -> Result<Snapshot, AverageError> {
    let first = snapshots.first().ok_or(AverageError::Empty)?;
    for s in &snapshots[1..] {
        if s.config != first.config {
            return Err(AverageError::ConfigMismatch {
                path: s.path.clone(),
                first: first.path.clone(),
                expected: first.config.name.clone(),
                found: s.config.name.clone(),
            });
        }
    }
    let n = snapshots.len() as f64;
    let mut tensors = HashMap::with_capacity(first.tensors.len());
    for name in first.tensors.keys() {
        // Sum in f64 so that the mean of many f16-rounded snapshots does not pick up f32 error.
        let mut sum = first.tensors[name].to_dtype(DType::F64)?;
        for s in &snapshots[1..] {
            let t = s.tensors.get(name).ok_or_else(|| CheckpointError::Missing {
                path: s.path.clone(),
                name: name.clone(),
                expected: first.tensors[name].dims().to_vec(),
            })?;
            sum = (sum + t.to_dtype(DType::F64)?)?;
        }
        tensors.insert(name.clone(), (sum / n)?.to_dtype(DType::F32)?);
    }
    let latest = snapshots.iter().max_by_key(|s| s.step().unwrap_or(0)).unwrap_or(first);
    let mut provenance = latest.provenance.clone();
    provenance.insert(AVERAGE_COUNT_KEY.into(), snapshots.len().to_string());
    let steps: Vec<String> =
        snapshots.iter().map(|s| s.step().map_or_else(|| "?".into(), |v| v.to_string())).collect();
    provenance.insert(AVERAGE_STEPS_KEY.into(), steps.join(","));
    Ok(Snapshot { path: PathBuf::new(), config: first.config.clone(), tensors, provenance })
}

/// Writes `snapshot` as a released checkpoint (what `train --export` writes).
pub fn save(snapshot: &Snapshot, dtype: StoredDtype, path: &Path) -> Result<(), AverageError> {
    let varmap = model_vars(&snapshot.config)?;
    let ck = Checkpoint {
        config: snapshot.config.clone(),
        metadata: snapshot.provenance.clone(),
        stored: "F32".into(),
        tensors: snapshot.tensors.clone(),
    };
    ck.load_into(&varmap)?;
    checkpoint::save(&varmap, &snapshot.config, &snapshot.provenance, dtype, path)?;
    Ok(())
}

/// The variables `cfg` builds, freshly initialised.
fn model_vars(cfg: &Config) -> Result<VarMap, AverageError> {
    let varmap = VarMap::new();
    DensePcr::new(cfg, VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu))?;
    Ok(varmap)
}
