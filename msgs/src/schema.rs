//! rosbag2's `ros2msg` schema text for our message types.
//!
//! rosbag2 (`LocalMessageDefinitionSource::get_full_text`) writes the root type's `.msg` file
//! verbatim, then walks its dependencies depth first, each set in `std::set` (sorted) order and
//! each type only once in the whole text, appending for every new one `"\n"`, a line of 80 `=`,
//! `"MSG: pkg/Type\n"` and that type's `.msg` text. Dependencies are the field types that are not
//! primitive; a type without a package is in the package of the file that names it.
//! This module does the same over the `.msg` files embedded in this crate.

use std::collections::{BTreeSet, HashSet};

use crate::RosMessage;
use crate::builtin_interfaces::Time;
use crate::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use crate::geometry_msgs::{Point, Pose, PoseWithCovariance, Quaternion, Vector3};
use crate::rosgraph_msgs::Clock;
use crate::sensor_msgs::{
    CameraInfo, CompressedImage, Image, PointCloud2, PointField, RegionOfInterest,
};
use crate::std_msgs::Header;
use crate::vision_msgs::{
    BoundingBox2D, BoundingBox3D, Detection2D, Detection2DArray, Detection3D, Detection3DArray,
    ObjectHypothesis, ObjectHypothesisWithPose, Point2D, Pose2D,
};

/// The delimiter line rosbag2 writes before each dependency.
pub const DELIMITER: &str =
    "================================================================================";

/// The same primitive set as rosbag2 (`PRIMITIVE_TYPES` in local_message_definition_source.cpp).
const PRIMITIVES: [&str; 14] = [
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string",
];

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SchemaError {
    #[error("no .msg definition embedded for {0}")]
    UnknownType(String),
    #[error("type name {0:?} is not of the form pkg/Type or pkg/msg/Type")]
    BadTypeName(String),
}

/// Every type this crate embeds: (`pkg/Type`, verbatim `.msg` text).
pub fn embedded() -> [(String, &'static str); 27] {
    fn entry<M: RosMessage>() -> (String, &'static str) {
        (format!("{}/{}", M::PACKAGE, M::NAME), M::MSG_TEXT)
    }
    [
        entry::<Time>(),
        entry::<Header>(),
        entry::<Image>(),
        entry::<CompressedImage>(),
        entry::<PointCloud2>(),
        entry::<PointField>(),
        entry::<CameraInfo>(),
        entry::<RegionOfInterest>(),
        entry::<DiagnosticArray>(),
        entry::<DiagnosticStatus>(),
        entry::<KeyValue>(),
        entry::<Clock>(),
        entry::<Point>(),
        entry::<Quaternion>(),
        entry::<Pose>(),
        entry::<PoseWithCovariance>(),
        entry::<Vector3>(),
        entry::<Point2D>(),
        entry::<Pose2D>(),
        entry::<BoundingBox2D>(),
        entry::<ObjectHypothesis>(),
        entry::<ObjectHypothesisWithPose>(),
        entry::<Detection2D>(),
        entry::<Detection2DArray>(),
        entry::<BoundingBox3D>(),
        entry::<Detection3D>(),
        entry::<Detection3DArray>(),
    ]
}

/// `pkg/msg/Type` or `pkg/Type` → `pkg/Type`.
fn short_name(type_name: &str) -> Result<String, SchemaError> {
    let parts: Vec<&str> = type_name.split('/').collect();
    match parts.as_slice() {
        [pkg, name] | [pkg, "msg", name] if !pkg.is_empty() && !name.is_empty() => {
            Ok(format!("{pkg}/{name}"))
        }
        _ => Err(SchemaError::BadTypeName(type_name.to_owned())),
    }
}

fn msg_text(short: &str) -> Result<&'static str, SchemaError> {
    embedded()
        .into_iter()
        .find(|(name, _)| name == short)
        .map(|(_, text)| text)
        .ok_or_else(|| SchemaError::UnknownType(short.to_owned()))
}

/// The non-primitive field types of a `.msg` text, as rosbag2's `MSG_FIELD_TYPE_REGEX` finds
/// them: the first token of each non-comment line, when it is followed by whitespace.
pub fn dependencies(text: &str, package: &str) -> BTreeSet<String> {
    let mut deps = BTreeSet::new();
    for line in text.lines() {
        let line = line.trim_start();
        let token_len = line
            .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_' || c == '/'))
            .unwrap_or(line.len());
        if token_len == 0 {
            continue;
        }
        let (token, mut rest) = line.split_at(token_len);
        if let Some(after) = rest.strip_prefix('[') {
            match after.find(']') {
                Some(end) => rest = &after[end + 1..],
                None => continue,
            }
        }
        // The regex needs whitespace after the type; `lines()` dropped the newline, so a type
        // alone on its line (never in a valid file) does not count here.
        if !rest.starts_with(|c: char| c.is_whitespace()) || PRIMITIVES.contains(&token) {
            continue;
        }
        if token.contains('/') {
            deps.insert(token.to_owned());
        } else {
            deps.insert(format!("{package}/{token}"));
        }
    }
    deps
}

/// The rosbag2 `ros2msg` schema of `M`: its `.msg` text followed by every dependency.
pub fn schema_text<M: RosMessage>() -> String {
    ros2msg_text(&format!("{}/{}", M::PACKAGE, M::NAME))
        // Every type of ours has all of its dependencies in the table; a test checks that.
        .unwrap_or_default()
}

/// The full `ros2msg` schema text for `type_name` (`sensor_msgs/msg/PointCloud2` or
/// `sensor_msgs/PointCloud2`), exactly as rosbag2 writes it into an MCAP schema record.
pub fn ros2msg_text(type_name: &str) -> Result<String, SchemaError> {
    fn append(name: &str, seen: &mut HashSet<String>, depth: u32) -> Result<String, SchemaError> {
        if depth == 0 {
            return Err(SchemaError::UnknownType(format!("{name} (dependency cycle)")));
        }
        let text = msg_text(name)?;
        let package = name.split('/').next().unwrap_or_default();
        let mut out = text.to_owned();
        for dep in dependencies(text, package) {
            if seen.insert(dep.clone()) {
                out.push('\n');
                out.push_str(DELIMITER);
                out.push_str("\nMSG: ");
                out.push_str(&dep);
                out.push('\n');
                out.push_str(&append(&dep, seen, depth - 1)?);
            }
        }
        Ok(out)
    }
    let short = short_name(type_name)?;
    append(&short, &mut HashSet::new(), 50)
}
