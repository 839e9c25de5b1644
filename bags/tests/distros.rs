//! Every bag our writer makes passes the rules that Humble's and Jazzy's rosbag2 apply before
//! `ros2 bag info` and `play` (`densepcr_bags::distro`, ported from ros2/rosbag2 on each branch):
//! single files in every compression, bag directories with `metadata.yaml`, and topics copied
//! from a version-9 bag, as `recover` copies them.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use common::*;
use densepcr_bags::distro::{self, Distro};
use densepcr_bags::qos::{self, Qos};
use densepcr_bags::repair::Severity;
use densepcr_bags::write::Compression;
use densepcr_bags::{Bag, BagWriter, WriterOptions};

fn assert_plays_everywhere(path: &std::path::Path) {
    let bag = Bag::open(path).expect("open");
    let e = distro::errors(&bag);
    assert!(e.is_empty(), "{}: {e:#?}", path.display());
}

#[test]
fn written_files_and_directories_pass_both_distros() {
    let dir = scratch("distros");
    for c in [Compression::Zstd, Compression::Lz4, Compression::None] {
        let path = dir.join(format!("bag-{}.mcap", c.as_str()));
        let mut w =
            BagWriter::create(&path, WriterOptions { compression: c, ..Default::default() })
                .expect("create");
        write_sample(&mut w, 3, 64);
        w.finish().expect("finish");
        assert_plays_everywhere(&path);
    }
    let bagdir = dir.join("recording");
    let mut w = BagWriter::create_dir(&bagdir, WriterOptions::default()).expect("create");
    write_sample(&mut w, 3, 64);
    w.finish().expect("finish");
    assert_plays_everywhere(&bagdir);
    // The form both read: version 8, the profiles one string of integer policies.
    let yaml = std::fs::read_to_string(bagdir.join("metadata.yaml")).expect("metadata.yaml");
    assert!(yaml.contains("  version: 8\n"), "{yaml}");
    assert!(
        yaml.contains("offered_qos_profiles: \"- history: 1\\n  depth: 5\\n  reliability: 2\\n"),
        "{yaml}"
    );
    let bag = Bag::open(&bagdir).expect("open");
    assert!(
        bag.topics.iter().all(|t| t.qos_yaml.starts_with("- history: 1\n") || t.qos_yaml == "[]")
    );
}

/// A topic copied with Jazzy's policy names (what `recover` does with a version-9 bag) is
/// written with integer policies, and the profiles read back the same.
#[test]
fn copied_version_9_profiles_are_rewritten_in_the_form_humble_plays() {
    let q = Qos::sensor_data();
    let names = format!(
        "- history: keep_last\n  depth: 5\n  reliability: best_effort\n  durability: volatile\n  \
         deadline:\n    sec: {s}\n    nsec: {n}\n  lifespan:\n    sec: {s}\n    nsec: {n}\n  \
         liveliness: automatic\n  liveliness_lease_duration:\n    sec: {s}\n    nsec: {n}\n  \
         avoid_ros_namespace_conventions: false",
        s = qos::INFINITE.sec,
        n = qos::INFINITE.nsec
    );
    assert_eq!(qos::parse(&names).expect("names"), vec![q]);
    let path = scratch("distros-copy").join("copy.mcap");
    let mut w = BagWriter::create(&path, WriterOptions::default()).expect("create");
    w.add_topic_raw("/x", "std_msgs/msg/Empty", "ros2msg", b"", &names, "").expect("topic");
    w.finish().expect("finish");
    let bag = Bag::open(&path).expect("open");
    assert_eq!(bag.topics[0].qos_yaml, qos::to_yaml(&[q]));
    for d in Distro::ALL {
        let e: Vec<_> =
            distro::check(&bag, d).into_iter().filter(|f| f.severity == Severity::Error).collect();
        assert!(e.is_empty(), "{d}: {e:#?}");
    }
}
