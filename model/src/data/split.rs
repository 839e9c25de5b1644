//! The project's fixed train/test split and the deterministic validation hold-out.
//!
//! **Rule (DESIGN.md, fixed for the whole project):** a model is in the test split iff the first
//! byte of SHA-256 of its catalog id (UTF-8) modulo 5 is 0; otherwise train.

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// Which fixed split a model belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Usable for training (and for the validation hold-out carved out of it).
    Train,
    /// Never trained on.
    Test,
}

impl Split {
    /// `"train"` or `"test"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Test => "test",
        }
    }
}

impl std::fmt::Display for Split {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The split of a catalog id: test iff `sha256(id)[0] % 5 == 0`.
pub fn split_of(id: &str) -> Split {
    let d = Sha256::digest(id.as_bytes());
    if d[0] % 5 == 0 { Split::Test } else { Split::Train }
}

/// The cache folder name of a model: the first 16 hex digits of SHA-256 of its id.
pub fn model_dir_name(id: &str) -> String {
    let d = Sha256::digest(id.as_bytes());
    d[..8].iter().map(|b| format!("{b:02x}")).collect()
}

/// Whether a train-split model is held out for validation, for a fraction in `[0, 1]`:
/// `u64(sha256("densepcr-validation#" + id)[..8]) < fraction · 2⁶⁴`. Independent of the test rule's
/// hash byte, stable when models are added, and nested (a larger fraction holds out a superset).
pub fn is_validation(id: &str, fraction: f64) -> bool {
    let mut h = Sha256::new();
    h.update(b"densepcr-validation#");
    h.update(id.as_bytes());
    let d = h.finalize();
    let mut b = [0u8; 8];
    b.copy_from_slice(&d[..8]);
    let u = u64::from_be_bytes(b) as f64 / 18_446_744_073_709_551_616.0;
    u < fraction
}
