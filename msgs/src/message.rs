//! What every message type knows about itself: its ROS name, its DDS name and its schema.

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

    /// The rosbag2 `ros2msg` schema: this `.msg` text followed by every dependency.
    fn schema_text() -> String {
        crate::schema::ros2msg_text(&format!("{}/{}", Self::PACKAGE, Self::NAME))
            // Every type of ours has all of its dependencies in the table; a test checks that.
            .unwrap_or_default()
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
