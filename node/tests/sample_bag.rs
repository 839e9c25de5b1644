//! `densepcr data sample-bag --objects N`: N objects side by side per frame and their tight
//! boxes on `/detections` (vision_msgs/msg/Detection2DArray), checked against the raw pixels.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use densepcr_bags::{Bag, Kind};
use densepcr_msgs::cdr;
use densepcr_msgs::sensor_msgs::Image;
use densepcr_msgs::vision_msgs::Detection2DArray;

fn densepcr(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_densepcr")).args(args).output().expect("run densepcr")
}

fn temp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("densepcr-sample-bag-{}-{name}.mcap", std::process::id()))
}

/// Runs `data sample-bag` with `args` into `out`, asserting success; returns stdout.
fn sample_bag(out: &Path, args: &[&str]) -> String {
    let mut all = vec!["data", "sample-bag", "-o", out.to_str().expect("utf8")];
    all.extend_from_slice(args);
    let o = densepcr(&all);
    let (stdout, stderr) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{all:?} failed:\n{stdout}\n{stderr}");
    stdout.into_owned()
}

/// Every message of `topic`, decoded, with its log time.
fn read<M: serde::de::DeserializeOwned>(bag: &Bag, topic: &str, kind: Kind) -> Vec<(u64, M)> {
    let i = bag.topics.iter().position(|t| t.name == topic).unwrap_or_else(|| {
        panic!("no {topic}: {:?}", bag.topics.iter().map(|t| &t.name).collect::<Vec<_>>())
    });
    assert_eq!(bag.topics[i].kind, Some(kind), "{topic}");
    bag.messages(Some(&[i]))
        .map(|m| m.expect("message"))
        .map(|m| (m.log_time, cdr::decode(&m.data).expect("decode")))
        .collect()
}

/// A box as inclusive pixel bounds `(x0, y0, x1, y1)` from its centre and size, which must be
/// whole pixels.
fn pixel_box(d: &densepcr_msgs::vision_msgs::Detection2D) -> (u32, u32, u32, u32) {
    let b = &d.bbox;
    let (x0, y0) = (b.center.position.x - b.size_x / 2.0, b.center.position.y - b.size_y / 2.0);
    for v in [x0, y0, b.size_x, b.size_y] {
        assert!(v >= 0.0 && v.fract() == 0.0, "box not on whole pixels: {b:?}");
    }
    assert!(b.size_x >= 1.0 && b.size_y >= 1.0, "empty box {b:?}");
    assert_eq!(b.center.theta, 0.0);
    let (x0, y0) = (x0 as u32, y0 as u32);
    (x0, y0, x0 + b.size_x as u32 - 1, y0 + b.size_y as u32 - 1)
}

/// The checks of the issue on a bag of `frames` frames of `objects` objects each.
fn check_detections(path: &Path, frames: usize, objects: usize) {
    let bag = Bag::open(path).expect("bag");
    let images: Vec<(u64, Image)> = read(&bag, "/camera/image_raw", Kind::Image);
    let dets: Vec<(u64, Detection2DArray)> = read(&bag, "/detections", Kind::Detection2DArray);
    assert_eq!(images.len(), frames);
    assert_eq!(dets.len(), frames);
    let qos = &bag.topics.iter().find(|t| t.name == "/detections").expect("topic").qos_yaml;
    assert_eq!(
        densepcr_bags::qos::parse(qos).expect("qos"),
        vec![densepcr_bags::qos::Qos::reliable(10)],
        "/detections is not reliable, keep-last 10: {qos}"
    );
    let e = densepcr_bags::distro::errors(&bag);
    assert!(e.is_empty(), "sample-bag output on Humble or Jazzy: {e:#?}");
    for ((t_img, img), (t_det, arr)) in images.iter().zip(&dets) {
        assert_eq!(t_img, t_det, "log times differ");
        assert_eq!(img.header, arr.header, "stamps differ");
        assert_eq!(img.encoding, "rgb8");
        assert_eq!(arr.detections.len(), objects);
        let (w, h) = (img.width, img.height);
        let px = |x: u32, y: u32| {
            let i = (y * img.step + x * 3) as usize;
            [img.data[i], img.data[i + 1], img.data[i + 2]]
        };
        let white = |x: u32, y: u32| px(x, y) == [255, 255, 255];
        let mut boxes = Vec::new();
        for (k, d) in arr.detections.iter().enumerate() {
            assert_eq!(d.header, img.header);
            assert_eq!(d.id, k.to_string());
            assert_eq!(d.results.len(), 1);
            let hyp = &d.results[0].hypothesis;
            assert!(!hyp.class_id.is_empty(), "no class_id");
            assert_eq!(hyp.score, 1.0);
            let b @ (x0, y0, x1, y1) = pixel_box(d);
            assert!(x1 < w && y1 < h, "box {b:?} outside the {w}×{h} image");
            // Tight: each border row and column holds a non-white pixel.
            assert!((x0..=x1).any(|x| !white(x, y0)), "top row of {b:?} all white");
            assert!((x0..=x1).any(|x| !white(x, y1)), "bottom row of {b:?} all white");
            assert!((y0..=y1).any(|y| !white(x0, y)), "left column of {b:?} all white");
            assert!((y0..=y1).any(|y| !white(x1, y)), "right column of {b:?} all white");
            boxes.push(b);
        }
        for (i, a) in boxes.iter().enumerate() {
            for b in &boxes[i + 1..] {
                let apart = a.2 < b.0 || b.2 < a.0 || a.3 < b.1 || b.3 < a.1;
                assert!(apart, "boxes {a:?} and {b:?} overlap");
            }
        }
        for y in 0..h {
            for x in 0..w {
                let inside =
                    boxes.iter().any(|b| (b.0..=b.2).contains(&x) && (b.1..=b.3).contains(&y));
                assert!(
                    inside || white(x, y),
                    "pixel ({x}, {y}) outside every box is {:?}",
                    px(x, y)
                );
            }
        }
    }
}

