//! Encode byte-exact and decode field-exact against CDR bytes made by the PyPI `rosbags`
//! serializer (`tests/fixtures/make_fixtures.py`), an implementation independent of ours.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use common::*;
use densepcr_msgs::{RosMessage, cdr};

fn check<M: RosMessage>(case: &str, msg: M) {
    let golden = read_cdr(case);
    assert_eq!(&golden[..4], &cdr::HEADER_LE, "{case}: fixture header");
    let ours = cdr::encode(&msg).unwrap_or_else(|e| panic!("{case}: encode: {e}"));
    if ours != golden {
        let at = ours
            .iter()
            .zip(&golden)
            .position(|(a, b)| a != b)
            .unwrap_or(ours.len().min(golden.len()));
        panic!(
            "{case}: encoding differs from rosbags at byte {at} (ours {} bytes, golden {} bytes)",
            ours.len(),
            golden.len()
        );
    }
    let back: M = cdr::decode(&golden).unwrap_or_else(|e| panic!("{case}: decode: {e}"));
    assert_eq!(back, msg, "{case}: decoded fields");
}

#[test]
fn golden_time() {
    check("time", time());
    check("time_negative", time_negative());
}

#[test]
fn golden_header_string_alignment() {
    for n in 0..=5 {
        check(&format!("header_{n}"), header_n(n));
    }
}

#[test]
fn golden_image() {
    check("image_rgb8", image_rgb8());
    check("image_empty", image_empty());
    check("image_mono16_be", image_mono16_be());
}

#[test]
fn golden_compressed_image() {
    check("compressed_jpeg", compressed_jpeg());
    check("compressed_empty", compressed_empty());
}

#[test]
fn golden_point_field_and_cloud() {
    check("pointfield", pointfield());
    check("pointcloud2_small", pointcloud2_small());
    check("pointcloud2_empty", pointcloud2_empty());
}

#[test]
fn golden_pointcloud2_16384() {
    check("pointcloud2_16384", pointcloud2_16384());
}

#[test]
fn golden_cloud_from_points_matches_rosbags() {
    // Our PointCloud2 builder must produce exactly the message the fixture encodes.
    let built =
        densepcr_msgs::cloud::to_point_cloud2(&big_points(), header(1_700_000_000, 5, "object"))
            .expect("16384 points fit");
    assert_eq!(cdr::encode(&built).expect("encode"), read_cdr("pointcloud2_16384"));
}

#[test]
fn golden_camera_info() {
    check("roi", roi());
    check("camera_info", camera_info());
    check("camera_info_empty_d", camera_info_empty_d());
}

#[test]
fn golden_diagnostics() {
    check("keyvalue", keyvalue());
    check("diagnostic_status", diagnostic_status());
    check("diagnostic_array", diagnostic_array());
    check("diagnostic_array_empty", diagnostic_array_empty());
}

#[test]
fn golden_clock() {
    check("clock", clock());
}

#[test]
fn golden_geometry() {
    check("point", point());
    check("quaternion", quaternion());
    check("vector3", vector3());
    check("pose", pose());
    check("pose_with_covariance", pose_cov(0.5));
}

#[test]
fn golden_vision_2d() {
    use densepcr_msgs::vision_msgs::{Detection2DArray, ObjectHypothesis, Point2D, Pose2D};
    check("point2d", Point2D { x: 160.5, y: 120.25 });
    check("pose2d", Pose2D { position: Point2D { x: 1.0, y: 2.0 }, theta: -0.75 });
    check("bounding_box2d", bbox2d(160.5, 120.25, 64.0, 48.5));
    check("object_hypothesis", ObjectHypothesis { class_id: "chair".into(), score: 0.875 });
    check("object_hypothesis_with_pose", hypothesis("56", 0.875, 0.25));
    check(
        "detection2d",
        detection2d(
            "camera_optical_frame",
            vec![hypothesis("56", 0.875, 0.0)],
            bbox2d(10.0, 20.0, 30.0, 40.0),
            "a",
        ),
    );
    check("detection2d_array", detection2d_array());
    check(
        "detection2d_array_empty",
        Detection2DArray { header: header(5, 6, "camera_optical_frame"), detections: vec![] },
    );
}

#[test]
fn golden_vision_3d() {
    use densepcr_msgs::vision_msgs::Detection3DArray;
    check("bounding_box3d", bbox3d());
    check("detection3d", detection3d(vec![hypothesis("56", 0.875, 0.0)], "a"));
    check("detection3d_array", detection3d_array());
    check(
        "detection3d_array_empty",
        Detection3DArray { header: header(5, 6, "camera_optical_frame"), detections: vec![] },
    );
}

#[test]
fn decode_accepts_big_endian_encapsulation() {
    // The same Time in CDR_BE, written by hand from the XCDR1 rules.
    let mut be = cdr::HEADER_BE.to_vec();
    be.extend_from_slice(&1_700_000_000i32.to_be_bytes());
    be.extend_from_slice(&123_456_789u32.to_be_bytes());
    let t: densepcr_msgs::builtin_interfaces::Time = cdr::decode(&be).expect("BE decode");
    assert_eq!(t, time());
}
