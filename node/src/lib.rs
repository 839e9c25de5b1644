//! The densepcr application: the reconstruction pipeline and its sources and sinks.
//! The `densepcr` binary (`src/main.rs`) is a thin command-line layer over this.
#![forbid(unsafe_code)]

pub mod curves;
pub mod dds;
pub mod mailbox;
pub mod pipeline;
pub mod pointfile;
pub mod reexec;
pub mod bag_cmd;
pub mod mcap_sink;
pub mod replay_cmd;
pub mod iox2;
/// `--ros-args` with rcl's rules: its own crate (`node/ros-args`), which `fuzz` shares.
pub use densepcr_ros_args as ros_args;
pub mod shm_echo;
#[cfg(feature = "rerun")]
pub mod rerun_sink;
pub mod diagnostics;
pub mod input;
pub mod launch;
pub mod params;
pub mod ros_node;
pub mod rosout_log;
