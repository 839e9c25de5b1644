//! The training loop and its resumable state.
//!
//! Every `checkpoint_every` the loop writes one safetensors file (temp + rename) with all
//! model variables, the Adam moments, and as metadata the stage, step, data position, images
//! seen and wall time. `--resume` reloads it and continues the same trajectory: the data
//! source is seeked to the saved position, so a run split across many processes sees the
//! same batches in the same order as one long run.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use candle_core::{DType, Device, Tensor};
use candle_nn::VarMap;
use serde::{Deserialize, Serialize};

use super::adam::{Adam, AdamConfig};
use super::clock::ActiveClock;
use super::schedule::{Batch, Stage, stage_loss, trained_vars};
use crate::net::{Config, DensePcr};

/// Where batches come from. `position` counts items handed out; `seek` must reproduce them.
pub trait BatchSource {
    fn next_batch(&mut self, batch: usize) -> candle_core::Result<Batch>;
    fn position(&self) -> u64;
    fn seek(&mut self, position: u64) -> candle_core::Result<()>;
}

#[derive(Debug, Clone)]
pub struct TrainOptions {
    pub stage: Stage,
    pub batch: usize,
    /// Stop after this many optimiser steps in this stage (counting resumed ones).
    pub max_steps: u64,
    /// Stop after this much training time in this process (time it was suspended, e.g. by
    /// `SIGSTOP`, does not count: [`ActiveClock`]).
    pub max_time: Option<Duration>,
    pub checkpoint_every: Duration,
    pub state_path: PathBuf,
    pub adam: AdamConfig,
    /// Evaluate the stage loss on the validation source every this many steps (and at the end).
    pub validate_every: Option<u64>,
    /// Batches per validation pass.
    pub validation_batches: usize,
    /// Set (e.g. by a SIGINT handler) to stop after the step in progress; the state is saved
    /// as at any other end, so a resumed run goes on exactly from there.
    pub stop: Option<Arc<AtomicBool>>,
    /// Also keep the model weights of every state checkpoint here, one f32 checkpoint per save
    /// named by stage and step ([`snapshot_path`]), for [`super::average`].
    pub snapshot_dir: Option<PathBuf>,
}

