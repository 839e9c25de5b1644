//! The tests that span crates live in `tests/` (end to end through node, bags and model: the
//! demo, the golden replay, replay against the live node, interop with Cyclone DDS and rclpy, two
//! hosts); this library holds what they and the node's own integration tests share.
#![forbid(unsafe_code)]
#![allow(clippy::expect_used, clippy::unwrap_used)] // test support: a panic is a failed test

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};
use densepcr_model::net::checkpoint::{StoredDtype, save};
use densepcr_model::net::{Config, DensePcr};

/// A DDS domain id (100–199) that no other live process of this machine holds, taken with a
/// lock file per domain in the temp dir (its content: the holder's pid; a dead holder's file is
/// taken over). Every call gives another domain, so one test can have several. Test processes
/// that picked domains from their pid shared one now and then, and a node of one test then
/// answered another test's listener.
pub fn dds_domain() -> u16 {
    dds_domain_in(100..200)
}

/// [`dds_domain`] from `range`. The tests with Cyclone DDS or Fast DDS peers take theirs from
/// 2..100: those stacks give up when a port of their domain is taken, and above domain 101 a
/// domain's ports (7400 + 250 × domain and up) fall into Linux's ephemeral range (32768–60999),
/// where any outgoing socket may hold one.
pub fn dds_domain_in(range: std::ops::Range<u16>) -> u16 {
    use std::io::Write as _;
    let pid = std::process::id();
    let span = u32::from(range.end - range.start).max(1);
    let pick = |i: u32| range.start + ((pid + i) % span) as u16;
    for i in 0..2 * span {
        let d = pick(i);
        let path = std::env::temp_dir().join(format!("densepcr-dds-domain-{d}.lock"));
        if let Ok(mut f) = std::fs::OpenOptions::new().write(true).create_new(true).open(&path) {
            let _ = write!(f, "{pid}");
            return d;
        }
        let holder = std::fs::read_to_string(&path).ok().and_then(|t| t.trim().parse::<u32>().ok());
        let dead = holder.is_none_or(|h| h != pid && !Path::new(&format!("/proc/{h}")).exists());
        if dead && i < span {
            let _ = std::fs::remove_file(&path);
        }
    }
    pick(0)
}

/// The repository's root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The `densepcr` binary of this build: `DENSEPCR_BIN` if set, else the one beside the test
/// executable's `deps/` folder (cargo builds it with the workspace: `cargo build --workspace
/// --all-targets`, as `scripts/test` runs first).
pub fn densepcr_bin() -> PathBuf {
    if let Some(p) = std::env::var_os("DENSEPCR_BIN") {
        return PathBuf::from(p);
    }
    let exe = std::env::current_exe().expect("test executable");
    let profile_dir = exe.parent().and_then(Path::parent).expect("target/<profile>/deps");
    let bin = profile_dir.join(format!("densepcr{}", std::env::consts::EXE_SUFFIX));
    assert!(
        bin.exists(),
        "no {} (build it first: cargo build -p densepcr, or set DENSEPCR_BIN)",
        bin.display()
    );
    bin
}

/// The python of venv `name` (made by `scripts/py-venvs` at ~/.cache/densepcr/venv-NAME), or
/// what `DENSEPCR_PY_<NAME>` points at (a venv folder or its python). `None` after a loud
/// `SKIPPED:` line outside CI when it is missing; a panic in CI.
pub fn venv_python(name: &str) -> Option<PathBuf> {
    let var = format!("DENSEPCR_PY_{}", name.to_uppercase());
    let given = std::env::var_os(&var).map(PathBuf::from);
    let python = match given {
        Some(p) if p.is_dir() => p.join("bin/python"),
        Some(p) => p,
        None => PathBuf::from(std::env::var_os("HOME").unwrap_or_default())
            .join(format!(".cache/densepcr/venv-{name}/bin/python")),
    };
    if python.exists() {
        return Some(python);
    }
    let how = format!(
        "no {name} venv python at {} (scripts/py-venvs makes it; or set {var})",
        python.display()
    );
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
