//! Checkpoints: safetensors with the variable names of the `pp` paths, f32 or f16, and the
//! config plus training provenance in the header metadata.
//!
//! Loading checks every tensor against what the config builds before anything else, so a
//! missing, extra, wrongly-shaped or wrongly-typed tensor, a truncated file or a file that is
//! not safetensors at all is an error that names the problem, never a panic.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use candle_core::{DType, Device, Shape, Tensor};
use candle_nn::{Init, VarBuilder, VarMap, var_builder::SimpleBackend};
use safetensors::{Dtype, SafeTensors};

use super::config::Config;
use super::pyramid::DensePcr;

/// Metadata key holding the config as JSON.
pub const CONFIG_KEY: &str = "densepcr.config";
/// Metadata key holding the checkpoint format version.
pub const FORMAT_KEY: &str = "densepcr.format";
pub const FORMAT_VERSION: &str = "1";

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("cannot read checkpoint {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path} is not a valid safetensors file: {reason}")]
    NotSafetensors { path: PathBuf, reason: String },
    #[error("{path} has no densepcr config in its metadata (key {CONFIG_KEY:?}); pass --config")]
    NoConfig { path: PathBuf },
    #[error("{path}: bad densepcr config in metadata: {reason}")]
    BadConfig { path: PathBuf, reason: String },
    #[error("{path}: tensor {name:?} is missing (expected shape {expected:?})")]
    Missing { path: PathBuf, name: String, expected: Vec<usize> },
    #[error("{path}: unexpected tensor {name:?} (not part of config {config:?})")]
    Extra { path: PathBuf, name: String, config: String },
    #[error("{path}: tensor {name:?} has shape {found:?}, config needs {expected:?}")]
    Shape { path: PathBuf, name: String, expected: Vec<usize>, found: Vec<usize> },
    #[error("{path}: tensor {name:?} has dtype {dtype}, expected F32, F16 or BF16")]
    Dtype { path: PathBuf, name: String, dtype: String },
    #[error("checkpoint tensor error: {0}")]
    Candle(#[from] candle_core::Error),
}

/// Storage precision of a checkpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StoredDtype {
    F32,
    F16,
}

impl StoredDtype {
    fn candle(self) -> DType {
        match self {
            Self::F32 => DType::F32,
            Self::F16 => DType::F16,
        }
    }
}

/// Records the name and shape of every variable a model asks for, handing out zeros.
struct ShapeRecorder(Mutex<BTreeMap<String, Vec<usize>>>);

impl SimpleBackend for ShapeRecorder {
    fn get(
        &self,
        s: Shape,
        name: &str,
        _: Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        if let Ok(mut m) = self.0.lock() {
            m.insert(name.to_owned(), s.dims().to_vec());
        }
        Tensor::zeros(s, dtype, dev)
    }
    fn get_unchecked(&self, name: &str, _: DType, _: &Device) -> candle_core::Result<Tensor> {
        Err(candle_core::Error::CannotFindTensor { path: name.to_owned() })
    }
    fn contains_tensor(&self, _: &str) -> bool {
        true
    }
}

/// Every variable `cfg` builds, with its shape.
pub fn expected_tensors(cfg: &Config) -> candle_core::Result<BTreeMap<String, Vec<usize>>> {
    let recorder = std::sync::Arc::new(ShapeRecorder(Mutex::new(BTreeMap::new())));
    struct Shared(std::sync::Arc<ShapeRecorder>);
    impl SimpleBackend for Shared {
        fn get(
            &self,
            s: Shape,
            name: &str,
            h: Init,
            dtype: DType,
            dev: &Device,
        ) -> candle_core::Result<Tensor> {
            self.0.get(s, name, h, dtype, dev)
        }
        fn get_unchecked(
            &self,
            name: &str,
            dtype: DType,
            dev: &Device,
        ) -> candle_core::Result<Tensor> {
            self.0.get_unchecked(name, dtype, dev)
        }
        fn contains_tensor(&self, name: &str) -> bool {
            self.0.contains_tensor(name)
        }
    }
    let vb = VarBuilder::from_backend(Box::new(Shared(recorder.clone())), DType::F32, Device::Cpu);
    DensePcr::new(cfg, vb)?;
    let map = recorder.0.lock().map(|m| m.clone()).unwrap_or_default();
    Ok(map)
}

/// A loaded, validated checkpoint.
#[derive(Debug, Clone)]
pub struct Checkpoint {
    pub config: Config,
    /// Every metadata entry of the file (training provenance: command, budget, data, …).
    pub metadata: BTreeMap<String, String>,
    /// Dtype the tensors were stored in.
    pub stored: String,
    /// Tensors converted to f32 on the CPU.
    pub tensors: HashMap<String, Tensor>,
}

impl Checkpoint {
    /// Reads and validates `path`. The config comes from the file unless `config` is given.
    pub fn load(path: &Path, config: Option<&Config>) -> Result<Self, CheckpointError> {
        let bytes = std::fs::read(path)
            .map_err(|source| CheckpointError::Io { path: path.into(), source })?;
        Self::from_bytes(&bytes, path, config)
    }

