//! rosbag2 `ros2msg` schema texts: our embedded `.msg` files are the Jazzy originals, the
//! concatenation follows rosbag2's rules, and every type definition in them agrees with what
//! the PyPI `rosbags` typestore generates for the same type.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use std::collections::BTreeMap;

use common::fixtures;
use densepcr_msgs::RosMessage;
use densepcr_msgs::schema::{self, DELIMITER, SchemaError};
use densepcr_msgs::sensor_msgs::PointCloud2;

/// Splits a schema text into `type → normalised definition lines` (comments, blank lines, field
/// defaults and the spacing around `=` removed), the root stored under `root`.
fn definitions(text: &str, root: &str) -> BTreeMap<String, Vec<String>> {
    let mut out = BTreeMap::new();
    let mut name = root.to_owned();
    let mut lines = Vec::new();
    for line in text.lines() {
        if line == DELIMITER {
            continue;
        }
        if let Some(next) = line.strip_prefix("MSG: ") {
            out.insert(std::mem::replace(&mut name, next.to_owned()), std::mem::take(&mut lines));
            continue;
        }
        let code = line.split('#').next().unwrap_or_default().trim();
        if code.is_empty() {
            continue;
        }
        let code = match code.split_once('=') {
            Some((lhs, rhs)) => {
                format!("{}={}", lhs.split_whitespace().collect::<Vec<_>>().join(" "), rhs.trim())
            }
            // A field's default value (`float64 w 1` in Quaternion) is not in rosbags' text.
            None => code.split_whitespace().take(2).collect::<Vec<_>>().join(" "),
        };
        lines.push(qualify(&code, name.split('/').next().unwrap_or_default()));
    }
    out.insert(name, lines);
    out
}

/// `PointField[] fields` in package `sensor_msgs` → `sensor_msgs/PointField[] fields`, as
/// rosbags writes field types.
fn qualify(line: &str, package: &str) -> String {
    const PRIMITIVE: [&str; 15] = [
        "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
        "uint32", "int64", "uint64", "string", "wstring",
    ];
    let (ty, rest) = line.split_once(' ').unwrap_or((line, ""));
    let base = ty.split(['[', '<']).next().unwrap_or(ty);
    if ty.contains('/') || PRIMITIVE.contains(&base) || rest.contains('=') {
        line.to_owned()
    } else {
        format!("{package}/{ty} {rest}")
    }
}

#[test]
fn embedded_msg_files_are_the_jazzy_originals() {
    for (name, text) in schema::embedded() {
        let path = fixtures().join("msg").join(format!("{name}.msg"));
        let original =
            std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert_eq!(text, original, "{name}");
    }
}

#[test]
fn every_type_matches_rosbags_generated_schema() {
    for (name, _) in schema::embedded() {
        let ours = schema::ros2msg_text(&name).unwrap_or_else(|e| panic!("{name}: {e}"));
        let file =
            fixtures().join("schemas").join(format!("{}.rosbags.txt", name.replace('/', "__")));
        let theirs =
            std::fs::read_to_string(&file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        // rosbags writes the dependencies in first-use order without comments; rosbag2 sorts
        // them and keeps the files verbatim. Compare type by type.
        let (a, b) = (definitions(&ours, &name), definitions(&theirs, &name));
        assert_eq!(a, b, "{name}");
        // And the root comes first with no delimiter before it, each type exactly once.
        assert!(!ours.starts_with(DELIMITER));
        assert_eq!(ours.matches("\nMSG: ").count(), a.len() - 1, "{name}");
    }
}

#[test]
fn point_cloud2_schema_follows_rosbag2_order() {
    let text = schema::schema_text::<PointCloud2>();
    assert!(text.starts_with(PointCloud2::MSG_TEXT));
    let order: Vec<&str> = text.lines().filter_map(|l| l.strip_prefix("MSG: ")).collect();
    // std::set order at each level, depth first: PointField < Header, then Header's Time.
    assert_eq!(order, ["sensor_msgs/PointField", "std_msgs/Header", "builtin_interfaces/Time"]);
    let delim = format!("\n{DELIMITER}\nMSG: sensor_msgs/PointField\n");
    assert_eq!(text.matches(&delim).count(), 1);
    assert_eq!(
        schema::ros2msg_text("sensor_msgs/msg/PointCloud2").expect("known"),
        schema::ros2msg_text("sensor_msgs/PointCloud2").expect("known")
    );
}

#[test]
fn dependency_parsing_like_rosbag2() {
    let deps = schema::dependencies(
        "# comment Header h\nHeader header\nPointField[] f\nuint8[16] x\nstring<=5 s\nfoo/Bar[<=3] b\n",
        "pkg",
    );
    let deps: Vec<String> = deps.into_iter().collect();
    assert_eq!(deps, ["foo/Bar", "pkg/Header", "pkg/PointField"]);
}

#[test]
fn names_and_errors() {
    assert_eq!(PointCloud2::type_name(), "sensor_msgs/msg/PointCloud2");
    assert_eq!(PointCloud2::dds_type_name(), "sensor_msgs::msg::dds_::PointCloud2_");
    assert_eq!(
        schema::ros2msg_text("geometry_msgs/msg/Twist"),
        Err(SchemaError::UnknownType("geometry_msgs/Twist".into()))
    );
    assert!(matches!(schema::ros2msg_text("nonsense"), Err(SchemaError::BadTypeName(_))));
}
