//! Property tests: encode → decode is the identity for every type, and decoding arbitrary
//! bytes returns an error or a message, never a panic.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test

use densepcr_msgs::builtin_interfaces::Time;
use densepcr_msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use densepcr_msgs::rosgraph_msgs::Clock;
use densepcr_msgs::sensor_msgs::{
    CameraInfo, CompressedImage, Image, PointCloud2, PointField, RegionOfInterest,
};
use densepcr_msgs::std_msgs::Header;
use densepcr_msgs::vision_msgs::{
    BoundingBox2D, BoundingBox3D, Detection2D, Detection2DArray, Detection3D, Detection3DArray,
    ObjectHypothesis, ObjectHypothesisWithPose, Point2D, Pose2D,
};
use densepcr_msgs::{RosMessage, cdr, cloud, pixels};
use proptest::prelude::*;

fn time() -> impl Strategy<Value = Time> {
    (any::<i32>(), any::<u32>()).prop_map(|(sec, nanosec)| Time { sec, nanosec })
}
fn text() -> impl Strategy<Value = String> {
    "[a-zA-Z0-9_/ :é]{0,12}"
}
fn header() -> impl Strategy<Value = Header> {
    (time(), text()).prop_map(|(stamp, frame_id)| Header { stamp, frame_id })
}
fn bytes() -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec(any::<u8>(), 0..64)
}
fn field() -> impl Strategy<Value = PointField> {
    (text(), any::<u32>(), any::<u8>(), any::<u32>())
        .prop_map(|(name, offset, datatype, count)| PointField { name, offset, datatype, count })
}
fn roi() -> impl Strategy<Value = RegionOfInterest> {
    (any::<u32>(), any::<u32>(), any::<u32>(), any::<u32>(), any::<bool>()).prop_map(
        |(x_offset, y_offset, height, width, do_rectify)| RegionOfInterest {
            x_offset,
            y_offset,
            height,
            width,
            do_rectify,
        },
    )
}
fn status() -> impl Strategy<Value = DiagnosticStatus> {
    (
        any::<u8>(),
        text(),
        text(),
        text(),
        prop::collection::vec(
            (text(), text()).prop_map(|(k, v)| KeyValue { key: k, value: v }),
            0..4,
        ),
    )
        .prop_map(|(level, name, message, hardware_id, values)| DiagnosticStatus {
            level,
            name,
            message,
            hardware_id,
            values,
        })
}
/// Finite f64s so `PartialEq` is an identity test (NaN ≠ NaN).
fn f64s() -> impl Strategy<Value = f64> {
    -1e9f64..1e9
}

fn hypothesis() -> impl Strategy<Value = ObjectHypothesisWithPose> {
    (text(), f64s(), prop::collection::vec(f64s(), 36), prop::array::uniform7(f64s())).prop_map(
        |(class_id, score, cov, p)| {
            let mut h = ObjectHypothesisWithPose {
                hypothesis: ObjectHypothesis { class_id, score },
                ..Default::default()
            };
            h.pose.covariance.0.copy_from_slice(&cov);
            let o = &mut h.pose.pose;
            (o.position.x, o.position.y, o.position.z) = (p[0], p[1], p[2]);
            (o.orientation.x, o.orientation.y, o.orientation.z, o.orientation.w) =
                (p[3], p[4], p[5], p[6]);
            h
        },
    )
}

fn detection2d() -> impl Strategy<Value = Detection2D> {
    (header(), prop::collection::vec(hypothesis(), 0..3), prop::array::uniform5(f64s()), text())
        .prop_map(|(header, results, b, id)| Detection2D {
            header,
            results,
            bbox: BoundingBox2D {
                center: Pose2D { position: Point2D { x: b[0], y: b[1] }, theta: b[2] },
                size_x: b[3],
                size_y: b[4],
            },
            id,
        })
}

fn detection3d() -> impl Strategy<Value = Detection3D> {
    (header(), prop::collection::vec(hypothesis(), 0..3), prop::array::uniform6(f64s()), text())
        .prop_map(|(header, results, b, id)| {
            let mut bbox = BoundingBox3D::default();
            (bbox.center.position.x, bbox.center.position.y, bbox.center.position.z) =
                (b[0], b[1], b[2]);
            (bbox.size.x, bbox.size.y, bbox.size.z) = (b[3], b[4], b[5]);
            Detection3D { header, results, bbox, id }
        })
}

fn round_trip<M: RosMessage>(msg: &M) -> Result<(), TestCaseError> {
    let bytes = cdr::encode(msg).map_err(|e| TestCaseError::fail(e.to_string()))?;
    let back: M = cdr::decode(&bytes).map_err(|e| TestCaseError::fail(e.to_string()))?;
    prop_assert_eq!(&back, msg);
    Ok(())
}

