//! The networks in candle: configuration, the NHWC conv, stage 1 and the dense stages.

pub mod checkpoint;
pub mod config;
pub mod conv;
pub mod dense;
pub mod encoder;
pub mod linear;
pub mod losses;
pub mod params;
pub mod pyramid;
pub mod sgemm;

pub use config::{Arch, CentreOrder, Config, ConvSpec, DenseSpec};
pub use params::ParamCounts;
pub use pyramid::DensePcr;
