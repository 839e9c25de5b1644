//! The whole node over DDS on loopback: a test camera publishes images, the node's three levels
//! arrive with the image's stamp and frame id, coarse before fine; every kind of bad input is
//! rejected, counted in `/diagnostics`, and the next valid frame still yields three clouds; with
//! nothing subscribed the node does no inference.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test helpers: a panic is a failed test

use densepcr_tests as common;

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use densepcr_msgs::builtin_interfaces::Time;
use densepcr_msgs::diagnostic_msgs::DiagnosticArray;
use densepcr_msgs::sensor_msgs::{CompressedImage, Image, PointCloud2};
use densepcr_msgs::std_msgs::Header;
use densepcr_node::dds::{DdsContext, DdsOptions, cloud_qos, sensor_data_qos};
use densepcr_node::params::{NodeParams, Transport};
use densepcr_node::ros_node::{NodeConfig, RunningNode};
use ros2_client::{Publisher, Subscription};
use serde::{Deserialize, Serialize};

const WAIT: Duration = Duration::from_secs(30);

fn domain(_offset: u16) -> u16 {
    // A domain no other test process holds (densepcr_tests::dds_domain).
    densepcr_tests::dds_domain()
}

fn loopback(domain_id: u16, name: &str) -> DdsContext {
    DdsContext::new(DdsOptions::default().domain_id(domain_id).node_name(name).localhost_only(true))
        .expect("context")
}

fn checkpoint(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("densepcr-node-dds-{}-{tag}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    common::random_checkpoint(&dir.join("model.safetensors"))
}

fn start(domain_id: u16, tag: &str, edit: impl FnOnce(&mut NodeParams)) -> RunningNode {
    let mut params = NodeParams {
        checkpoint: checkpoint(tag).display().to_string(),
        iceoryx2: false,
        ..NodeParams::default()
    };
    edit(&mut params);
    let dds = DdsOptions::default().domain_id(domain_id).localhost_only(true);
    RunningNode::start(NodeConfig::new(dds, params)).expect("node starts")
}

fn image(stamp_sec: i32, w: u32, h: u32) -> Image {
    Image {
        header: Header {
            stamp: Time { sec: stamp_sec, nanosec: 5 },
            frame_id: "camera_optical".into(),
        },
        height: h,
        width: w,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: w * 3,
        data: (0..w * h * 3).map(|i| (i % 255) as u8).collect(),
    }
}

struct Listener {
    _ctx: DdsContext,
    clouds: Vec<(usize, Subscription<PointCloud2>)>,
    diagnostics: Subscription<DiagnosticArray>,
}

impl Listener {
    fn new(domain_id: u16) -> Self {
        let ctx = loopback(domain_id, "listener");
        let clouds = [1024, 4096, 16384]
            .into_iter()
            .map(|n| {
                let t = ctx
                    .topic::<PointCloud2>(&format!("/densepcr/points_{n}"), &cloud_qos(5))
                    .expect("topic");
                (
                    n,
                    ctx.node()
                        .create_subscription::<PointCloud2>(&t, Some(cloud_qos(5)))
                        .expect("sub"),
                )
            })
            .collect();
        let t = ctx.topic::<DiagnosticArray>("/diagnostics", &cloud_qos(5)).expect("topic");
        let diagnostics =
            ctx.node().create_subscription::<DiagnosticArray>(&t, Some(cloud_qos(5))).expect("sub");
        Self { _ctx: ctx, clouds, diagnostics }
    }

    /// Every cloud that has arrived: (point count, stamp sec, arrival order, cloud).
    fn drain(&self, order: &mut u64, out: &mut Vec<(usize, i32, u64, PointCloud2)>) {
        for (n, sub) in &self.clouds {
            while let Ok(Some((c, _))) = sub.take() {
                *order += 1;
                out.push((*n, c.header.stamp.sec, *order, c));
            }
        }
    }

    fn newest_diagnostics(&self) -> Option<DiagnosticArray> {
        let mut last = None;
        while let Ok(Some((d, _))) = self.diagnostics.take() {
            last = Some(d);
        }
        last
    }
}

fn camera<M: densepcr_msgs::message::RosMessage + Serialize + 'static>(
    ctx: &DdsContext,
    topic: &str,
) -> Publisher<M> {
    ctx.publisher::<M>(topic, &sensor_data_qos()).expect("camera publisher")
}

