//! densepcr's ML tools, one module per `densepcr` subcommand of the training workflow. Each
//! holds its command's options (a clap `Args`) and its `run`; the `densepcr` binary
//! (`node/src/main.rs`) dispatches to them beside the node's own commands (`node/src/cmd/`).
//! The network, losses, metrics and training data live in `densepcr-model`; this crate drives
//! them from the command line, with progress bars, logs and plots.
#![forbid(unsafe_code)]

pub mod average;
pub mod curves;
pub mod data;
pub mod eval;
pub mod info;
pub mod progress;
pub mod sample_bag;
pub mod scene_bag;
pub mod train;
