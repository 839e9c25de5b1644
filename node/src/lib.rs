//! The densepcr runtime: the reconstruction pipeline, its one input path, the node's parameters
//! and launch arguments, and the sinks (DDS, iceoryx2, MCAP, Rerun) with the node's diagnostics.
//! The `densepcr` binary's subcommands (`src/cmd/`, and the ML tools of `densepcr-ml`) sit on it.
#![forbid(unsafe_code)]

pub mod camera;
pub mod dds;
pub mod detections;
pub mod diagnostics;
pub mod input;
pub mod iox2;
pub mod launch;
pub mod mailbox;
pub mod mcap_sink;
pub mod overlay;
pub mod params;
pub mod pipeline;
pub mod placement;
pub mod pointfile;
#[cfg(feature = "rerun")]
pub mod rerun_sink;
pub mod ros_node;
pub mod rosout_log;
pub mod sync;
/// `--ros-args` with rcl's rules: its own crate (`node/ros-args`), which `fuzz` shares.
pub use densepcr_ros_args as ros_args;
