//! The bodies of densepcr's fuzz targets: every parser that bytes from outside reach.
//!
//! Each function takes the fuzzer's bytes, drives one entry point the product uses, and panics
//! only when a property the product relies on breaks (a panic inside the entry point is the
//! finding; so is a failed round trip). The libFuzzer binaries in `fuzz_targets/` call them
//! (`scripts/fuzz`), and `tests/corpora.rs` replays every committed corpus and crash input
//! through them under plain `cargo test`, so a fixed crash stays fixed.
//!
//! Limits are the product's defaults, or smaller where the default only makes an input slower
//! to reject (the fuzzer's inputs are a few KiB; the pixel limit is exercised either way).
#![forbid(unsafe_code)]

use std::path::PathBuf;

use densepcr_bags::read::{Bag, ReadOptions};
use densepcr_msgs::cdr;
use densepcr_msgs::cloud::{points_from_point_cloud2, to_point_cloud2};
use densepcr_msgs::pixels::{compressed_to_rgb, image_to_rgb};
use densepcr_msgs::preprocess::{Crop, to_network_input};
use densepcr_msgs::sensor_msgs::{CompressedImage, Image, PointCloud2, RegionOfInterest};

/// node's `--ros-args` / params-file parser, its own crate so the fuzzer need not build
/// the node crate `densepcr` (candle, iceoryx2 and the whole pipeline) for code this target never reaches.
pub use densepcr_ros_args as ros_args;

/// The side the node crops to (the paper network's, `densepcr_model::net::INPUT_SIDE`: the fuzzer
/// does not build the model crate).
const INPUT_SIDE: u32 = 128;
const INPUT_LEN: usize = (INPUT_SIDE * INPUT_SIDE * 3) as usize;

/// The largest message the CDR targets accept (the node's own bound is 256 MiB; here a
/// smaller one keeps the fuzzer on structure rather than on allocation size).
const MAX_CDR: usize = 1 << 20;
/// Pixel limit for the image targets: small, so the limit itself is hit often.
const MAX_PIXELS: u64 = 1 << 16;

/// `sensor_msgs/Image` from CDR; whatever decodes must encode and decode to the same value.
pub fn cdr_image(data: &[u8]) {
    if let Ok(m) = cdr::decode_limited::<Image>(data, MAX_CDR) {
        roundtrip(&m);
    }
}

/// `sensor_msgs/CompressedImage` from CDR, round trip as [`cdr_image`].
pub fn cdr_compressed_image(data: &[u8]) {
    if let Ok(m) = cdr::decode_limited::<CompressedImage>(data, MAX_CDR) {
        roundtrip(&m);
    }
}

/// `sensor_msgs/PointCloud2` from CDR, then to points (any layout a publisher may send); the
/// points must survive our own encoding bit for bit.
pub fn cdr_pointcloud2(data: &[u8]) {
    let Ok(m) = cdr::decode_limited::<PointCloud2>(data, MAX_CDR) else { return };
    roundtrip(&m);
    if let Ok(points) = points_from_point_cloud2(&m) {
        let ours = to_point_cloud2(&points, m.header.clone())
            .unwrap_or_else(|e| panic!("re-encoding {} points: {e}", points.len()));
        let back = points_from_point_cloud2(&ours)
            .unwrap_or_else(|e| panic!("reading our own cloud: {e}"));
        let bits = |p: &[[f32; 3]]| p.iter().flatten().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&points), bits(&back), "points changed through our PointCloud2");
    }
}

/// `vision_msgs` from CDR (the node's `detections` input; first byte even: `Detection2DArray`,
/// odd: `Detection3DArray`, the rest the message): what decodes re-encodes to bytes that decode
/// and re-encode to the same bytes. Compared as bytes, since a box may hold NaN (≠ itself).
pub fn cdr_detections(data: &[u8]) {
    use densepcr_msgs::vision_msgs::{Detection2DArray, Detection3DArray};
    let Some((&kind, rest)) = data.split_first() else { return };
    if kind % 2 == 0 {
        if let Ok(m) = cdr::decode_limited::<Detection2DArray>(rest, MAX_CDR) {
            roundtrip_bytes(&m);
        }
    } else if let Ok(m) = cdr::decode_limited::<Detection3DArray>(rest, MAX_CDR) {
        roundtrip_bytes(&m);
    }
}

