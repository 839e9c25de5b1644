//! What every message type knows about itself: its ROS name, its DDS name and its `.msg`
//! text (the full rosbag2 schema, with dependencies, is [`crate::schema::schema_text`]).

use serde::{Serialize, de::DeserializeOwned};

/// A ROS 2 message type with the serde layout of its `.msg` file.
pub trait RosMessage: Serialize + DeserializeOwned + Clone + std::fmt::Debug + PartialEq {
    /// Package, e.g. `sensor_msgs`.
    const PACKAGE: &'static str;
    /// Type name inside the package, e.g. `PointCloud2`.
    const NAME: &'static str;
    /// The verbatim `.msg` file of this type (comments included), as rosbag2 embeds it.
    const MSG_TEXT: &'static str;

    /// `sensor_msgs/msg/PointCloud2`: the name ROS tools, rosbag2 and MCAP schemas use.
    fn type_name() -> String {
        format!("{}/msg/{}", Self::PACKAGE, Self::NAME)
    }

    /// `sensor_msgs::msg::dds_::PointCloud2_`: the DDS type name that peers match on.
    fn dds_type_name() -> String {
        format!("{}::msg::dds_::{}_", Self::PACKAGE, Self::NAME)
    }
}

/// Implements [`RosMessage`] (and, with the `ros2` feature, `ros2_client::Message`).
macro_rules! ros_message {
    ($ty:ty, $pkg:literal, $name:literal) => {
        impl $crate::message::RosMessage for $ty {
            const PACKAGE: &'static str = $pkg;
            const NAME: &'static str = $name;
            const MSG_TEXT: &'static str = include_str!(concat!("msg/", $pkg, "/", $name, ".msg"));
        }
        #[cfg(feature = "ros2")]
        impl ros2_client::Message for $ty {}
    };
}
pub(crate) use ros_message;
