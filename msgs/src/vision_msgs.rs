//! `vision_msgs` 4.1 (Jazzy): the 2-D detections a detector publishes beside the image, and the
//! 3-D detections the node answers with. `.msg` files from ros-perception/vision_msgs tag 4.1.1
//! (Apache-2.0), verbatim.

use serde::{Deserialize, Serialize};

use crate::geometry_msgs::{Pose, PoseWithCovariance, Vector3};
use crate::message::ros_message;
use crate::std_msgs::Header;

/// `vision_msgs/msg/Point2D`: pixels, x right and y down.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Point2D {
    pub x: f64,
    pub y: f64,
}
ros_message!(Point2D, "vision_msgs", "Point2D");

/// `vision_msgs/msg/Pose2D`: a position and a rotation in radians, counter-clockwise.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose2D {
    pub position: Point2D,
    pub theta: f64,
}
ros_message!(Pose2D, "vision_msgs", "Pose2D");

/// `vision_msgs/msg/BoundingBox2D`: centre and total size, in pixels.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct BoundingBox2D {
    pub center: Pose2D,
    pub size_x: f64,
    pub size_y: f64,
}
ros_message!(BoundingBox2D, "vision_msgs", "BoundingBox2D");

/// `vision_msgs/msg/ObjectHypothesis`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ObjectHypothesis {
    pub class_id: String,
    pub score: f64,
}
ros_message!(ObjectHypothesis, "vision_msgs", "ObjectHypothesis");

/// `vision_msgs/msg/ObjectHypothesisWithPose`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ObjectHypothesisWithPose {
    pub hypothesis: ObjectHypothesis,
    pub pose: PoseWithCovariance,
}
ros_message!(ObjectHypothesisWithPose, "vision_msgs", "ObjectHypothesisWithPose");

/// `vision_msgs/msg/Detection2D`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Detection2D {
    pub header: Header,
    pub results: Vec<ObjectHypothesisWithPose>,
    pub bbox: BoundingBox2D,
    pub id: String,
}
ros_message!(Detection2D, "vision_msgs", "Detection2D");

/// `vision_msgs/msg/Detection2DArray`: what `yolo_ros`, Isaac ROS and most 2-D detectors publish.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Detection2DArray {
    pub header: Header,
    pub detections: Vec<Detection2D>,
}
ros_message!(Detection2DArray, "vision_msgs", "Detection2DArray");

/// `vision_msgs/msg/BoundingBox3D`: a centre pose and the total size, in metres.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct BoundingBox3D {
    pub center: Pose,
    pub size: Vector3,
}
ros_message!(BoundingBox3D, "vision_msgs", "BoundingBox3D");

/// `vision_msgs/msg/Detection3D`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Detection3D {
    pub header: Header,
    pub results: Vec<ObjectHypothesisWithPose>,
    pub bbox: BoundingBox3D,
    pub id: String,
}
ros_message!(Detection3D, "vision_msgs", "Detection3D");

/// `vision_msgs/msg/Detection3DArray`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Detection3DArray {
    pub header: Header,
    pub detections: Vec<Detection3D>,
}
ros_message!(Detection3DArray, "vision_msgs", "Detection3DArray");
