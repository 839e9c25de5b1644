//! The golden cases, built by hand with the same values as `fixtures/make_fixtures.py`.
#![allow(dead_code)]
#![allow(clippy::expect_used, clippy::unwrap_used)] // benchmark and test code: a panic is a failed run

use std::path::PathBuf;

use densepcr_msgs::builtin_interfaces::Time;
use densepcr_msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use densepcr_msgs::geometry_msgs::{
    Covariance, Point, Pose, PoseWithCovariance, Quaternion, Vector3,
};
use densepcr_msgs::rosgraph_msgs::Clock;
use densepcr_msgs::sensor_msgs::{
    CameraInfo, CompressedImage, Image, PointCloud2, PointField, RegionOfInterest,
};
use densepcr_msgs::std_msgs::Header;
use densepcr_msgs::vision_msgs::{
    BoundingBox2D, BoundingBox3D, Detection2D, Detection2DArray, Detection3D, Detection3DArray,
    ObjectHypothesis, ObjectHypothesisWithPose, Point2D, Pose2D,
};

pub fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

pub fn read_cdr(case: &str) -> Vec<u8> {
    let path = fixtures().join("cdr").join(format!("{case}.cdr"));
    std::fs::read(&path).unwrap_or_else(|e| panic!("golden fixture {}: {e}", path.display()))
}

pub fn header(sec: i32, nanosec: u32, frame_id: &str) -> Header {
    Header { stamp: Time { sec, nanosec }, frame_id: frame_id.to_owned() }
}

pub fn field(name: &str, offset: u32) -> PointField {
    PointField { name: name.to_owned(), offset, datatype: 7, count: 1 }
}

fn xyz_data(points: impl Iterator<Item = [f32; 3]>) -> Vec<u8> {
    let mut data = Vec::new();
    for p in points {
        for v in [p[0], p[1], p[2], 0.0] {
            data.extend_from_slice(&v.to_le_bytes());
        }
    }
    data
}

