//! `cloud_frame:=camera` end to end: `densepcr data scene-bag` renders scenes of objects on a
//! floor with a known camera (true `CameraInfo`, aligned 16UC1 depth, detections, and the
//! objects' true surface points in the optical frame); `densepcr replay` with the node's
//! parameters places each detection's cloud; the test projects every placed cloud back through
//! K and compares it with its box, and its centre with the truth's. Needs Debian's
//! `sweethome3d-furniture` (`.ci/run` installs it).
#![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use densepcr_bags::{Bag, Payload};
use densepcr_msgs::cloud::{ids_from_point_cloud2, points_from_point_cloud2};
use densepcr_msgs::sensor_msgs::CameraInfo;
use densepcr_msgs::vision_msgs::Detection2DArray;

fn scratch(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("densepcr-camframe-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("scratch");
    d
}

fn densepcr(args: &[&str]) -> String {
    let o = Command::new(densepcr_tests::densepcr_bin()).args(args).output().expect("run");
    let (out, err) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "densepcr {args:?}: {out}\n{err}");
    format!("{out}{err}")
}

/// stamp → (frame id, id → points) of one PointCloud2 topic with an `id` field.
type Clouds = BTreeMap<i64, (String, BTreeMap<u32, Vec<[f64; 3]>>)>;

fn clouds(path: &Path, topic: &str) -> Clouds {
    let bag = Bag::open(path).expect("bag");
    let t = bag.topic(topic).unwrap_or_else(|| panic!("{topic} in {}", path.display()));
    let mut out = Clouds::new();
    for m in bag.payloads(Some(&[t])) {
        let (_, p) = m.expect("message");
        let Payload::PointCloud2(c) = p else { continue };
        let (pts, ids) =
            (points_from_point_cloud2(&c).expect("xyz"), ids_from_point_cloud2(&c).expect("ids"));
        let mut by_id: BTreeMap<u32, Vec<[f64; 3]>> = BTreeMap::new();
        for (p, id) in pts.iter().zip(ids) {
            by_id.entry(id).or_default().push(p.map(f64::from));
        }
        out.insert(c.header.stamp.as_nanos(), (c.header.frame_id.clone(), by_id));
    }
    out
}

fn inputs(path: &Path) -> (CameraInfo, BTreeMap<i64, Detection2DArray>) {
    let bag = Bag::open(path).expect("bag");
    let mut info = None;
    let mut dets = BTreeMap::new();
    for m in bag.payloads(None) {
        match m.expect("message").1 {
            Payload::CameraInfo(c) => info = Some(c),
            Payload::Detection2DArray(d) => {
                dets.insert(d.header.stamp.as_nanos(), d);
            }
            _ => {}
        }
    }
    (info.expect("camera_info"), dets)
}

fn centroid(p: &[[f64; 3]]) -> [f64; 3] {
    let n = p.len() as f64;
    [0, 1, 2].map(|i| p.iter().map(|q| q[i]).sum::<f64>() / n)
}

fn projected_box(k: &[f64; 9], p: &[[f64; 3]]) -> [f64; 4] {
    let mut b = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
    for q in p {
        assert!(q[2] > 0.0, "a placed point behind the camera: {q:?}");
        let (u, v) = (k[0] * q[0] / q[2] + k[2], k[4] * q[1] / q[2] + k[5]);
        b = [b[0].min(u), b[1].min(v), b[2].max(u), b[3].max(v)];
    }
    b
}

fn iou(a: [f64; 4], b: [f64; 4]) -> f64 {
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let area = |q: [f64; 4]| (q[2] - q[0]) * (q[3] - q[1]);
    w * h / (area(a) + area(b) - w * h)
}

/// Per placed object: (IoU of its projection with its box, centroid error / distance).
fn score(scene: &Path, out: &Path) -> Vec<(f64, f64)> {
    let (info, dets) = inputs(scene);
    let truth = clouds(scene, "/ground_truth/points");
    let placed = clouds(out, "/densepcr/points_16384");
    assert_eq!(placed.len(), truth.len(), "one placed cloud per frame");
    let mut scores = Vec::new();
    for (stamp, (frame_id, objects)) in &placed {
        assert_eq!(frame_id, "camera_optical_frame", "clouds in the image's frame");
        let (_, gt) = &truth[stamp];
        assert_eq!(objects.len(), gt.len(), "every object placed");
        for (id, pts) in objects {
            let d = &dets[stamp].detections[*id as usize];
            let c = &d.bbox.center.position;
            let b = [
                c.x - d.bbox.size_x / 2.0,
                c.y - d.bbox.size_y / 2.0,
                c.x + d.bbox.size_x / 2.0,
                c.y + d.bbox.size_y / 2.0,
            ];
            let (got, want) = (centroid(pts), centroid(&gt[id]));
            let dist = want.iter().map(|x| x * x).sum::<f64>().sqrt();
            let err = (0..3).map(|i| (got[i] - want[i]).powi(2)).sum::<f64>().sqrt();
            scores.push((iou(projected_box(&info.k, pts), b), err / dist));
        }
    }
    scores
}