/// Progress after one step.
#[derive(Debug, Clone, Serialize)]
pub struct StepReport {
    pub stage: String,
    pub step: u64,
    pub images_seen: u64,
    pub parts: Vec<(String, f32)>,
    pub step_secs: f64,
    pub images_per_sec: f64,
    /// Mean loss parts over a validation pass, when one ran after this step.
    pub validation: Option<Vec<(String, f32)>>,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct StateMeta {
    pub stage: Option<Stage>,
    pub step: u64,
    pub data_position: u64,
    pub images_seen: u64,
    pub train_secs: f64,
    pub config: Option<Config>,
}

/// Metadata key of a training state (its [`StateMeta`] as JSON).
pub const META_KEY: &str = "densepcr.train_state";

/// Writes model variables, Adam moments and `meta` to `path` atomically.
pub fn save_state(
    path: &Path,
    varmap: &VarMap,
    adam: &Adam,
    meta: &StateMeta,
) -> candle_core::Result<()> {
    let mut tensors: Vec<(String, Tensor)> = Vec::new();
    if let Ok(data) = varmap.data().lock() {
        for (name, var) in data.iter() {
            tensors.push((format!("model.{name}"), var.as_tensor().clone()));
        }
    }
    tensors.extend(adam.state());
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    let mut md = HashMap::new();
    md.insert(
        META_KEY.to_owned(),
        serde_json::to_string(meta).map_err(|e| candle_core::Error::Msg(e.to_string()))?,
    );
    let tmp = path.with_extension("tmp");
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    safetensors::serialize_to_file(tensors, Some(md), &tmp)
        .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
    std::fs::rename(&tmp, path)?;
    Ok(())
}

/// Reads a state file: the meta, and all tensors by name.
pub fn load_state(path: &Path) -> candle_core::Result<(StateMeta, HashMap<String, Tensor>)> {
    state_from_bytes(&std::fs::read(path)?, path)
}

/// [`load_state`] of a file already read (`path` only names it in errors).
pub fn state_from_bytes(
    bytes: &[u8],
    path: &Path,
) -> candle_core::Result<(StateMeta, HashMap<String, Tensor>)> {
    let (_, header) = safetensors::SafeTensors::read_metadata(bytes)
        .map_err(|e| candle_core::Error::Msg(format!("{}: {e}", path.display())))?;
    let meta: StateMeta = header
        .metadata()
        .as_ref()
        .and_then(|m| m.get(META_KEY))
        .map(|s| serde_json::from_str(s))
        .transpose()
        .map_err(|e| candle_core::Error::Msg(format!("{}: bad train state: {e}", path.display())))?
        .ok_or_else(|| {
            candle_core::Error::Msg(format!("{} is not a densepcr training state", path.display()))
        })?;
    let tensors = candle_core::safetensors::load_buffer(bytes, &Device::Cpu)?;
    Ok((meta, tensors))
}

/// Copies `model.*` tensors of a state into the variables of `varmap`.
pub fn restore_model(
    varmap: &VarMap,
    tensors: &HashMap<String, Tensor>,
) -> candle_core::Result<()> {
    let data =
        varmap.data().lock().map_err(|_| candle_core::Error::Msg("varmap lock poisoned".into()))?;
    for (name, var) in data.iter() {
        let key = format!("model.{name}");
        let t = tensors
            .get(&key)
            .ok_or_else(|| candle_core::Error::CannotFindTensor { path: key.clone() })?;
        var.set(&t.to_dtype(DType::F32)?)?;
    }
    Ok(())
}

/// Runs `opts.stage` until `max_steps` or `max_time`, checkpointing as it goes. Resumes from
/// `opts.state_path` if it exists and belongs to the same stage (a state of an earlier stage
/// only provides the weights). Returns the final meta.
/// Mean loss parts of `stage` over `batches` batches of `source`, which is rewound first so
/// every pass sees the same items.
pub fn validate(
    model: &DensePcr,
    stage: Stage,
    source: &mut dyn BatchSource,
    batch: usize,
    batches: usize,
) -> candle_core::Result<Vec<(String, f32)>> {
    source.seek(0)?;
    let mut sums: Vec<(String, f32)> = Vec::new();
    for _ in 0..batches.max(1) {
        let b = source.next_batch(batch)?;
        let (_, parts) = stage_loss(model, stage, &b, &[])?;
        if sums.is_empty() {
            sums = parts.iter().map(|(k, _)| (k.clone(), 0.0)).collect();
        }
        for ((_, s), (_, v)) in sums.iter_mut().zip(&parts) {
            *s += v / batches.max(1) as f32;
        }
    }
    Ok(sums)
}

pub fn train(
    model: &DensePcr,
    varmap: &VarMap,
    source: &mut dyn BatchSource,
    opts: &TrainOptions,
    on_step: impl FnMut(&StepReport),
) -> candle_core::Result<StateMeta> {
    train_with_validation(model, varmap, source, None, opts, on_step)
}

/// As [`train`], with a validation source evaluated every `opts.validate_every` steps.
pub fn train_with_validation(
    model: &DensePcr,
    varmap: &VarMap,
    source: &mut dyn BatchSource,
    mut validation: Option<&mut dyn BatchSource>,
    opts: &TrainOptions,
    mut on_step: impl FnMut(&StepReport),
) -> candle_core::Result<StateMeta> {
    let vars = trained_vars(varmap, opts.stage);
    let mut adam = Adam::new(vars.clone(), opts.adam)?;
    let mut meta = StateMeta {
        stage: Some(opts.stage),
        config: Some(model.config().clone()),
        ..StateMeta::default()
    };
    if opts.state_path.exists() {
        let (saved, tensors) = load_state(&opts.state_path)?;
        restore_model(varmap, &tensors)?;
        if saved.stage == Some(opts.stage) {
            adam.load_state(&tensors, saved.step)?;
            source.seek(saved.data_position)?;
            meta = StateMeta { config: Some(model.config().clone()), ..saved };
        } else {
            meta.images_seen = saved.images_seen;
            meta.train_secs = saved.train_secs;
        }
    }
    let clock = ActiveClock::start();
    let mut last_save = Instant::now();
    let stopped = || opts.stop.as_ref().is_some_and(|s| s.load(Ordering::SeqCst));
    while meta.step < opts.max_steps
        && opts.max_time.is_none_or(|t| clock.elapsed() < t)
        && !stopped()
    {
        let t0 = clock.elapsed();
        let batch = source.next_batch(opts.batch)?;
        let (loss, parts) = stage_loss(model, opts.stage, &batch, &vars)?;
        let grads = loss.backward()?;
        adam.step(&grads)?;
        let dt = clock.elapsed().saturating_sub(t0).as_secs_f64();
        meta.step += 1;
        meta.images_seen += opts.batch as u64;
        meta.data_position = source.position();
        meta.train_secs += dt;
        let finished =
            meta.step >= opts.max_steps || opts.max_time.is_some_and(|t| clock.elapsed() >= t);
        let due =
            opts.validate_every.is_some_and(|k| k > 0 && (meta.step.is_multiple_of(k) || finished));
        let val = match (&mut validation, due) {
            (Some(v), true) => {
                Some(validate(model, opts.stage, &mut **v, opts.batch, opts.validation_batches)?)
            }
            _ => None,
        };
        on_step(&StepReport {
            stage: opts.stage.to_string(),
            step: meta.step,
            images_seen: meta.images_seen,
            parts,
            step_secs: dt,
            images_per_sec: opts.batch as f64 / dt,
            validation: val,
        });
        if last_save.elapsed() >= opts.checkpoint_every {
            save_state(&opts.state_path, varmap, &adam, &meta)?;
            save_snapshot(opts, varmap, model.config(), &meta)?;
            last_save = Instant::now();
        }
    }
    save_state(&opts.state_path, varmap, &adam, &meta)?;
    save_snapshot(opts, varmap, model.config(), &meta)?;
    Ok(meta)
}

/// Where `train` keeps the snapshot of `stage` at `step` in `dir`.
pub fn snapshot_path(dir: &Path, stage: Stage, step: u64) -> PathBuf {
    dir.join(format!("{stage}-step{step:07}.safetensors"))
}

fn save_snapshot(
    opts: &TrainOptions,
    varmap: &VarMap,
    cfg: &Config,
    meta: &StateMeta,
) -> candle_core::Result<()> {
    let Some(dir) = &opts.snapshot_dir else { return Ok(()) };
    std::fs::create_dir_all(dir)?;
    let path = snapshot_path(dir, opts.stage, meta.step);
    crate::net::checkpoint::save(
        varmap,
        cfg,
        &provenance(meta),
        crate::net::checkpoint::StoredDtype::F32,
        &path,
    )
    .map_err(|e| candle_core::Error::Msg(format!("snapshot {}: {e}", path.display())))
}

/// Provenance entries for a released checkpoint made from a training state.
pub fn provenance(meta: &StateMeta) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    if let Some(stage) = meta.stage {
        out.insert("densepcr.train.last_stage".into(), stage.to_string());
    }
    out.insert("densepcr.train.steps".into(), meta.step.to_string());
    out.insert("densepcr.train.images_seen".into(), meta.images_seen.to_string());
    out.insert("densepcr.train.hours".into(), format!("{:.2}", meta.train_secs / 3600.0));
    out
}
