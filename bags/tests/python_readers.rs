//! Every file our writer writes is read by independent readers: `rosbags` (parsing the schema
//! texts in the file, QoS from the channel metadata / metadata.yaml), Foxglove's `mcap` and
//! `mcap-ros2-support` (decoding from the schema texts). Types, schemas, QoS, timestamps and
//! message bytes must all match what we wrote.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use common::*;
use densepcr_bags::write::Compression;
use densepcr_bags::{BagWriter, Kind, WriterOptions};
use densepcr_msgs::cdr;
use serde_json::Value;

/// (topic, log_time, publish_time, sha256 of the CDR) of every message `write_sample` writes.
fn expected(frames: u64, points: usize) -> Vec<(String, u64, u64, String)> {
    let mut v = Vec::new();
    for i in 0..frames {
        let stamp = log_time(i) - 1_500_000;
        v.push((
            "/camera/image_raw".into(),
            log_time(i),
            stamp,
            sha256(&cdr::encode(&image(i)).expect("cdr")),
        ));
        v.push((
            "/camera/image_raw/compressed".into(),
            log_time(i) + 1,
            stamp,
            sha256(&cdr::encode(&compressed(i)).expect("cdr")),
        ));
        v.push((
            "/densepcr/points_1024".into(),
            log_time(i) + 2,
            stamp,
            sha256(&cdr::encode(&cloud(i, points)).expect("cdr")),
        ));
        v.push((
            "/diagnostics".into(),
            log_time(i) + 3,
            stamp,
            sha256(&cdr::encode(&diagnostics(i)).expect("cdr")),
        ));
        let clock = densepcr_msgs::rosgraph_msgs::Clock { clock: header(i, "").stamp };
        v.push((
            "/clock".into(),
            log_time(i) + 4,
            stamp,
            sha256(&cdr::encode(&clock).expect("cdr")),
        ));
        v.push((
            "/detections".into(),
            log_time(i) + 5,
            stamp,
            sha256(&cdr::encode(&detections(i)).expect("cdr")),
        ));
        v.push((
            "/densepcr/detections_3d".into(),
            log_time(i) + 6,
            stamp,
            sha256(&cdr::encode(&detections_3d(i)).expect("cdr")),
        ));
    }
    v
}

fn check(json: &Value, frames: u64, points: usize, compression: &str) {
    assert_eq!(json["readers_disagree"], 0);
    let want = expected(frames, points);
    let file = &json["mcap"]["files"][0];
    assert_eq!(file["profile"], "ros2");
    assert_eq!(file["chunk_compression"], serde_json::json!([compression]));
    let stats = &file["statistics"];
    assert_eq!(stats["message_count"], want.len() as u64);
    // Schemas: the type names and our full ros2msg texts, verbatim.
    let schemas = file["schemas"].as_object().expect("schemas");
    for kind in Kind::ALL.into_iter().filter(|k| *k != Kind::CameraInfo) {
        let s = schemas
            .values()
            .find(|s| s["name"] == kind.type_name())
            .unwrap_or_else(|| panic!("schema {kind:?}"));
        assert_eq!(s["encoding"], "ros2msg");
        assert_eq!(s["data"], kind.schema_text());
    }
    for ch in file["channels"].as_object().expect("channels").values() {
        assert_eq!(ch["message_encoding"], "cdr");
        assert!(ch["metadata"]["offered_qos_profiles"].is_string());
        assert!(ch["metadata"]["topic_type_hash"].as_str().expect("hash").starts_with("RIHS01_"));
    }
    let meta = &file["metadata"]["rosbag2"]["serialized_metadata"];
    assert!(meta.as_str().expect("rosbag2 metadata").contains("version: 8"));
    // Messages: both readers, in log-time order, with our times and bytes.
    for reader in ["mcap", "rosbags"] {
        let msgs = json[reader]["messages"].as_array().expect("messages");
        assert_eq!(msgs.len(), want.len(), "{reader}");
        for (m, (topic, log, publish, sha)) in msgs.iter().zip(&want) {
            assert_eq!(m["topic"], topic.as_str(), "{reader}");
            assert_eq!(m["log_time"], *log, "{reader}");
            assert_eq!(m["sha256"], sha.as_str(), "{reader} {topic}");
            if reader == "mcap" {
                assert_eq!(m["publish_time"], *publish);
            } else {
                // rosbags decoded to exactly the values we wrote: they serialise back to our bytes.
                assert_eq!(m["reserialized_sha256"], sha.as_str(), "{topic}");
            }
        }
    }
    // QoS as rosbags parses it.
    let topics = &json["rosbags"]["topics"];
    let img = &topics["/camera/image_raw"];
    assert_eq!(img["msgtype"], "sensor_msgs/msg/Image");
    assert_eq!(img["count"], frames);
    let q = &img["qos"][0];
    assert_eq!(
        (
            q["history"].as_str(),
            q["depth"].as_u64(),
            q["reliability"].as_str(),
            q["durability"].as_str()
        ),
        (Some("keep_last"), Some(5), Some("best_effort"), Some("volatile"))
    );
    assert_eq!(q["deadline"], serde_json::json!([9_223_372_036u64, 854_775_807u64]));
    assert_eq!(q["liveliness"], "automatic");
    assert_eq!(topics["/densepcr/points_1024"]["qos"][0]["reliability"], "reliable");
    assert_eq!(topics["/clock"]["qos"], serde_json::json!([]));
}

#[test]
fn single_files_in_every_compression_open_in_rosbags_and_mcap_ros2() {
    let Some(py) = python() else { return };
    let dir = scratch("py-single");
    for (c, name) in
        [(Compression::Zstd, "zstd"), (Compression::Lz4, "lz4"), (Compression::None, "")]
    {
        let path = dir.join(format!("bag-{}.mcap", c.as_str()));
        let mut w = BagWriter::create(
            &path,
            WriterOptions { compression: c, chunk_size: 64 << 10, ..WriterOptions::default() },
        )
        .expect("create");
        write_sample(&mut w, 6, 1024);
        w.finish().expect("finish");
        check(&read_with_python(&py, &path), 6, 1024, name);
    }
}

#[test]
fn bag_directory_with_metadata_yaml_opens_in_rosbags() {
    let Some(py) = python() else { return };
    let dir = scratch("py-dir").join("recording");
    let mut w = BagWriter::create_dir(&dir, WriterOptions::default()).expect("create");
    write_sample(&mut w, 4, 100);
    let summary = w.finish().expect("finish");
    assert!(dir.join("metadata.yaml").exists());
    assert!(dir.join("recording_0.mcap").exists());
    assert_eq!(summary.messages, 28);
    check(&read_with_python(&py, &dir), 4, 100, "zstd");
}
