//! Shared by the node's integration tests: the Python venvs of the test peers and a small
//! random checkpoint.
#![allow(dead_code, clippy::expect_used, clippy::unwrap_used)] // each test uses some; a panic is a failed test

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};
use densepcr_model::net::checkpoint::{StoredDtype, save};
use densepcr_model::net::{Config, DensePcr};

/// The python of venv `name` (made by `scripts/py-venvs` at ~/.cache/densepcr/venv-NAME), or
/// what `DENSEPCR_PY_<NAME>` points at (a venv folder or its python). `None` after a loud
/// `SKIPPED:` line outside CI when it is missing; a panic in CI.
pub fn venv_python(name: &str) -> Option<PathBuf> {
    let var = format!("DENSEPCR_PY_{}", name.to_uppercase());
    let given = std::env::var_os(&var).map(PathBuf::from);
    let python = match given {
        Some(p) if p.is_dir() => p.join("bin/python"),
        Some(p) => p,
        None => PathBuf::from(std::env::var_os("HOME").unwrap_or_default()).join(format!(".cache/densepcr/venv-{name}/bin/python")),
    };
    if python.exists() {
        return Some(python);
    }
    let how = format!("no {name} venv python at {} (scripts/py-venvs makes it; or set {var})", python.display());
    assert!(std::env::var_os("CI").is_none(), "{how}");
    eprintln!("SKIPPED (not in CI): {how}");
    None
}

/// A randomly initialised `paper-div8` model at `path` (the pyramid's shape is what matters).
pub fn random_checkpoint(path: &Path) -> PathBuf {
    let cfg = Config::paper_div(8);
    let vm = VarMap::new();
    DensePcr::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).expect("model");
    save(&vm, &cfg, &BTreeMap::new(), StoredDtype::F32, path).expect("save");
    path.to_path_buf()
}
