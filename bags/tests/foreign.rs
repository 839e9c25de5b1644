//! Bags this project did not write: `fixtures/rosbags_bag/`, written by `rosbags` 0.11.9
//! (`fixtures/make_rosbags_bag.py`), read as a bag directory and as its single `.mcap` file.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use std::path::Path;

use common::sha256;
use densepcr_bags::distro::{self, Distro};
use densepcr_bags::qos::{INFINITE, Reliability};
use densepcr_bags::repair::{Severity, check};
use densepcr_bags::{Bag, Kind, Payload};

fn fixture() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/rosbags_bag")
}

fn expected() -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(fixture().with_file_name("rosbags_bag.expected.json"))
        .expect("expected json");
    serde_json::from_str::<Vec<serde_json::Value>>(&text).expect("json")
}

fn assert_reads_everything(bag: &Bag) {
    assert!(bag.complete(), "{:?}", bag.files[0].stop);
    let want = expected();
    let got: Vec<_> = bag.messages(None).map(|m| m.expect("message")).collect();
    assert_eq!(got.len(), want.len());
    for (m, w) in got.iter().zip(&want) {
        let t = &bag.topics[m.topic];
        assert_eq!(t.name, w["topic"].as_str().expect("topic"));
        assert_eq!(t.type_name, w["type"].as_str().expect("type"));
        assert_eq!(m.log_time, w["log_time"].as_u64().expect("time"));
        assert_eq!(sha256(&m.data), w["sha256"].as_str().expect("sha"));
    }
    // Unknown type: listed, not decoded.
    let skipped: Vec<&str> = bag.skipped_topics().iter().map(|t| t.name.as_str()).collect();
    assert_eq!(skipped, ["/chatter"]);
    // Typed: the values the script wrote.
    let mut images = 0;
    for p in bag.payloads(None) {
        let (m, p) = p.expect("decodes");
        match p {
            Payload::Image(img) => {
                let i = images as u32;
                assert_eq!(
                    (img.width, img.height, img.encoding.as_str(), img.header.frame_id.as_str()),
                    (5, 4, "rgb8", "camera")
                );
                assert_eq!(
                    img.data,
                    (0..60u32).map(|k| ((k * 11 + i) % 256) as u8).collect::<Vec<_>>()
                );
                assert_eq!(img.header.stamp.as_nanos() as u64 + 2_000_000, m.log_time);
                images += 1;
            }
            Payload::PointCloud2(c) => {
                let pts = densepcr_msgs::cloud::points_from_point_cloud2(&c).expect("xyz");
                assert_eq!(pts.len(), 8);
                assert_eq!(pts[3][0], 1.5);
            }
            Payload::CompressedImage(c) => assert_eq!(c.format, "jpeg"),
            other => panic!("unexpected {other:?}"),
        }
    }
    assert_eq!(images, 5);
    let img = &bag.topics[bag.topic("/camera/image_raw").expect("topic")];
    assert_eq!(img.kind, Some(Kind::Image));
    let q = img.qos.as_ref().expect("qos parses");
    assert_eq!(
        (q[0].reliability, q[0].depth, q[0].deadline),
        (Reliability::BestEffort, 5, INFINITE)
    );
    let pts = &bag.topics[bag.topic("/points").expect("topic")];
    assert_eq!(pts.qos.as_ref().expect("qos")[0].reliability, Reliability::Reliable);
}

#[test]
fn reads_a_rosbags_bag_directory() {
    let bag = Bag::open(&fixture()).expect("open");
    assert_eq!(bag.metadata.as_ref().expect("metadata.yaml").message_count, 20);
    assert_reads_everything(&bag);
}

#[test]
fn reads_the_rosbags_mcap_file_alone() {
    let bag = Bag::open(&fixture().join("rosbags_bag.mcap")).expect("open");
    assert_eq!(bag.files[0].library.as_deref(), Some("rosbags-0.11.9"));
    assert_eq!(
        bag.files[0].chunks.iter().map(|c| c.compression.as_str()).collect::<Vec<_>>(),
        ["zstd"]
    );
    assert_reads_everything(&bag);
}

#[test]
fn check_finds_no_errors_in_the_rosbags_bag() {
    let bag = Bag::open(&fixture()).expect("open");
    let errors: Vec<_> =
        check(&bag).into_iter().filter(|f| f.severity == Severity::Error).collect();
    assert!(errors.is_empty(), "{errors:#?}");
}

fn distro_errors(bag: &Bag, d: Distro) -> Vec<String> {
    distro::check(bag, d)
        .into_iter()
        .filter(|f| f.severity == Severity::Error)
        .map(|f| f.what)
        .collect()
}

fn rosbag2_fixture(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/rosbag2").join(name)
}

/// rosbag2's own test bags (versions 4 and 5, integer QoS) are what both distros read: the
/// ported rules find nothing in them, as a directory or as the MCAP file alone.
#[test]
fn rosbag2_test_bags_pass_the_humble_and_jazzy_rules() {
    for (dir, file) in [("talker", "talker.mcap"), ("convert_a", "rewriter_a_0.mcap")] {
        for path in [rosbag2_fixture(dir), rosbag2_fixture(dir).join(file)] {
            let bag = Bag::open(&path).expect("open");
            for d in Distro::ALL {
                let e = distro_errors(&bag, d);
                assert!(e.is_empty(), "{} on {d}: {e:#?}", path.display());
            }
        }
    }
}

/// A bag that rosbags 0.11 writes (version 9: the QoS as a YAML list of policy names) opens on
/// Jazzy and fails on Humble in both places the issue names: the list in `metadata.yaml`, and
/// the names in the channel metadata.
#[test]
fn a_version_9_bag_fails_the_humble_rules_and_passes_jazzy() {
    let bag = Bag::open(&fixture()).expect("open");
    assert_eq!(distro_errors(&bag, Distro::Jazzy), Vec::<String>::new());
    let e = distro_errors(&bag, Distro::Humble);
    assert!(
        e.iter().any(|w| w.contains("metadata.yaml")
            && w.contains("offered_qos_profiles is a sequence, not a string")),
        "{e:#?}"
    );
    assert!(
        e.iter().any(
            |w| w.contains("channel") && w.contains("history is \"keep_last\", not an integer")
        ),
        "{e:#?}"
    );
    let alone = Bag::open(&fixture().join("rosbags_bag.mcap")).expect("open");
    assert!(!distro_errors(&alone, Distro::Humble).is_empty());
}
