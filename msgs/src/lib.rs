//! The wire side of densepcr: ROS 2 message types, CDR, rosbag2 schemas, and the conversions
//! between messages and what the model and the transports need. No ML and no I/O here.
//!
//! - [`builtin_interfaces`], [`std_msgs`], [`sensor_msgs`], [`diagnostic_msgs`],
//!   [`rosgraph_msgs`], [`geometry_msgs`], [`vision_msgs`]: serde mirrors of the `.msg` files, field order as there, so the same
//!   types go over DDS (ros2-client, feature `ros2`), into MCAP and through our own [`cdr`] codec.
//! - [`cdr`]: XCDR1 encode/decode with the 4-byte encapsulation header.
//! - [`schema`]: the rosbag2 `ros2msg` schema text of every type.
//! - [`cloud`]: `PointCloud2` ⇄ `[[f32; 3]]`.
//! - [`pixels`]: `Image` / `CompressedImage` → RGB8, with typed errors for every bad input.
//! - [`preprocess`]: RGB8 → the network's 128×128 input.
//! - `shm` (feature `shm`): the iceoryx2 payload header with its fixed cross-language layout.
#![forbid(unsafe_code)]

pub mod builtin_interfaces;
pub mod cdr;
pub mod cloud;
pub mod diagnostic_msgs;
pub mod geometry_msgs;
pub mod message;
pub mod pixels;
pub mod preprocess;
pub mod rosgraph_msgs;
pub mod schema;
pub mod sensor_msgs;
#[cfg(feature = "shm")]
pub mod shm;
pub mod std_msgs;
pub mod vision_msgs;

pub use message::RosMessage;
