//! The networks in candle: configuration, the NHWC conv, stage 1 and the dense stages.

pub mod checkpoint;
pub mod config;
pub mod conv;
pub(crate) mod conv_geom;
pub mod dense;
mod dense_infer;
pub mod encoder;
pub mod half_weights;
pub mod linear;
pub mod losses;
pub mod params;
pub mod pyramid;
pub mod sgemm;
pub mod winograd;

pub use config::{Arch, CentreOrder, CloudFrame, Config, ConvSpec, DenseSpec, INPUT_SIDE};
pub use params::ParamCounts;
pub use pyramid::DensePcr;
