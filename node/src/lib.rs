//! The densepcr application: the reconstruction pipeline and its sources and sinks.
//! The `densepcr` binary (`src/main.rs`) is a thin command-line layer over this.
#![deny(unsafe_code)]

pub mod dds;
pub mod mailbox;
pub mod pipeline;
pub mod pointfile;