proptest! {
    #[test]
    fn roundtrip_time_header_clock(t in time(), h in header()) {
        round_trip(&t)?;
        round_trip(&h)?;
        round_trip(&Clock { clock: t })?;
    }

    #[test]
    fn roundtrip_image(h in header(), height in any::<u32>(), width in any::<u32>(), encoding in text(), be in any::<u8>(), step in any::<u32>(), data in bytes()) {
        round_trip(&Image { header: h, height, width, encoding, is_bigendian: be, step, data })?;
    }

    #[test]
    fn roundtrip_compressed(h in header(), format in text(), data in bytes()) {
        round_trip(&CompressedImage { header: h, format, data })?;
    }

    #[test]
    fn roundtrip_cloud(h in header(), height in any::<u32>(), width in any::<u32>(), fields in prop::collection::vec(field(), 0..5),
                       be in any::<bool>(), point_step in any::<u32>(), row_step in any::<u32>(), data in bytes(), dense in any::<bool>()) {
        round_trip(&PointCloud2 { header: h, height, width, fields, is_bigendian: be, point_step, row_step, data, is_dense: dense })?;
    }

    #[test]
    fn roundtrip_camera_info(h in header(), height in any::<u32>(), width in any::<u32>(), model in text(),
                             d in prop::collection::vec(f64s(), 0..6), k in prop::array::uniform9(f64s()),
                             r in prop::array::uniform9(f64s()), p in prop::collection::vec(f64s(), 12),
                             bx in any::<u32>(), by in any::<u32>(), roi in roi()) {
        let mut pa = [0.0; 12];
        pa.copy_from_slice(&p);
        round_trip(&CameraInfo { header: h, height, width, distortion_model: model, d, k, r, p: pa, binning_x: bx, binning_y: by, roi })?;
        round_trip(&roi)?;
    }

    #[test]
    fn roundtrip_diagnostics(h in header(), status in prop::collection::vec(status(), 0..4)) {
        for s in &status {
            round_trip(s)?;
            for kv in &s.values { round_trip(kv)?; }
        }
        round_trip(&DiagnosticArray { header: h, status })?;
    }

    #[test]
    fn roundtrip_detections(h in header(), d2 in prop::collection::vec(detection2d(), 0..4), d3 in prop::collection::vec(detection3d(), 0..4)) {
        for d in &d2 { round_trip(d)?; }
        for d in &d3 { round_trip(d)?; }
        round_trip(&Detection2DArray { header: h.clone(), detections: d2 })?;
        round_trip(&Detection3DArray { header: h, detections: d3 })?;
    }

    #[test]
    fn points_roundtrip_through_point_cloud2(pts in prop::collection::vec(prop::array::uniform3(-1e6f32..1e6), 0..200)) {
        let msg = cloud::to_point_cloud2(&pts, Header::default()).map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert_eq!(cloud::points_from_point_cloud2(&msg).map_err(|e| TestCaseError::fail(e.to_string()))?, pts);
    }

    #[test]
    fn decoding_arbitrary_bytes_never_panics(mut raw in prop::collection::vec(any::<u8>(), 0..512), le in any::<bool>()) {
        if raw.len() >= 4 && le { raw[..4].copy_from_slice(&cdr::HEADER_LE); }
        let _ = cdr::decode::<Image>(&raw);
        let _ = cdr::decode::<CompressedImage>(&raw);
        let _ = cdr::decode::<PointCloud2>(&raw);
        let _ = cdr::decode::<CameraInfo>(&raw);
        let _ = cdr::decode::<DiagnosticArray>(&raw);
        if let Ok(pc) = cdr::decode::<PointCloud2>(&raw) { let _ = cloud::points_from_point_cloud2(&pc); }
        if let Ok(img) = cdr::decode::<Image>(&raw) { let _ = pixels::image_to_rgb(&img, 1 << 20); }
        if let Ok(img) = cdr::decode::<CompressedImage>(&raw) { let _ = pixels::compressed_to_rgb(&img, 1 << 20); }
    }

    #[test]
    fn mutated_golden_cloud_never_panics(flips in prop::collection::vec((0usize..161, any::<u8>()), 1..6)) {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/cdr/pointcloud2_small.cdr");
        let mut raw = std::fs::read(path).map_err(|e| TestCaseError::fail(e.to_string()))?;
        for (at, v) in flips { if at < raw.len() { raw[at] = v; } }
        if let Ok(pc) = cdr::decode::<PointCloud2>(&raw) { let _ = cloud::points_from_point_cloud2(&pc); }
    }
}