/// Publishes `msg` every 100 ms until `done` says so (discovery and best effort make the first
/// ones uncertain), bounded by [`WAIT`].
fn until<M>(publisher: &Publisher<M>, msg: &M, mut done: impl FnMut() -> bool, what: &str)
where
    M: Clone + Serialize,
{
    let start = Instant::now();
    while !done() {
        assert!(start.elapsed() < WAIT, "timed out: {what}");
        let _ = publisher.publish(msg.clone());
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn levels_arrive_coarse_to_fine_with_the_image_stamp_and_frame() {
    let d = domain(0);
    let node = start(d, "roundtrip", |_| {});
    assert_eq!(node.input_topic, "/image");
    assert_eq!(
        node.cloud_topics,
        ["/densepcr/points_1024", "/densepcr/points_4096", "/densepcr/points_16384"]
    );
    let listener = Listener::new(d);
    let cam_ctx = loopback(d, "camera");
    let cam = camera::<Image>(&cam_ctx, "/image");

    let mut got = Vec::new();
    let mut order = 0;
    let msg = image(42, 160, 120);
    until(
        &cam,
        &msg,
        || {
            listener.drain(&mut order, &mut got);
            [1024, 4096, 16384].iter().all(|n| got.iter().any(|g| g.0 == *n && g.1 == 42))
        },
        "three levels of stamp 42",
    );

    // Every level of one frame, in order of arrival: coarse before fine.
    let seq: Vec<(usize, u64)> = got.iter().filter(|g| g.1 == 42).map(|g| (g.0, g.2)).collect();
    let first = |n: usize| seq.iter().filter(|s| s.0 == n).map(|s| s.1).min().expect("level");
    assert!(first(1024) < first(4096) && first(4096) < first(16384), "arrival order {seq:?}");
    for (n, _, _, c) in got.iter().filter(|g| g.1 == 42) {
        assert_eq!(c.header.stamp, Time { sec: 42, nanosec: 5 });
        assert_eq!(c.header.frame_id, "camera_optical");
        assert_eq!(
            (c.height, c.width as usize, c.point_step, c.row_step as usize),
            (1, *n, 16, 16 * n)
        );
        assert_eq!(
            c.fields.iter().map(|f| (f.name.as_str(), f.offset, f.datatype)).collect::<Vec<_>>(),
            [("x", 0, 7), ("y", 4, 7), ("z", 8, 7)]
        );
        assert_eq!(c.data.len(), 16 * n);
        assert!(c.is_dense && !c.is_bigendian);
    }

    // Diagnostics: published once a second, counting the frames and per-level latency.
    let start = Instant::now();
    let diag = loop {
        if let Some(d) = listener.newest_diagnostics().filter(|d| {
            d.status.iter().any(|s| {
                s.values.iter().any(|kv| kv.key == "points_16384 published" && kv.value != "0")
            })
        }) {
            break d;
        }
        assert!(start.elapsed() < WAIT, "no diagnostics");
        std::thread::sleep(Duration::from_millis(100));
    };
    let st = &diag.status[0];
    assert_eq!(st.name, "densepcr: reconstruction");
    assert_eq!(st.hardware_id, "densepcr");
    let keys: Vec<&str> = st.values.iter().map(|kv| kv.key.as_str()).collect();
    for k in [
        "model",
        "input rate (Hz)",
        "frames dropped (newest-frame policy)",
        "points_1024 latency p50 (ms)",
        "inputs rejected",
    ] {
        assert!(keys.contains(&k), "{k} missing from {keys:?}");
    }
    let stats = node.shutdown();
    assert!(stats.processed >= 1);
}

/// Same DDS type name as `sensor_msgs/Image`, other fields: the node's deserializer fails on it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct NotAnImage {
    text: String,
}

impl densepcr_msgs::message::RosMessage for NotAnImage {
    const PACKAGE: &'static str = "sensor_msgs";
    const NAME: &'static str = "Image";
    const MSG_TEXT: &'static str = "string text\n";
}
impl ros2_client::Message for NotAnImage {}

fn reject_counts(listener: &Listener) -> HashMap<String, u64> {
    let mut out = HashMap::new();
    if let Some(d) = listener.newest_diagnostics() {
        for kv in &d.status[0].values {
            if let Some(reason) = kv.key.strip_prefix("rejected: ") {
                out.insert(reason.to_owned(), kv.value.parse().unwrap_or(0));
            }
        }
    }
    out
}

#[test]
fn every_bad_raw_image_is_rejected_counted_and_the_next_good_one_works() {
    let d = domain(1);
    let node = start(d, "badraw", |p| {
        p.max_pixels = 1 << 20;
        p.max_message_bytes = 64 << 10;
    });
    let listener = Listener::new(d);
    let cam_ctx = loopback(d, "camera");
    let cam = camera::<Image>(&cam_ctx, "/image");
    let bad_cam = camera::<NotAnImage>(&cam_ctx, "/image");

    let mut unknown = image(1, 16, 16);
    unknown.encoding = "yuv422_yuy2".into();
    let mut zero = image(1, 16, 16);
    zero.width = 0;
    zero.step = 0;
    zero.data.clear();
    let mut huge = image(1, 16, 16);
    huge.width = 100_000;
    huge.height = 100_000;
    huge.step = 300_000;
    let mut step = image(1, 16, 16);
    step.step = 10;
    let mut short = image(1, 16, 16);
    short.data.truncate(100);
    let mut long = image(1, 16, 16);
    long.data.extend_from_slice(&[0; 7]);
    // Within max_pixels, over max_message_bytes (64 KiB): refused before it is decoded.
    let big = image(1, 160, 160);
    let cases = [
        (unknown, "unknown_encoding"),
        (zero, "zero_size"),
        (huge, "too_many_pixels"),
        (step, "step_too_small"),
        (short, "data_too_short"),
        (long, "data_too_long"),
        (big, "message_too_large"),
    ];

    for (msg, reason) in &cases {
        until(
            &cam,
            msg,
            || reject_counts(&listener).get(*reason).copied().unwrap_or(0) > 0,
            reason,
        );
    }
    until(
        &bad_cam,
        &NotAnImage { text: "hello".into() },
        || reject_counts(&listener).contains_key("malformed_message"),
        "malformed",
    );

    let mut got = Vec::new();
    let mut order = 0;
    until(
        &cam,
        &image(77, 64, 64),
        || {
            listener.drain(&mut order, &mut got);
            [1024, 4096, 16384].iter().all(|n| got.iter().any(|g| g.0 == *n && g.1 == 77))
        },
        "three levels after the bad inputs",
    );
    let stats = node.shutdown();
    for (_, reason) in &cases {
        assert!(
            stats.rejected.get(reason).copied().unwrap_or(0) >= 1,
            "{reason}: {:?}",
            stats.rejected
        );
    }
    assert_eq!(stats.inference_errors, 0);
}

#[test]
fn compressed_transport_rejects_corrupt_data_and_decodes_png() {
    let d = domain(2);
    let node = start(d, "compressed", |p| p.image_transport = Transport::Compressed);
    assert_eq!(node.input_topic, "/image/compressed");
    let listener = Listener::new(d);
    let cam_ctx = loopback(d, "camera");
    let cam = camera::<CompressedImage>(&cam_ctx, "/image/compressed");

    let header = Header { stamp: Time { sec: 9, nanosec: 0 }, frame_id: "cam".into() };
    let corrupt = CompressedImage {
        header: header.clone(),
        format: "jpeg".into(),
        data: vec![0xff, 0xd8, 0xff, 0, 1, 2],
    };
    let unknown =
        CompressedImage { header: header.clone(), format: "theora".into(), data: vec![1, 2, 3] };
    until(
        &cam,
        &corrupt,
        || reject_counts(&listener).contains_key("corrupt_codec_data"),
        "corrupt jpeg",
    );
    until(
        &cam,
        &unknown,
        || reject_counts(&listener).contains_key("unknown_format"),
        "unknown format",
    );

    let mut png = Vec::new();
    let img = image::RgbImage::from_fn(48, 32, |x, y| image::Rgb([x as u8 * 5, y as u8 * 7, 100]));
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).expect("png");
    let good = CompressedImage {
        header: Header { stamp: Time { sec: 10, nanosec: 0 }, frame_id: "cam".into() },
        format: "png".into(),
        data: png,
    };
    let mut got = Vec::new();
    let mut order = 0;
    until(
        &cam,
        &good,
        || {
            listener.drain(&mut order, &mut got);
            [1024, 4096, 16384].iter().all(|n| got.iter().any(|g| g.0 == *n && g.1 == 10))
        },
        "three levels from a PNG",
    );
    drop(node);
}

