//! The densepcr application: the reconstruction pipeline and its sources and sinks.
//! The `densepcr` binary (`src/main.rs`) is a thin command-line layer over this.
#![forbid(unsafe_code)]

pub mod bag_cmd;
pub mod curves;
pub mod dds;
pub mod iox2;
pub mod mailbox;
pub mod mcap_sink;
pub mod pipeline;
pub mod pointfile;
pub mod reexec;
pub mod replay_cmd;
/// `--ros-args` with rcl's rules: its own crate (`node/ros-args`), which `fuzz` shares.
pub use densepcr_ros_args as ros_args;
pub mod diagnostics;
pub mod input;
pub mod launch;
pub mod params;
#[cfg(feature = "rerun")]
pub mod rerun_sink;
pub mod ros_node;
pub mod rosout_log;
pub mod shm_echo;