fn roundtrip_bytes<M>(m: &M)
where
    M: serde::Serialize + serde::de::DeserializeOwned,
{
    let bytes = cdr::encode(m).unwrap_or_else(|e| panic!("re-encoding a decoded message: {e}"));
    let back: M = cdr::decode(&bytes).unwrap_or_else(|e| panic!("decoding our own encoding: {e}"));
    let again = cdr::encode(&back).unwrap_or_else(|e| panic!("re-encoding our own decoding: {e}"));
    assert_eq!(bytes, again, "CDR round trip changed the message");
}

fn roundtrip<M>(m: &M)
where
    M: serde::Serialize + serde::de::DeserializeOwned + PartialEq + std::fmt::Debug,
{
    let bytes = cdr::encode(m).unwrap_or_else(|e| panic!("re-encoding a decoded message: {e}"));
    let back: M = cdr::decode(&bytes).unwrap_or_else(|e| panic!("decoding our own encoding: {e}"));
    assert_eq!(&back, m, "CDR round trip changed the message");
}

/// The crop the image targets use, from the input's first 17 bytes: none (centre square) or
/// a region of interest anywhere, of any size, as a `crop_roi` parameter can give.
fn crop_from(data: &[u8]) -> (Crop, &[u8]) {
    let Some((&sel, rest)) = data.split_first() else { return (Crop::CentreSquare, data) };
    if sel & 1 == 0 || rest.len() < 16 {
        return (Crop::CentreSquare, rest);
    }
    let u = |i: usize| u32::from_le_bytes([rest[i], rest[i + 1], rest[i + 2], rest[i + 3]]);
    let roi = RegionOfInterest {
        x_offset: u(0),
        y_offset: u(4),
        width: u(8),
        height: u(12),
        do_rectify: false,
    };
    (Crop::Roi(roi), &rest[16..])
}

/// A raw `Image` (CDR) through the node's decode and preprocessing: every encoding, step,
/// byte order and size either becomes the 128×128×3 network input or a typed rejection.
pub fn image_raw(data: &[u8]) {
    let (crop, rest) = crop_from(data);
    let Ok(msg) = cdr::decode_limited::<Image>(rest, MAX_CDR) else { return };
    if let Ok(rgb) = image_to_rgb(&msg, MAX_PIXELS) {
        assert_eq!((rgb.width(), rgb.height()), (msg.width, msg.height));
        if let Ok(input) = to_network_input(&rgb, crop, INPUT_SIDE) {
            assert_eq!(input.len(), INPUT_LEN);
        }
    }
}

/// JPEG/PNG bytes (the rest of the input) in a `CompressedImage` whose format string the first
/// byte picks, through decode (with the pixel limit checked before decoding) and preprocessing.
pub fn image_compressed(data: &[u8]) {
    let (crop, rest) = crop_from(data);
    let Some((&f, bytes)) = rest.split_first() else { return };
    let format = [
        "jpeg",
        "png",
        "",
        "rgb8; jpeg compressed bgr8",
        "bgr8; png compressed",
        "compressedDepth png",
        "bmp",
    ][usize::from(f) % 7];
    let msg = CompressedImage {
        format: format.into(),
        data: bytes.to_vec(),
        ..CompressedImage::default()
    };
    if let Ok(rgb) = compressed_to_rgb(&msg, MAX_PIXELS) {
        assert!(
            u64::from(rgb.width()) * u64::from(rgb.height()) <= MAX_PIXELS,
            "pixel limit not honoured"
        );
        if let Ok(input) = to_network_input(&rgb, crop, INPUT_SIDE) {
            assert_eq!(input.len(), INPUT_LEN);
        }
    }
}

