//! rosbag2-compatible MCAP for densepcr: a writer whose files `ros2 bag`, `rosbags` and
//! `mcap-ros2-support` open, a reader for bags written by any of them, and the
//! `info` / `check` / `recover` tools behind `densepcr bag`.
//!
//! - [`write`]: [`write::BagWriter`], crash-safe chunked writing, `metadata.yaml`.
//! - [`read`]: [`read::Bag`], tolerant scanning, messages in log-time order, [`read::read_all`].
//! - [`repair`]: [`repair::recover`] (the `ros2 bag reindex` role) and [`repair::check`].
//! - [`distro`]: [`distro::check`], what Humble's or Jazzy's rosbag2 requires of a bag.
//! - [`info`]: the `ros2 bag info` summary.
//! - [`qos`], [`metadata`], [`types`]: the rosbag2 conventions they share.
#![forbid(unsafe_code)]

pub mod distro;
pub mod info;
pub mod layout;
pub mod metadata;
pub mod qos;
pub mod read;
pub mod repair;
pub mod types;
pub mod write;

pub use read::{Bag, ReadError};
pub use types::{BagMessage, Kind, Payload};
pub use write::{BagWriter, Compression, WriterOptions};