#[test]
fn sample_bag_objects_side_by_side_with_their_boxes() {
    let args = ["--source", "procedural", "--objects", "3", "--frames", "2"];
    // The same options, output path included (the bag's metadata names its file), twice.
    let out = temp("objects");
    let printed = sample_bag(&out, &args);
    check_detections(&out, 2, 3);
    assert!(printed.contains("frame 1 at") && printed.contains("  2: "), "{printed}");
    assert!(printed.contains(" box x "), "{printed}");
    let first = std::fs::read(&out).expect("bag");
    assert_eq!(sample_bag(&out, &args), printed);
    let same = std::fs::read(&out).expect("bag") == first;
    std::fs::remove_file(&out).ok();
    assert!(same, "two runs with the same options gave different bags");
}

/// `--detections` with one object per frame adds `/detections` and leaves the other topics'
/// messages as they are without it.
#[test]
fn sample_bag_detections_flag_keeps_the_one_object_frames() {
    let (plain, with) = (temp("plain"), temp("with"));
    sample_bag(&plain, &["--source", "procedural", "--frames", "2"]);
    sample_bag(&with, &["--source", "procedural", "--frames", "2", "--detections"]);
    let (p, d) = (Bag::open(&plain).expect("bag"), Bag::open(&with).expect("bag"));
    assert!(p.topics.iter().all(|t| t.name != "/detections"), "/detections without the flag");
    assert_eq!(p.topics.len() + 1, d.topics.len());
    for topic in ["/camera/image_raw", "/camera/image_raw/compressed", "/camera/camera_info"] {
        let msgs = |bag: &Bag| {
            let i = bag.topics.iter().position(|t| t.name == topic).expect("topic");
            bag.messages(Some(&[i]))
                .map(|m| m.expect("message"))
                .map(|m| m.data)
                .collect::<Vec<_>>()
        };
        assert_eq!(msgs(&p), msgs(&d), "{topic} differs with --detections");
    }
    check_detections(&with, 2, 1);
    std::fs::remove_file(&plain).ok();
    std::fs::remove_file(&with).ok();
}

/// The same checks on Sweet Home 3D models, where Debian's `sweethome3d-furniture` is installed.
#[test]
fn sample_bag_objects_from_sweet_home_3d() {
    let dir = Path::new("/usr/share/sweethome3d/furniture");
    let has_libraries = std::fs::read_dir(dir).is_ok_and(|rd| {
        rd.filter_map(Result::ok).any(|e| e.path().extension().is_some_and(|x| x == "sh3f"))
    });
    if !has_libraries {
        eprintln!("SKIPPED: no Sweet Home 3D libraries in {}", dir.display());
        return;
    }
    let out = temp("sh3d");
    sample_bag(&out, &["--objects", "3", "--frames", "2", "--width", "480", "--height", "200"]);
    check_detections(&out, 2, 3);
    std::fs::remove_file(&out).ok();
}

#[test]
fn sample_bag_objects_that_do_not_fit_are_refused() {
    let out = temp("narrow");
    let o = densepcr(&[
        "data",
        "sample-bag",
        "-o",
        out.to_str().expect("utf8"),
        "--source",
        "procedural",
        "--objects",
        "8",
        "--width",
        "200",
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("too narrow for 8 objects"), "{err}");
    assert!(!out.exists() || std::fs::remove_file(&out).is_ok());
}
