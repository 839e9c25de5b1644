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
    let mut cmd = Command::new(densepcr_tests::densepcr_bin());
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
            let key =
                (bag.topics[raw.topic].name.clone(), c.header.stamp.sec, c.header.stamp.nanosec);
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
    let (ba, bb, bc) =
        (std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap(), std::fs::read(&c).unwrap());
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
    // The golden and what replay writes play on Humble and on Jazzy.
    for b in [&golden, &out] {
        let e = densepcr_bags::distro::errors(&Bag::open(b).expect("open"));
        assert!(e.is_empty(), "{}: {e:#?}", b.display());
    }
    let (want, got) = (clouds(&golden), clouds(&out));
    assert_eq!(
        want.keys().collect::<Vec<_>>(),
        got.keys().collect::<Vec<_>>(),
        "topics and stamps"
    );
    // The network is continuous but for the dense stages' ball query (strict `<` on the
    // distance): an input point 1e-6 away on another GEMM kernel (AVX-512 vs AVX2, another
    // blocking) can enter or leave a ball, which moves that centre's 4 children by up to the
    // fold's size. So every point must match to 1e-4 unless its centre's ball group differs
    // between the two input clouds, or a member of that group itself moved by more than 1e-4
    // (checked level by level, with the model's own radii); and such points must be rare.
    let cfg = densepcr_model::net::Config::paper();
    type Pair<'a> = (&'a Vec<[f32; 3]>, &'a Vec<[f32; 3]>);
    let mut by_stamp: BTreeMap<(i32, u32), BTreeMap<usize, Pair>> = BTreeMap::new();
    for (k, w) in &want {
        let g = &got[k];
        assert_eq!(w.len(), g.len(), "{k:?}");
        by_stamp.entry((k.1, k.2)).or_default().insert(w.len(), (w, g));
    }
    let moved = |a: &[f32; 3], b: &[f32; 3]| (0..3).any(|i| (a[i] - b[i]).abs() > 1e-4);
    let (mut over, mut total) = (0usize, 0usize);
    for (stamp, levels) in &by_stamp {
        for (&n, &(w, g)) in levels {
            let bad: Vec<usize> = (0..n).filter(|&j| moved(&w[j], &g[j])).collect();
            over += bad.len();
            total += n;
            if bad.is_empty() {
                continue;
            }
            let stage = (n / cfg.coarse_points).trailing_zeros() as usize / 2; // 4096 → 1, 16384 → 2
            assert!(
                stage >= 1,
                "{stamp:?}: level {n} (the FC output) moved at {} points",
                bad.len()
            );
            let spec = &cfg.dense[stage - 1];
            let (wi, gi) = levels[&(n / 4)];
            let gw = densepcr_model::ops::ball_query::ball_query(wi, wi, spec.radius, spec.k)
                .expect("ball query");
            let gg = densepcr_model::ops::ball_query::ball_query(gi, gi, spec.radius, spec.k)
                .expect("ball query");
            for j in bad {
                let c = j / 4;
                let (mw, mg) =
                    (&gw.idx[c * spec.k..(c + 1) * spec.k], &gg.idx[c * spec.k..(c + 1) * spec.k]);
                let explained = mw != mg
                    || std::iter::once(c as u32)
                        .chain(mw.iter().copied())
                        .any(|i| moved(&wi[i as usize], &gi[i as usize]));
                assert!(
                    explained,
                    "{stamp:?} level {n} point {j}: {:?} vs golden {:?}, and its ball group did not change",
                    g[j], w[j]
                );
            }
        }
    }
    eprintln!(
        "{over} of {total} points differ from the golden clouds by more than 1e-4, each from a changed ball group"
    );
    assert!(
        over * 1000 <= total,
        "{over} of {total} points differ: more than ball-query boundary cases"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `input:=detections` offline: the sample detections bag (`densepcr data sample-bag --objects 3
/// --frames 6 --width 480 --height 200`), each image paired with its `Detection2DArray`, gives
/// per level one cloud per frame holding every chosen object with its `id`, and the boxes.
#[test]
fn replay_of_a_detections_bag_gives_every_object_with_its_id_and_box() {
    use densepcr_msgs::cloud::ids_from_point_cloud2;
    let dir = scratch("detections");
    let out = dir.join("out.mcap");
    let o = Command::new(densepcr_tests::densepcr_bin())
        .arg("replay")
        .arg(repo().join("bags/samples/sample-detections.mcap"))
        .arg("--out")
        .arg(&out)
        .args(["--ros-args", "-p", "input:=detections"])
        .output()
        .expect("run replay");
    assert!(o.status.success(), "replay failed: {}", String::from_utf8_lossy(&o.stderr));
    let input = Bag::open(&repo().join("bags/samples/sample-detections.mcap")).expect("input");
    let mut arrays = BTreeMap::new();
    for m in input.payloads(None) {
        if let (_, Payload::Detection2DArray(d)) = m.expect("message") {
            arrays.insert((d.header.stamp.sec, d.header.stamp.nanosec), d);
        }
    }
    assert_eq!(arrays.len(), 6);
    // The boxes the node keeps: shorter side ≥ min_detection_size (8 px).
    let kept =
        |d: &densepcr_msgs::vision_msgs::Detection2D| d.bbox.size_x.min(d.bbox.size_y) >= 8.0;
    let bag = Bag::open(&out).expect("output");
    let (mut clouds, mut boxes) = (0, 0);
    for m in bag.payloads(None) {
        let (raw, p) = m.expect("message");
        let topic = bag.topics[raw.topic].name.clone();
        match p {
            Payload::PointCloud2(c) => {
                let d = &arrays[&(c.header.stamp.sec, c.header.stamp.nanosec)];
                let n: usize = topic.rsplit('_').next().and_then(|s| s.parse().ok()).expect("n");
                let kept: Vec<u32> = (0..d.detections.len() as u32)
                    .filter(|&i| kept(&d.detections[i as usize]))
                    .collect();
                let ids = ids_from_point_cloud2(&c).expect("id field");
                assert_eq!(ids.len(), kept.len() * n, "{topic}");
                for (k, id) in kept.iter().enumerate() {
                    assert!(ids[k * n..(k + 1) * n].iter().all(|i| i == id), "{topic}");
                }
                assert_eq!(c.header.frame_id, "camera_optical_frame");
                clouds += 1;
            }
            Payload::Detection3DArray(a) => {
                assert_eq!(topic, "/densepcr/detections_3d");
                let d = &arrays[&(a.header.stamp.sec, a.header.stamp.nanosec)];
                let inputs: Vec<_> = d.detections.iter().filter(|x| kept(x)).collect();
                let got: Vec<&str> = a.detections.iter().map(|x| x.id.as_str()).collect();
                let want: Vec<&str> = inputs.iter().map(|x| x.id.as_str()).collect();
                assert_eq!(got, want);
                for (x, y) in a.detections.iter().zip(&inputs) {
                    assert_eq!(x.results, y.results);
                    assert!(x.bbox.size.x > 0.0 && x.bbox.size.y > 0.0 && x.bbox.size.z > 0.0);
                }
                boxes += 1;
            }
            _ => {}
        }
    }
    assert_eq!((clouds, boxes), (18, 6));
    let _ = std::fs::remove_dir_all(&dir);
}

/// The compressed topic of the same bag through the same path: the same objects and boxes.
#[test]
fn replay_of_compressed_images_with_detections() {
    let dir = scratch("detections-jpeg");
    let out = dir.join("out.mcap");
    let o = Command::new(densepcr_tests::densepcr_bin())
        .arg("replay")
        .arg(repo().join("bags/samples/sample-detections.mcap"))
        .args(["--topic", "/camera/image_raw/compressed", "--out"])
        .arg(&out)
        .args(["--ros-args", "-p", "input:=detections", "-p", "levels:=[1024]"])
        .output()
        .expect("run replay");
    assert!(o.status.success(), "replay failed: {}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("replayed 6 frames, 17 objects (0 skipped)"), "{stdout}");
    let bag = Bag::open(&out).expect("output");
    let boxes =
        bag.payloads(None).filter(|m| matches!(m, Ok((_, Payload::Detection3DArray(_))))).count();
    assert_eq!(boxes, 6);
    let _ = std::fs::remove_dir_all(&dir);
}
