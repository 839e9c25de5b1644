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
    for i in 0..frames {
        w.write(ti, &image(i), log_time(i)).expect("write");
        w.write(tc, &compressed(i), log_time(i) + 1).expect("write");
        w.write(tp, &cloud(i, points), log_time(i) + 2).expect("write");
        w.write(td, &diagnostics(i), log_time(i) + 3).expect("write");
        w.write(tk, &Clock { clock: header(i, "").stamp }, log_time(i) + 4).expect("write");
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
