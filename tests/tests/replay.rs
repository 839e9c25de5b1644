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