#[test]
fn placed_clouds_fit_their_boxes_and_depth_puts_them_where_the_objects_are() {
    let dir = scratch("e2e");
    let scene = dir.join("scene.mcap");
    densepcr(&["data", "scene-bag", "-o", scene.to_str().unwrap()]);
    let overlay = dir.join("overlay");
    let replay = |out: &Path, extra: &[&str]| {
        let mut args = vec!["replay", scene.to_str().unwrap(), "--out", out.to_str().unwrap()];
        if extra.first() == Some(&"-r") {
            args.extend(["--overlay", overlay.to_str().unwrap()]);
        }
        args.extend(["--ros-args", "-p", "input:=detections", "-p", "cloud_frame:=camera"]);
        args.extend(extra);
        densepcr(&args)
    };
    // With the aligned depth: every projection fits its box. The centres: the median within
    // 5 % of its distance and none beyond 15 %. With the shipped object-centred model the
    // turn of each object is unknown, and the three largest objects are 7–11 % off
    // (docs/node.md); with the true shapes every one is within 5 % (`placement::tests`).
    let with_depth = dir.join("depth.mcap");
    let log = replay(&with_depth, &["-r", "depth:=/camera/depth/image_raw"]);
    assert!(log.contains("objects placed by 12 depth"), "{log}");
    let s = score(&scene, &with_depth);
    assert_eq!(s.len(), 12);
    let mut errors: Vec<f64> = s.iter().map(|x| x.1).collect();
    errors.sort_by(f64::total_cmp);
    let pct: Vec<String> = errors.iter().map(|e| format!("{:.1}", e * 100.0)).collect();
    eprintln!("centroid errors, % of the distance: {}", pct.join(" "));
    let mut ious: Vec<f64> = s.iter().map(|x| x.0).collect();
    ious.sort_by(f64::total_cmp);
    eprintln!(
        "projection IoUs: {}",
        ious.iter().map(|i| format!("{i:.2}")).collect::<Vec<_>>().join(" ")
    );
    for (k, (iou, _)) in s.iter().enumerate() {
        assert!(*iou >= 0.7, "object {k}: IoU {iou:.3} ({s:?})");
    }
    assert!((errors[5] + errors[6]) / 2.0 <= 0.05, "median centroid error: {pct:?} %");
    assert!(errors[11] <= 0.15, "largest centroid error: {pct:?} %");
    // The overlay pictures: one per frame, the input image with the points and boxes drawn on.
    let bag = Bag::open(&scene).expect("scene");
    let raw = bag.topic("/camera/image_raw").expect("image topic");
    for (f, m) in bag.payloads(Some(&[raw])).enumerate() {
        let Payload::Image(input) = m.expect("image").1 else { panic!("not an image") };
        let img = image::open(overlay.join(format!("frame_{f:06}.png"))).expect("png").to_rgb8();
        assert_eq!(img.dimensions(), (input.width, input.height));
        let drawn =
            img.as_raw().chunks(3).zip(input.data.chunks(3)).filter(|(a, b)| a != b).count();
        assert!(drawn > 1000, "frame {f}: {drawn} pixels drawn on");
    }
    // Without depth: the size prior (one size for every class, the default 0.5 m) still fits
    // the boxes; the distances follow the prior, not the truth.
    let prior = dir.join("prior.mcap");
    let log = replay(&prior, &[]);
    assert!(log.contains("objects placed by 12 size_prior"), "{log}");
    for (k, (iou, _)) in score(&scene, &prior).iter().enumerate() {
        assert!(*iou >= 0.7, "object {k}: IoU {iou:.3} with the size prior");
    }
    // Neither depth nor a prior: defined as the object frame (the clouds keep the node's
    // frame_id, here the image's), counted as not placed.
    let none = dir.join("none.mcap");
    let log = replay(&none, &["-p", "object_size:=0.0"]);
    assert!(log.contains("frames left in the object frame: 4 no_distance"), "{log}");
    let _ = std::fs::remove_dir_all(&dir);
}