    pub fn from_bytes(
        bytes: &[u8],
        path: &Path,
        config: Option<&Config>,
    ) -> Result<Self, CheckpointError> {
        let not_st = |e: safetensors::SafeTensorError| CheckpointError::NotSafetensors {
            path: path.into(),
            reason: e.to_string(),
        };
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(not_st)?;
        let st = SafeTensors::deserialize(bytes).map_err(not_st)?;
        let metadata: BTreeMap<String, String> =
            header.metadata().clone().unwrap_or_default().into_iter().collect();
        let config = match config {
            Some(c) => c.clone(),
            None => {
                let text = metadata
                    .get(CONFIG_KEY)
                    .ok_or_else(|| CheckpointError::NoConfig { path: path.into() })?;
                serde_json::from_str(text).map_err(|e| CheckpointError::BadConfig {
                    path: path.into(),
                    reason: e.to_string(),
                })?
            }
        };
        let expected = expected_tensors(&config)?;
        for name in st.names() {
            if !expected.contains_key(name) {
                return Err(CheckpointError::Extra {
                    path: path.into(),
                    name: name.to_string(),
                    config: config.name.clone(),
                });
            }
        }
        let mut tensors = HashMap::with_capacity(expected.len());
        let mut stored = String::new();
        for (name, shape) in &expected {
            let view = st.tensor(name).map_err(|_| CheckpointError::Missing {
                path: path.into(),
                name: name.clone(),
                expected: shape.clone(),
            })?;
            if view.shape() != shape.as_slice() {
                return Err(CheckpointError::Shape {
                    path: path.into(),
                    name: name.clone(),
                    expected: shape.clone(),
                    found: view.shape().to_vec(),
                });
            }
            let dtype = match view.dtype() {
                Dtype::F32 => DType::F32,
                Dtype::F16 => DType::F16,
                Dtype::BF16 => DType::BF16,
                other => {
                    return Err(CheckpointError::Dtype {
                        path: path.into(),
                        name: name.clone(),
                        dtype: format!("{other:?}"),
                    });
                }
            };
            stored = format!("{:?}", view.dtype());
            let t = Tensor::from_raw_buffer(view.data(), dtype, shape, &Device::Cpu)?
                .to_dtype(DType::F32)?;
            tensors.insert(name.clone(), t);
        }
        Ok(Self { config, metadata, stored, tensors })
    }

    /// A `VarBuilder` over the loaded tensors, for `DensePcr::new`.
    pub fn var_builder(&self) -> VarBuilder<'static> {
        VarBuilder::from_tensors(self.tensors.clone(), DType::F32, &Device::Cpu)
    }

    /// The model these weights are for.
    pub fn model(&self) -> candle_core::Result<DensePcr> {
        DensePcr::new(&self.config, self.var_builder())
    }

    /// Copies the weights into a `VarMap` (to continue training from them).
    pub fn load_into(&self, varmap: &VarMap) -> candle_core::Result<()> {
        self.load_into_except(varmap, &[])
    }

    /// As `load_into`, but variables whose name starts with one of `skip` keep their value (a
    /// fresh initialisation, e.g. `dense.` for stages whose output means something else now).
    pub fn load_into_except(&self, varmap: &VarMap, skip: &[String]) -> candle_core::Result<()> {
        let data = varmap
            .data()
            .lock()
            .map_err(|_| candle_core::Error::Msg("varmap lock poisoned".into()))?;
        for (name, var) in
            data.iter().filter(|(name, _)| !skip.iter().any(|p| name.starts_with(p.as_str())))
        {
            let t = self
                .tensors
                .get(name)
                .ok_or_else(|| candle_core::Error::CannotFindTensor { path: name.clone() })?;
            var.set(t)?;
        }
        Ok(())
    }
}

/// Writes the variables of `varmap` (built for `cfg`) to `path` in `dtype`, with the config and
/// `extra` provenance entries in the metadata. Writes to a temporary file and renames it, so a
/// crash never leaves a half-written checkpoint under the final name.
pub fn save(
    varmap: &VarMap,
    cfg: &Config,
    extra: &BTreeMap<String, String>,
    dtype: StoredDtype,
    path: &Path,
) -> Result<(), CheckpointError> {
    let data =
        varmap.data().lock().map_err(|_| candle_core::Error::Msg("varmap lock poisoned".into()))?;
    let mut tensors: Vec<(String, Tensor)> = Vec::with_capacity(data.len());
    for (name, var) in data.iter() {
        tensors.push((name.clone(), var.as_tensor().to_dtype(dtype.candle())?));
    }
    drop(data);
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    let mut meta: HashMap<String, String> =
        extra.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    let config = serde_json::to_string(cfg)
        .map_err(|e| CheckpointError::BadConfig { path: path.into(), reason: e.to_string() })?;
    meta.insert(CONFIG_KEY.into(), config);
    meta.insert(FORMAT_KEY.into(), FORMAT_VERSION.into());
    let tmp = path.with_extension("safetensors.tmp");
    safetensors::serialize_to_file(tensors, Some(meta), &tmp).map_err(|e| {
        CheckpointError::NotSafetensors { path: tmp.clone(), reason: e.to_string() }
    })?;
    std::fs::rename(&tmp, path)
        .map_err(|source| CheckpointError::Io { path: path.into(), source })?;
    Ok(())
}