pub fn time() -> Time {
    Time { sec: 1_700_000_000, nanosec: 123_456_789 }
}
pub fn time_negative() -> Time {
    Time { sec: -5, nanosec: 999_999_999 }
}
pub fn header_n(n: usize) -> Header {
    header(1, 2, &"abcde"[..n])
}
pub fn image_rgb8() -> Image {
    Image {
        header: header(10, 20, "camera"),
        height: 2,
        width: 3,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: 9,
        data: (0..18u32).map(|i| (i * 13 % 256) as u8).collect(),
    }
}
pub fn image_empty() -> Image {
    Image { header: header(0, 0, ""), ..Image::default() }
}
pub fn image_mono16_be() -> Image {
    Image {
        header: header(3, 4, "cam1"),
        height: 3,
        width: 5,
        encoding: "mono16".into(),
        is_bigendian: 1,
        step: 10,
        data: (0..30u32).map(|i| ((i * 31 + 7) % 256) as u8).collect(),
    }
}
pub fn compressed_jpeg() -> CompressedImage {
    CompressedImage {
        header: header(5, 6, "c"),
        format: "rgb8; jpeg compressed bgr8".into(),
        data: vec![0xff, 0xd8, 0xff, 0xe0, 1, 2, 3],
    }
}
pub fn compressed_empty() -> CompressedImage {
    CompressedImage { header: header(0, 0, ""), format: String::new(), data: Vec::new() }
}
pub fn pointfield() -> PointField {
    field("x", 0)
}
pub fn small_points() -> Vec<[f32; 3]> {
    (0..3).map(|i| [i as f32 * 0.5, -(i as f32), i as f32 + 0.25]).collect()
}
pub fn pointcloud2_small() -> PointCloud2 {
    PointCloud2 {
        header: header(100, 200, "object"),
        height: 1,
        width: 3,
        fields: vec![field("x", 0), field("y", 4), field("z", 8)],
        is_bigendian: false,
        point_step: 16,
        row_step: 48,
        data: xyz_data(small_points().into_iter()),
        is_dense: true,
    }
}
pub fn pointcloud2_empty() -> PointCloud2 {
    PointCloud2 {
        header: header(0, 0, ""),
        height: 1,
        width: 0,
        fields: vec![],
        is_bigendian: false,
        point_step: 16,
        row_step: 0,
        data: vec![],
        is_dense: false,
    }
}
pub fn big_points() -> Vec<[f32; 3]> {
    (0..16384u32)
        .map(|i| {
            [
                (i % 128) as f32 / 128.0 - 0.5,
                ((i / 128) % 128) as f32 / 128.0 - 0.5,
                i as f32 / 16384.0 - 0.5,
            ]
        })
        .collect()
}
pub fn pointcloud2_16384() -> PointCloud2 {
    PointCloud2 {
        header: header(1_700_000_000, 5, "object"),
        width: 16384,
        row_step: 16384 * 16,
        data: xyz_data(big_points().into_iter()),
        ..pointcloud2_small()
    }
}
pub fn roi() -> RegionOfInterest {
    RegionOfInterest { x_offset: 1, y_offset: 2, height: 3, width: 4, do_rectify: false }
}
pub fn camera_info() -> CameraInfo {
    CameraInfo {
        header: header(7, 8, "camera_optical"),
        height: 480,
        width: 640,
        distortion_model: "plumb_bob".into(),
        d: vec![0.1, -0.2, 0.001, 0.002, 0.0],
        k: [525.0, 0.0, 319.5, 0.0, 525.0, 239.5, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [525.0, 0.0, 319.5, 0.0, 0.0, 525.0, 239.5, 0.0, 0.0, 0.0, 1.0, 0.0],
        binning_x: 0,
        binning_y: 0,
        roi: RegionOfInterest {
            x_offset: 10,
            y_offset: 20,
            height: 100,
            width: 200,
            do_rectify: true,
        },
    }
}
pub fn camera_info_empty_d() -> CameraInfo {
    CameraInfo {
        header: header(7, 8, "ab"),
        distortion_model: String::new(),
        d: vec![],
        ..camera_info()
    }
}
pub fn keyvalue() -> KeyValue {
    KeyValue::new("a", "bc")
}
pub fn diagnostic_status() -> DiagnosticStatus {
    DiagnosticStatus {
        level: 1,
        name: "densepcr: reconstruction".into(),
        message: "ok".into(),
        hardware_id: String::new(),
        values: vec![KeyValue::new("rate", "30.0"), KeyValue::new("drops", "0")],
    }
}
pub fn diagnostic_array() -> DiagnosticArray {
    DiagnosticArray {
        header: header(9, 10, ""),
        status: vec![
            diagnostic_status(),
            DiagnosticStatus {
                level: 2,
                name: "x".into(),
                message: String::new(),
                hardware_id: "hw1".into(),
                values: vec![],
            },
        ],
    }
}
pub fn diagnostic_array_empty() -> DiagnosticArray {
    DiagnosticArray { header: header(0, 0, "base"), status: vec![] }
}
pub fn clock() -> Clock {
    Clock { clock: Time { sec: 42, nanosec: 7 } }
}

// geometry_msgs and vision_msgs: `pose()`, `pose_cov(k)`, … as in make_fixtures.py.
pub fn point() -> Point {
    Point { x: 1.5, y: -2.25, z: 1e-300 }
}
pub fn quaternion() -> Quaternion {
    Quaternion::default()
}
pub fn vector3() -> Vector3 {
    Vector3 { x: -0.0, y: 3.0, z: 0.1 }
}
pub fn pose() -> Pose {
    Pose {
        position: Point { x: 0.125, y: -0.5, z: 1.75 },
        orientation: Quaternion { x: 0.0, y: 0.0, z: 0.25, w: 0.9682458365518543 },
    }
}
pub fn pose_cov(k: f64) -> PoseWithCovariance {
    PoseWithCovariance {
        pose: pose(),
        covariance: Covariance(std::array::from_fn(|i| k * i as f64)),
    }
}
pub fn hypothesis(class_id: &str, score: f64, k: f64) -> ObjectHypothesisWithPose {
    ObjectHypothesisWithPose {
        hypothesis: ObjectHypothesis { class_id: class_id.into(), score },
        pose: pose_cov(k),
    }
}
pub fn bbox2d(cx: f64, cy: f64, w: f64, h: f64) -> BoundingBox2D {
    BoundingBox2D {
        center: Pose2D { position: Point2D { x: cx, y: cy }, theta: 0.0 },
        size_x: w,
        size_y: h,
    }
}
pub fn detection2d(
    frame_id: &str,
    results: Vec<ObjectHypothesisWithPose>,
    bbox: BoundingBox2D,
    id: &str,
) -> Detection2D {
    Detection2D { header: header(1700000000, 500000000, frame_id), results, bbox, id: id.into() }
}
pub fn bbox3d() -> BoundingBox3D {
    BoundingBox3D { center: pose(), size: Vector3 { x: 0.5, y: 0.8, z: 0.45 } }
}
pub fn detection3d(results: Vec<ObjectHypothesisWithPose>, id: &str) -> Detection3D {
    Detection3D {
        header: header(1700000000, 500000000, "cam"),
        results,
        bbox: bbox3d(),
        id: id.into(),
    }
}
pub fn detection2d_array() -> Detection2DArray {
    Detection2DArray {
        header: header(1700000000, 500000000, "camera_optical_frame"),
        detections: vec![
            detection2d(
                "c",
                vec![hypothesis("56", 0.875, 0.0), hypothesis("chair", 0.0625, 1.0)],
                bbox2d(80.0, 60.0, 64.0, 96.0),
                "track-7",
            ),
            detection2d("", vec![], bbox2d(240.5, 130.0, 33.0, 20.0), ""),
        ],
    }
}
pub fn detection3d_array() -> Detection3DArray {
    Detection3DArray {
        header: header(1700000000, 500000000, "camera_optical_frame"),
        detections: vec![
            detection3d(vec![hypothesis("56", 0.875, 0.0)], "0"),
            detection3d(vec![], "1"),
        ],
    }
}
