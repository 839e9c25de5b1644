//! DensePCR model crate: point-cloud ops, losses and metrics.
//!
//! The point ops (`ops`), losses (`loss`) and metrics (`metrics`) are plain Rust on `&[[f32; 3]]`
//! slices, one cloud per call (batching is the caller's business). They are **hand-written**:
//! no crate provides PointNet++'s CUDA ball-query / FPS semantics, Fan et al.'s approxmatch
//! schedule, or a bounded-memory certified EMD, with these exact semantics (see docs/model.md §2, §5, §6
//! and `shared/torch_ref/densepcr_ref.py`, the semantics reference).
// `deny`, not `forbid`: one module (`net::sgemm`, the raw GEMM call) allows it, with a
// `SAFETY:` comment on each block.
#![deny(unsafe_code)]

pub mod data;
pub mod error;
pub mod loss;
pub mod metrics;
pub mod net;
pub mod ops;
pub mod train;

pub use error::PointError;

/// One 3-D point, `[x, y, z]`, float32 as the CUDA ops use.
pub type Point = [f32; 3];