#[test]
fn lazy_without_subscribers_and_levels_parameter() {
    let d = domain(3);
    let node = start(d, "lazy", |p| p.levels = vec![1024, 4096]);
    assert_eq!(node.cloud_topics, ["/densepcr/points_1024", "/densepcr/points_4096"]);
    let cam_ctx = loopback(d, "camera");
    let cam = camera::<Image>(&cam_ctx, "/image");
    let msg = image(5, 32, 32);
    let start = Instant::now();
    while node.stats.lock().map(|s| s.skipped_lazy).unwrap_or(0) < 3 {
        assert!(start.elapsed() < WAIT, "frames never reached the node");
        let _ = cam.publish(msg.clone());
        std::thread::sleep(Duration::from_millis(100));
    }
    let s = node.shutdown();
    assert_eq!(s.processed, 0, "inference ran with nobody listening");
}

fn diag_value(d: &DiagnosticArray, key: &str) -> Option<String> {
    d.status.first()?.values.iter().find(|kv| kv.key == key).map(|kv| kv.value.clone())
}

/// Waits for a `/diagnostics` message that `ok` accepts; returns it.
fn diagnostics_until(
    listener: &Listener,
    what: &str,
    ok: impl Fn(&DiagnosticArray) -> bool,
) -> DiagnosticArray {
    let start = Instant::now();
    loop {
        if let Some(d) = listener.newest_diagnostics().filter(|d| ok(d)) {
            return d;
        }
        assert!(start.elapsed() < WAIT, "timed out waiting for diagnostics: {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Faults: the camera leaves and a new one comes (the node rediscovers it without a restart,
/// and `/diagnostics` shows the loss and the return); a subscriber leaves mid-stream (the
/// others keep getting every level, and the count drops).
#[test]
fn a_camera_that_leaves_and_returns_and_a_subscriber_that_leaves_mid_stream() {
    let d = domain(3);
    let node = start(d, "peerloss", |p| p.diagnostics_period_secs = 0.2);
    let listener = Listener::new(d);
    let mut got = Vec::new();
    let mut order = 0;
    let frame = |listener: &Listener,
                 cam: &Publisher<Image>,
                 sec: i32,
                 got: &mut Vec<_>,
                 order: &mut u64| {
        until(
            cam,
            &image(sec, 96, 64),
            || {
                listener.drain(order, got);
                got.iter().any(|g: &(usize, i32, u64, PointCloud2)| g.0 == 16384 && g.1 == sec)
            },
            &format!("the finest level of frame {sec}"),
        );
    };

    let cam_ctx = loopback(d, "camera");
    let cam = camera::<Image>(&cam_ctx, "/image");
    frame(&listener, &cam, 1, &mut got, &mut order);
    diagnostics_until(&listener, "one image publisher", |d| {
        diag_value(d, "image publishers").as_deref() == Some("1")
    });

    // The camera's participant leaves (its process stopped): the node notices and says so.
    drop(cam);
    drop(cam_ctx);
    let lost = diagnostics_until(&listener, "the publisher lost", |d| {
        diag_value(d, "image publishers lost").as_deref() == Some("1")
    });
    assert_eq!(diag_value(&lost, "image publishers").as_deref(), Some("0"));
    let lost = diagnostics_until(&listener, "WARN once idle", |d| {
        d.status[0].message.starts_with("image publisher lost")
    });
    assert_eq!(lost.status[0].level, densepcr_msgs::diagnostic_msgs::DiagnosticStatus::WARN);

    // A new camera (new participant, new GUIDs) is discovered and served, nothing restarted.
    let cam_ctx = loopback(d, "camera2");
    let cam = camera::<Image>(&cam_ctx, "/image");
    frame(&listener, &cam, 2, &mut got, &mut order);
    diagnostics_until(&listener, "the publisher back", |d| {
        diag_value(d, "image publishers").as_deref() == Some("1")
    });

    // A second viewer joins, then leaves mid-stream: the first keeps getting every level.
    let second = Listener::new(d);
    diagnostics_until(&listener, "two subscribers", |d| {
        diag_value(d, "points_16384 subscribers").as_deref() == Some("2")
    });
    let (mut got2, mut order2) = (Vec::new(), 0);
    frame(&second, &cam, 3, &mut got2, &mut order2);
    let mut second = Some(second);
    for i in 0..30 {
        let _ = cam.publish(image(100 + i, 96, 64));
        std::thread::sleep(Duration::from_millis(50));
        if i == 6 {
            drop(second.take());
        }
    }
    diagnostics_until(&listener, "one subscriber again", |d| {
        diag_value(d, "points_16384 subscribers").as_deref() == Some("1")
    });
    frame(&listener, &cam, 4, &mut got, &mut order);
    for n in [1024, 4096, 16384] {
        assert!(
            got.iter().any(|g| g.0 == n && g.1 == 4),
            "level {n} of frame 4 after the viewer left"
        );
    }
    let stats = node.shutdown();
    assert_eq!(stats.inference_errors, 0);
    assert_eq!(stats.publisher_losses, 1);
}

/// A small tmpfs of our own at a fresh directory; unmounted on drop. `None` (and a SKIPPED line)
/// outside CI when this process may not mount.
struct SmallDisk(PathBuf);

impl SmallDisk {
    fn new(tag: &str, size: &str) -> Option<Self> {
        let dir = std::env::temp_dir().join(format!("densepcr-full-{}-{tag}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("mount point");
        let ok = std::process::Command::new("mount")
            .args([
                "-t",
                "tmpfs",
                "-o",
                &format!("size={size}"),
                "densepcr-test",
                dir.to_str().expect("utf8"),
            ])
            .status()
            .is_ok_and(|s| s.success());
        if !ok {
            assert!(std::env::var_os("CI").is_none(), "cannot mount a tmpfs at {}", dir.display());
            eprintln!("SKIPPED (not in CI): cannot mount a tmpfs (needs root)");
            return None;
        }
        Some(Self(dir))
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg(&self.0).status();
        let _ = std::fs::remove_dir(&self.0);
    }
}

/// Faults: the disk fills while the node records. It says so once (log, `/diagnostics` WARN
/// and the `recording` key), stops recording, keeps publishing every level, shuts down
/// cleanly; the bag left behind recovers to its complete chunks.
#[test]
fn a_full_disk_stops_recording_and_nothing_else() {
    let Some(disk) = SmallDisk::new("rec", "1500k") else { return };
    let bag = disk.0.join("rec.mcap");
    let d = domain(4);
    let node = start(d, "diskfull", |p| {
        p.record = bag.display().to_string();
        p.diagnostics_period_secs = 0.2;
    });
    let listener = Listener::new(d);
    let cam_ctx = loopback(d, "camera");
    let cam = camera::<Image>(&cam_ctx, "/image");
    let mut got = Vec::new();
    let mut order = 0;
    // Frames until the recorder hits the end of the disk (each frame is ~360 KB uncompressed).
    let mut sec = 1;
    let full = loop {
        assert!(sec < 200, "the disk never filled");
        until(
            &cam,
            &image(sec, 96, 64),
            || {
                listener.drain(&mut order, &mut got);
                got.iter().any(|g| g.0 == 16384 && g.1 == sec)
            },
            "a frame while recording",
        );
        if let Some(d) = listener.newest_diagnostics()
            && diag_value(&d, "recording").is_some_and(|v| v.starts_with("stopped"))
        {
            break d;
        }
        sec += 1;
    };
    let reason = diag_value(&full, "recording").expect("recording");
    assert!(reason.contains("No space left on device"), "{reason}");
    assert_eq!(full.status[0].level, densepcr_msgs::diagnostic_msgs::DiagnosticStatus::WARN);
    assert!(full.status[0].message.starts_with("recording stopped"), "{}", full.status[0].message);
    // Still publishing: the next frames arrive at every level.
    for s in [1000, 1001] {
        until(
            &cam,
            &image(s, 96, 64),
            || {
                listener.drain(&mut order, &mut got);
                [1024, 4096, 16384].iter().all(|n| got.iter().any(|g| g.0 == *n && g.1 == s))
            },
            "every level after the disk filled",
        );
    }
    let stats = node.shutdown();
    assert_eq!(stats.inference_errors, 0);
    assert_eq!(
        stats.sink_errors.get("mcap").copied().unwrap_or(0)
            + stats.sink_errors.get("mcap_input").copied().unwrap_or(0),
        1,
        "one failure, then silence: {:?}",
        stats.sink_errors
    );
    // What reached the disk is a bag of complete chunks plus a cut one: recover saves them.
    let out =
        std::env::temp_dir().join(format!("densepcr-full-{}-recovered.mcap", std::process::id()));
    let report = densepcr_bags::repair::recover(&bag, &out, Default::default()).expect("recover");
    assert!(report.saved >= 4, "saved only {} messages from {sec} frames", report.saved);
    let back = densepcr_bags::read::read_all(&std::fs::read(&out).expect("read")).expect("valid");
    assert!(back.complete && back.messages == report.saved && back.undecodable == 0);
    eprintln!(
        "disk full after {sec} frames; recover saved {} messages ({} from the cut chunk)",
        report.saved, report.from_cut_chunks
    );
    std::fs::remove_file(&out).ok();
}

fn camera_info(w: u32, h: u32, f: f64) -> densepcr_msgs::sensor_msgs::CameraInfo {
    let header = Header { stamp: Time { sec: 0, nanosec: 0 }, frame_id: "camera_optical".into() };
    let (cx, cy) = (f64::from(w) / 2.0, f64::from(h) / 2.0);
    densepcr_ml::sample_bag::pinhole_info(&header, w, h, [f, f, cx, cy])
}

/// A 32FC1 depth image of `metres` everywhere, stamped like the colour image `sec`.
fn flat_depth(sec: i32, w: u32, h: u32, metres: f32) -> Image {
    Image {
        header: Header { stamp: Time { sec, nanosec: 5 }, frame_id: "camera_optical".into() },
        height: h,
        width: w,
        encoding: "32FC1".into(),
        is_bigendian: 0,
        step: w * 4,
        data: (0..w * h).flat_map(|_| metres.to_le_bytes()).collect(),
    }
}

/// IoU of the 2-D box of `points` projected through the pinhole `(f, cx, cy)` with `bbox`.
fn projected_iou(points: &[[f32; 3]], f: f64, c: (f64, f64), bbox: [f64; 4]) -> f64 {
    let mut b = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
    for p in points {
        let z = f64::from(p[2]);
        assert!(z > 0.0, "a placed point behind the camera: {p:?}");
        let (u, v) = (f * f64::from(p[0]) / z + c.0, f * f64::from(p[1]) / z + c.1);
        b = [b[0].min(u), b[1].min(v), b[2].max(u), b[3].max(v)];
    }
    let iw = (b[2].min(bbox[2]) - b[0].max(bbox[0])).max(0.0);
    let ih = (b[3].min(bbox[3]) - b[1].max(bbox[1])).max(0.0);
    let area = |r: [f64; 4]| (r[2] - r[0]) * (r[3] - r[1]);
    iw * ih / (area(b) + area(bbox) - iw * ih)
}

/// `cloud_frame:=camera` over DDS: before any `CameraInfo` the clouds stay in the object frame
/// and `/diagnostics` says why; with `camera_info` and an aligned 32FC1 `depth` they come in the
/// image's optical frame, project onto the centre crop and sit at the depth; without a depth
/// image of the stamp, the size prior places them (`object_size`).
#[test]
fn camera_info_and_depth_place_the_clouds_in_the_optical_frame() {
    use densepcr_msgs::sensor_msgs::CameraInfo;
    use densepcr_node::camera::CloudFrameMode;
    let d = domain(0);
    let node = start(d, "camera_frame", |p| {
        p.cloud_frame = CloudFrameMode::Camera;
        p.frame_id = "object".into();
        p.levels = vec![1024];
    });
    let listener = Listener::new(d);
    let cam_ctx = loopback(d, "camera");
    let (images, infos, depths) = (
        camera::<Image>(&cam_ctx, "/image"),
        camera::<CameraInfo>(&cam_ctx, "/camera_info"),
        camera::<Image>(&cam_ctx, "/depth"),
    );
    let (w, h, f) = (96, 64, 80.0);
    let centre_square = [16.0, 0.0, 80.0, 64.0];
    let mut got = Vec::new();
    let mut order = 0;
    let mut cloud_of = |sec: i32, got: &mut Vec<(usize, i32, u64, PointCloud2)>| {
        listener.drain(&mut order, got);
        got.iter().rev().find(|g| g.0 == 1024 && g.1 == sec).map(|g| g.3.clone())
    };

    // No calibration yet: the object frame, the node's frame_id, and the reason counted.
    let mut first = None;
    until(
        &images,
        &image(1, w, h),
        || {
            first = cloud_of(1, &mut got);
            first.is_some()
        },
        "an unplaced cloud",
    );
    assert_eq!(first.expect("cloud").header.frame_id, "object");
    diagnostics_until(&listener, "frames not placed: no_camera_info", |d| {
        diag_value(d, "frames not placed: no_camera_info").is_some_and(|v| v != "0")
    });

    // The calibration (kept: the newest replaces the last), then depth and colour of stamp 2.
    let info = camera_info(w, h, f);
    let mut placed = None;
    let start = Instant::now();
    while placed.is_none() {
        assert!(start.elapsed() < WAIT, "timed out: a cloud placed by depth");
        let _ = infos.publish(info.clone());
        let _ = depths.publish(flat_depth(2, w, h, 2.0));
        std::thread::sleep(Duration::from_millis(30));
        let _ = images.publish(image(2, w, h));
        std::thread::sleep(Duration::from_millis(100));
        placed = cloud_of(2, &mut got).filter(|c| c.header.frame_id == "camera_optical");
    }
    let pts = densepcr_msgs::cloud::points_from_point_cloud2(&placed.expect("cloud")).expect("xyz");
    let iou = projected_iou(&pts, f, (48.0, 32.0), centre_square);
    assert!(iou >= 0.7, "projection IoU with the centre crop {iou:.3}");
    let zs: Vec<f32> = pts.iter().map(|p| p[2]).collect();
    let (zmin, zmax) = zs.iter().fold((f32::MAX, f32::MIN), |(a, b), z| (a.min(*z), b.max(*z)));
    // The visible front at the depth (2 m): the cloud straddles or sits behind it.
    assert!(zmin < 2.05 && zmax > 1.95 && zmin > 0.5, "z range {zmin:.3}..{zmax:.3} m");
    diagnostics_until(&listener, "objects placed by depth", |d| {
        diag_value(d, "objects placed by depth").is_some_and(|v| v != "0")
    });

    // Stamp 3 has no depth image (sync_slop 0): the size prior, 0.5 m by default.
    let mut prior = None;
    until(
        &images,
        &image(3, w, h),
        || {
            prior = cloud_of(3, &mut got);
            prior.is_some()
        },
        "a cloud placed by the size prior",
    );
    let prior = prior.expect("cloud");
    assert_eq!(prior.header.frame_id, "camera_optical");
    let pts = densepcr_msgs::cloud::points_from_point_cloud2(&prior).expect("xyz");
    let iou = projected_iou(&pts, f, (48.0, 32.0), centre_square);
    assert!(iou >= 0.7, "projection IoU with the centre crop (size prior) {iou:.3}");
    diagnostics_until(&listener, "objects placed by size_prior", |d| {
        diag_value(d, "objects placed by size_prior").is_some_and(|v| v != "0")
    });
    node.shutdown();
}
