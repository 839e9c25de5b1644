//! `densepcr replay`: deterministic across runs and thread counts, and the shipped model on the
//! shipped sample bag still gives the golden clouds (`bags/samples/sample-replay.golden.mcap`,
//! made by `densepcr replay bags/samples/sample.mcap --out bags/samples/sample-replay.golden.mcap`
//! with `models/densepcr-sh3d.safetensors`).
#![allow(clippy::expect_used, clippy::unwrap_used)] // test helpers: a panic is a failed test

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use densepcr_bags::{Bag, Payload};
use densepcr_msgs::cloud::points_from_point_cloud2;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn scratch(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("densepcr-replay-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("scratch");
    d
}

fn replay(out: &Path, checkpoint: Option<&Path>, threads: &str) {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_densepcr"));
    cmd.arg("replay").arg(repo().join("bags/samples/sample.mcap")).arg("--out").arg(out);
    if let Some(c) = checkpoint {
        cmd.arg("--checkpoint").arg(c);
    }
    let o = cmd.env("RAYON_NUM_THREADS", threads).output().expect("run replay");
    assert!(o.status.success(), "replay failed: {}", String::from_utf8_lossy(&o.stderr));
}

/// (topic, stamp) → points of every cloud in a bag.
fn clouds(path: &Path) -> BTreeMap<(String, i32, u32), Vec<[f32; 3]>> {
    let bag = Bag::open(path).expect("open");
    let mut out = BTreeMap::new();
    for m in bag.payloads(None) {
        let (raw, p) = m.expect("message");
        if let Payload::PointCloud2(c) = p {
            let key = (bag.topics[raw.topic].name.clone(), c.header.stamp.sec, c.header.stamp.nanosec);
            out.insert(key, points_from_point_cloud2(&c).expect("cloud"));
        }
    }
    out
}

#[test]
fn replay_is_byte_identical_across_runs_and_thread_counts() {
    // Same file name in three folders: the rosbag2 metadata record names the file.
    let dir = scratch("det");
    let [a, b, c] = ["a", "b", "c"].map(|d| {
        std::fs::create_dir_all(dir.join(d)).expect("dir");
        dir.join(d).join("out.mcap")
    });
    replay(&a, None, "2");
    replay(&b, None, "2");
    replay(&c, None, "1");
    let (ba, bb, bc) = (std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap(), std::fs::read(&c).unwrap());
    assert!(ba == bb, "two runs gave different bytes");
    assert!(ba == bc, "1 and 2 threads gave different bytes");
    let got = clouds(&a);
    assert_eq!(got.len(), 8 * 3, "8 frames × 3 levels");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn shipped_model_on_the_sample_bag_gives_the_golden_clouds() {
    let golden = repo().join("bags/samples/sample-replay.golden.mcap");
    let dir = scratch("golden");
    let out = dir.join("out.mcap");
    replay(&out, None, "2");
    let (want, got) = (clouds(&golden), clouds(&out));
    assert_eq!(want.keys().collect::<Vec<_>>(), got.keys().collect::<Vec<_>>(), "topics and stamps");
    let mut worst = 0f32;
    for (k, w) in &want {
        let g = &got[k];
        assert_eq!(w.len(), g.len(), "{k:?}");
        for (p, q) in w.iter().zip(g) {
            for i in 0..3 {
                worst = worst.max((p[i] - q[i]).abs());
            }
        }
    }
    // The points are O(0.5); 1e-4 allows for another CPU's instruction set, not a changed model.
    assert!(worst <= 1e-4, "largest difference from the golden clouds: {worst}");
    let _ = std::fs::remove_dir_all(&dir);
}
