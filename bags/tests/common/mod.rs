//! Shared by the bags integration tests: sample messages and the Python venv.
#![allow(dead_code)]
#![allow(clippy::expect_used, clippy::unwrap_used)] // benchmark and test code: a panic is a failed run

use std::path::{Path, PathBuf};
use std::process::Command;

use densepcr_bags::qos::Qos;
use densepcr_bags::{BagWriter, Kind, WriterOptions};
use densepcr_msgs::builtin_interfaces::Time;
use densepcr_msgs::cloud::to_point_cloud2;
use densepcr_msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use densepcr_msgs::rosgraph_msgs::Clock;
use densepcr_msgs::sensor_msgs::{CompressedImage, Image, PointCloud2};
use densepcr_msgs::std_msgs::Header;
use densepcr_msgs::vision_msgs::{
    BoundingBox2D, Detection2D, Detection2DArray, Detection3D, Detection3DArray, ObjectHypothesis,
    ObjectHypothesisWithPose, Point2D, Pose2D,
};

pub fn header(i: u64, frame: &str) -> Header {
    Header {
        stamp: Time::from_nanos(1_700_000_000_000_000_000 + i as i64 * 33_000_000),
        frame_id: frame.into(),
    }
}

pub fn image(i: u64) -> Image {
    let (w, h) = (8u32, 6u32);
    Image {
        header: header(i, "camera"),
        height: h,
        width: w,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: w * 3,
        data: (0..w * h * 3).map(|k| ((k as u64 * 7 + i) % 256) as u8).collect(),
    }
}

pub fn compressed(i: u64) -> CompressedImage {
    CompressedImage {
        header: header(i, "camera"),
        format: "jpeg".into(),
        data: vec![0xff, 0xd8, i as u8, 0xff, 0xd9],
    }
}

pub fn cloud(i: u64, n: usize) -> PointCloud2 {
    let pts: Vec<[f32; 3]> =
        (0..n).map(|k| [k as f32 * 0.001, -(i as f32), (k % 7) as f32 + 0.25]).collect();
    to_point_cloud2(&pts, header(i, "object")).expect("cloud")
}

pub fn diagnostics(i: u64) -> DiagnosticArray {
    DiagnosticArray {
        header: header(i, ""),
        status: vec![DiagnosticStatus {
            level: DiagnosticStatus::OK,
            name: "densepcr: rate".into(),
            message: "ok".into(),
            hardware_id: "cpu".into(),
            values: vec![KeyValue::new("n", i)],
        }],
    }
}

/// Two detections of frame `i`, one with a class hypothesis.
pub fn detections(i: u64) -> Detection2DArray {
    let det = |n: u64, results: Vec<ObjectHypothesisWithPose>| Detection2D {
        header: header(i, "camera"),
        results,
        bbox: BoundingBox2D {
            center: Pose2D { position: Point2D { x: 40.0 + n as f64, y: 30.5 }, theta: 0.0 },
            size_x: 20.0 + i as f64,
            size_y: 24.0,
        },
        id: format!("{n}"),
    };
    let hyp = ObjectHypothesisWithPose {
        hypothesis: ObjectHypothesis { class_id: "chair".into(), score: 0.5 },
        ..Default::default()
    };
    Detection2DArray {
        header: header(i, "camera"),
        detections: vec![det(0, vec![hyp]), det(1, vec![])],
    }
}

/// The 3-D answer to [`detections`]`(i)`: one box.
pub fn detections_3d(i: u64) -> Detection3DArray {
    let mut d = Detection3D { header: header(i, "camera"), id: "0".into(), ..Default::default() };
    d.bbox.size.x = 0.5 + i as f64;
    d.bbox.center.position.z = 2.0;
    Detection3DArray { header: header(i, "camera"), detections: vec![d] }
}

/// Receive time of message `i`: a little after its stamp.
pub fn log_time(i: u64) -> u64 {
    1_700_000_000_000_000_000 + i * 33_000_000 + 1_500_000
}

/// A bag with every type we carry: `frames` images, compressed images, clouds, diagnostics, clocks.
pub fn write_sample(w: &mut BagWriter, frames: u64, points: usize) {
    let ti = w.add_topic("/camera/image_raw", Kind::Image, &[Qos::sensor_data()]).expect("topic");
    let tc = w
        .add_topic("/camera/image_raw/compressed", Kind::CompressedImage, &[Qos::sensor_data()])
        .expect("topic");
    let tp = w
        .add_topic("/densepcr/points_1024", Kind::PointCloud2, &[Qos::reliable(5)])
        .expect("topic");
    let td =
        w.add_topic("/diagnostics", Kind::DiagnosticArray, &[Qos::reliable(10)]).expect("topic");
    let tk = w.add_topic("/clock", Kind::Clock, &[]).expect("topic");
    let t2 =
        w.add_topic("/detections", Kind::Detection2DArray, &[Qos::reliable(10)]).expect("topic");
    let t3 = w
        .add_topic("/densepcr/detections_3d", Kind::Detection3DArray, &[Qos::reliable(2)])
        .expect("topic");
    for i in 0..frames {
        w.write(ti, &image(i), log_time(i)).expect("write");
        w.write(tc, &compressed(i), log_time(i) + 1).expect("write");
        w.write(tp, &cloud(i, points), log_time(i) + 2).expect("write");
        w.write(td, &diagnostics(i), log_time(i) + 3).expect("write");
        w.write(tk, &Clock { clock: header(i, "").stamp }, log_time(i) + 4).expect("write");
        w.write(t2, &detections(i), log_time(i) + 5).expect("write");
        w.write(t3, &detections_3d(i), log_time(i) + 6).expect("write");
    }
}

pub fn small_chunks() -> WriterOptions {
    WriterOptions { chunk_size: 4096, ..WriterOptions::default() }
}

pub fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("densepcr-bags-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

/// The test venv's python (`DENSEPCR_PY_BAGS`, else ~/.cache/densepcr/venv-bags). `None` (after a
/// loud note) when it is missing outside CI; a panic in CI.
pub fn python() -> Option<PathBuf> {
    let p = std::env::var_os("DENSEPCR_PY_BAGS").map(PathBuf::from).unwrap_or_else(|| {
        PathBuf::from(std::env::var_os("HOME").unwrap_or_default())
            .join(".cache/densepcr/venv-bags/bin/python")
    });
    if p.exists() {
        return Some(p);
    }
    let msg = format!(
        "bags test venv missing at {} (create it: python3 -m venv ~/.cache/densepcr/venv-bags && \
         ~/.cache/densepcr/venv-bags/bin/pip install -r bags/tests/py/requirements.txt)",
        p.display()
    );
    if std::env::var_os("CI").is_some() {
        panic!("{msg}");
    }
    eprintln!("SKIPPED: {msg}");
    None
}

pub fn py_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py")
}

/// Runs `read_bag.py` on `path` and returns its JSON.
pub fn read_with_python(py: &Path, path: &Path) -> serde_json::Value {
    let out =
        Command::new(py).arg(py_dir().join("read_bag.py")).arg(path).output().expect("run python");
    assert!(
        out.status.success(),
        "read_bag.py failed on {}:\n{}\n{}",
        path.display(),
        String::from_utf8_lossy(&out.stderr),
        String::from_utf8_lossy(&out.stdout).chars().take(2000).collect::<String>()
    );
    serde_json::from_slice(&out.stdout).expect("json")
}

pub fn sha256(b: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(b).iter().map(|x| format!("{x:02x}")).collect()
}
