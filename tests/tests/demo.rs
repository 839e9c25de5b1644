//! `densepcr demo` end to end, as a newcomer runs it: the shipped model and sample bag, DDS on
//! loopback only, then the bag it wrote read by independent readers (PyPI `mcap`,
//! `mcap-ros2-support`, `rosbags`) and the `.rrd` by the PyPI Rerun reader.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test helpers: a panic is a failed test

use densepcr_tests as common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use densepcr_bags::{Bag, Payload};
use serde_json::Value;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
fn demo_reconstructs_every_frame_and_writes_readable_files() {
    let out = std::env::temp_dir().join(format!("densepcr-demo-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let run = Command::new(densepcr_tests::densepcr_bin())
        .args(["demo", "--out"])
        .arg(&out)
        .current_dir(repo())
        // A domain no other test holds (the demo's default derives one from its pid).
        .env("ROS_DOMAIN_ID", densepcr_tests::dds_domain().to_string())
        .output()
        .expect("run densepcr demo");
    let stdout = String::from_utf8_lossy(&run.stdout);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "demo failed\nstdout:\n{stdout}\nstderr:\n{stderr}");

    // The sample bag's frames, to compare against.
    let sample = Bag::open(&repo().join("bags/samples/sample.mcap")).expect("sample bag");
    let cam = sample.topic("/camera/image_raw").expect("camera topic");
    let n = sample.payloads(Some(&[cam])).count();
    assert!(n >= 4, "sample bag has {n} frames");
    for level in [1024, 4096, 16384] {
        assert!(
            stdout.contains(&format!("| {level} | {n}/{n} |")),
            "level {level} row missing:\n{stdout}"
        );
    }
    assert!(stdout.contains("every level arrived for every frame"), "{stdout}");

    // Our reader: the recorded inputs and every level of every frame, stamps copied.
    let bag = Bag::open(&out.join("demo-out.mcap")).expect("demo-out.mcap");
    assert!(bag.complete(), "demo-out.mcap has no complete summary");
    let e = densepcr_bags::distro::errors(&bag);
    assert!(e.is_empty(), "demo-out.mcap on Humble or Jazzy: {e:#?}");
    let mut by_topic: BTreeMap<String, Vec<(i32, u32, usize)>> = BTreeMap::new();
    for m in bag.payloads(None) {
        let (raw, p) = m.expect("message");
        let topic = bag.topics[raw.topic].name.clone();
        let entry = match p {
            Payload::Image(i) => {
                (i.header.stamp.sec, i.header.stamp.nanosec, (i.width * i.height) as usize)
            }
            Payload::PointCloud2(c) => {
                assert_eq!(c.header.frame_id, "camera_optical_frame");
                (c.header.stamp.sec, c.header.stamp.nanosec, (c.width * c.height) as usize)
            }
            other => panic!("unexpected {:?} on {topic}", other.kind()),
        };
        by_topic.entry(topic).or_default().push(entry);
    }
    // The player stamps each frame when it sends it, as a live camera would; every level
    // carries its image's stamp.
    let stamps: Vec<(i32, u32)> =
        by_topic["/camera/image_raw"].iter().map(|g| (g.0, g.1)).collect();
    assert_eq!(stamps.len(), n);
    assert!(stamps.windows(2).all(|w| w[0] < w[1]), "stamps not increasing: {stamps:?}");
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_secs()
        as i32;
    assert!((now - stamps[0].0).abs() < 600, "frames were not stamped now: {stamps:?}");
    for level in [1024usize, 4096, 16384] {
        let got = &by_topic[&format!("/densepcr/points_{level}")];
        let got_stamps: Vec<(i32, u32)> = got.iter().map(|g| (g.0, g.1)).collect();
        assert_eq!(got_stamps, stamps, "level {level} stamps");
        assert!(got.iter().all(|g| g.2 == level));
    }

    // Independent readers agree on every message (the script exits 1 otherwise).
    if let Some(py) = common::venv_python("bags") {
        let r = Command::new(py)
            .arg(repo().join("bags/tests/py/read_bag.py"))
            .arg(out.join("demo-out.mcap"))
            .output()
            .expect("read_bag.py");
        assert!(r.status.success(), "independent readers: {}", String::from_utf8_lossy(&r.stderr));
        let v: Value = serde_json::from_slice(&r.stdout).expect("json");
        let file = &v["mcap"]["files"][0];
        assert_eq!(file["profile"], "ros2", "{file}");
        let topics = &v["rosbags"]["topics"];
        assert_eq!(topics["/densepcr/points_16384"]["msgtype"], "sensor_msgs/msg/PointCloud2");
        assert_eq!(topics["/densepcr/points_16384"]["count"].as_u64(), Some(n as u64));
        assert_eq!(topics["/camera/image_raw"]["msgtype"], "sensor_msgs/msg/Image");
    }

    // The Rerun reader: the three level entities with every frame's points, and the image (the
    // binary has the `rerun` feature: this crate's node dependency turns it on).
    if let Some(py) = common::venv_python("rerun") {
        let r = Command::new(py)
            .arg(repo().join("tests/py/rrd_summary.py"))
            .arg(out.join("demo.rrd"))
            .output()
            .expect("rrd_summary.py");
        assert!(r.status.success(), "rerun reader: {}", String::from_utf8_lossy(&r.stderr));
        let v: Value = serde_json::from_slice(&r.stdout).expect("json");
        assert_eq!(v["recordings"], 1, "{v}");
        for level in [1024u64, 4096, 16384] {
            let e = &v["entities"][format!("/world/cloud_{level}")];
            let pts: Vec<u64> = e["points"]
                .as_array()
                .unwrap_or_else(|| panic!("no /world/cloud_{level} in {v}"))
                .iter()
                .map(|p| p.as_u64().unwrap())
                .collect();
            assert_eq!(pts, vec![level; n], "points of /world/cloud_{level}");
        }
        assert!(v["entities"].get("/camera/image").is_some(), "no /camera/image: {v}");
    }

    assert!(out.join("preview.png").exists(), "no preview.png");
    let _ = std::fs::remove_dir_all(&out);
}

/// `densepcr demo --detections`: the shipped detections bag (three objects per frame) through
/// the node in `input:=detections` over DDS; the recording holds, per frame, every level with
/// the objects' ids and the Detection3DArray, on the stamps the player gave.
#[test]
fn demo_with_detections_reconstructs_every_object_of_every_frame() {
    use densepcr_msgs::cloud::ids_from_point_cloud2;
    let out = std::env::temp_dir().join(format!("densepcr-demo-det-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let run = Command::new(densepcr_tests::densepcr_bin())
        .args(["demo", "--detections", "--out"])
        .arg(&out)
        .current_dir(repo())
        .env("ROS_DOMAIN_ID", densepcr_tests::dds_domain().to_string())
        .output()
        .expect("run densepcr demo --detections");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "demo failed\n{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(stdout.contains("every level arrived for every frame"), "{stdout}");
    assert!(stdout.contains("objects      17 reconstructed in 6 frames"), "{stdout}");
    let bag = Bag::open(&out.join("demo-out.mcap")).expect("demo-out.mcap");
    let (mut clouds, mut boxes, mut images) = (BTreeMap::new(), BTreeMap::new(), 0);
    for m in bag.payloads(None) {
        let (raw, p) = m.expect("message");
        match p {
            Payload::Image(_) => images += 1,
            Payload::PointCloud2(c) => {
                let ids = ids_from_point_cloud2(&c).expect("id field");
                clouds
                    .entry(bag.topics[raw.topic].name.clone())
                    .or_insert_with(Vec::new)
                    .push((c.header.stamp, ids.len()));
            }
            Payload::Detection3DArray(a) => {
                boxes.insert(a.header.stamp, a.detections.len());
            }
            _ => {}
        }
    }
    assert_eq!(images, 6);
    assert_eq!(boxes.values().sum::<usize>(), 17, "{boxes:?}");
    for level in [1024usize, 4096, 16384] {
        let got = &clouds[&format!("/densepcr/points_{level}")];
        assert_eq!(got.len(), 6);
        for (stamp, points) in got {
            assert_eq!(*points, level * boxes[stamp], "level {level}");
        }
    }
    let _ = std::fs::remove_dir_all(&out);
}