/// A command line (arguments separated by NUL bytes) through the `--ros-args` parser and the
/// name resolution the node does with it. Inputs naming a parameters file are skipped: the
/// parser would read whatever file they name (a params file's text is [`params_yaml`]'s job).
pub fn ros_args(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    let args: Vec<String> = text.split('\0').map(str::to_owned).collect();
    if args.iter().any(|a| a.contains("params-file") || a.contains("log-config-file")) {
        return;
    }
    let argv = std::iter::once("densepcr".to_owned()).chain(args);
    let Ok((_rest, ros)) = ros_args::split(argv) else { return };
    if let Ok((ns, name)) = ros.resolve_node("/", "densepcr") {
        let fqn = ros_args::node_fqn(&ns, &name);
        let _ = ros.parameters_for(&fqn);
        for topic in ["image", "~/points/level0", "/diagnostics", "camera/image_raw/compressed"] {
            let _ = ros.resolve_topic(topic, &ns, &name);
        }
        let _ = ros.resolve_service("~/get_parameters", &ns, &name);
    }
    let _ = (ros.log_level(), ros.logger_levels(), ros.warnings());
}

/// A ROS 2 parameters file (YAML) as `--params-file` gives it.
pub fn params_yaml(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    for node in ["/densepcr", "/ns/densepcr"] {
        let _ = ros_args::parse_params_yaml(text, node);
    }
}

/// An MCAP file through the reader the node, `replay` and every `bag` command use: scan,
/// every message in log-time order, our types decoded, `bag check` and `bag info`.
pub fn bag_read(data: &[u8]) {
    let _ = densepcr_bags::read::read_all(data);
    if let Ok(bag) = Bag::from_bytes(data.to_vec(), small_read_options()) {
        let _ = densepcr_bags::repair::check(&bag);
        let _ = densepcr_bags::info::render(&bag);
    }
}

/// `bag recover` of an arbitrary file; what it writes must itself read back complete, with
/// the number of messages it says it saved.
pub fn bag_recover(data: &[u8]) {
    let Ok(bag) = Bag::from_bytes(data.to_vec(), small_read_options()) else { return };
    let out = scratch_file();
    let Ok(report) = densepcr_bags::repair::recover_bag(&bag, &out, Default::default()) else {
        return;
    };
    let bytes = std::fs::read(&out).unwrap_or_else(|e| panic!("reading the recovered bag: {e}"));
    let back = densepcr_bags::read::read_all(&bytes)
        .unwrap_or_else(|e| panic!("the recovered bag does not read: {e}"));
    assert!(back.complete, "the recovered bag is not complete");
    assert_eq!(back.messages, report.saved, "recover's count differs from what it wrote");
    // tmpfs is memory: leave nothing behind a run that passed.
    let _ = std::fs::remove_file(&out);
}

fn small_read_options() -> ReadOptions {
    ReadOptions { max_record_bytes: 16 << 20, max_message_bytes: 4 << 20 }
}

/// One file per process, rewritten by every run (libFuzzer runs one input at a time per
/// process), on `/dev/shm` where there is one: the writer's `fsync` at `finish` is free on tmpfs
/// and costs milliseconds on a disk (measured 537 → 1,315 runs/s over the committed corpus,
/// uninstrumented), which was most of this target's time.
fn scratch_file() -> PathBuf {
    static DIR: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    let name = format!("densepcr-fuzz-recover-{}.mcap", std::process::id());
    let dir = DIR.get_or_init(|| {
        let shm = PathBuf::from("/dev/shm");
        // Writable, or the runs would all end at `BagWriter::create` and test nothing.
        match std::fs::write(shm.join(&name), b"") {
            Ok(()) => shm,
            Err(_) => std::env::temp_dir(),
        }
    });
    dir.join(name)
}
