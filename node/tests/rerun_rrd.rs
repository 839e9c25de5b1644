//! The Rerun sink's `.rrd`, read back by readers we did not write: the PyPI `rerun-sdk` (the
//! venv of tests/py/requirements-rerun.txt, a newer Rerun than the crate that wrote the file) and
//! the rerun crate's own decoder. Both must see the entities, the point counts per level and
//! frame, the exact points, and both timelines with the values the sink was given.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test
#![cfg(feature = "rerun")]

use densepcr_tests as common;

use std::collections::{BTreeMap, BTreeSet};
use std::io::BufReader;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use densepcr_msgs::builtin_interfaces::Time;
use densepcr_msgs::std_msgs::Header;
use densepcr_node::pipeline::{Level, Sink};
use densepcr_node::rerun_sink::{
    CAMERA_PATH, Coloring, FRAME, IMAGE_PATH, Intrinsics, RerunError, RerunOptions, RerunSink,
    RerunTarget, SENSOR_TIME, camera_cloud_path, cloud_path, inference_latency_path,
};
use serde_json::Value;

const LEVELS: [usize; 3] = [1024, 4096, 16384];
const FRAMES: u64 = 2;
const IMAGE_W: u32 = 32;
const IMAGE_H: u32 = 24;
const K: Intrinsics = Intrinsics { fx: 30.0, fy: 31.0, cx: 15.5, cy: 11.5 };

/// Dumps every row of the recording and the blueprint store as JSON: entity, timeline values, and
/// per component its length plus the values (small cells) or the first and last element.
const DUMP_PY: &str = r#"
import json, sys
import pyarrow as pa
import rerun as rr

def rows(reader, store):
    out = []
    for chunk in reader.stream(store=store):
        rb = chunk.to_record_batch()
        cols = {}
        for i, field in enumerate(rb.schema):
            kind = (field.metadata or {}).get(b"rerun:kind", b"").decode()
            if kind == "index":
                cols[field.name] = rb.column(i).cast(pa.int64()).to_pylist()
            elif kind == "data":
                cols[field.name] = rb.column(i)
        for r in range(rb.num_rows):
            row = {"entity": chunk.entity_path, "static": chunk.is_static, "time": {}, "data": {}}
            for name, col in cols.items():
                if isinstance(col, list):
                    row["time"][name] = col[r]
                    continue
                cell = col[r].values
                if cell is None:
                    continue
                n = len(cell)
                if pa.types.is_fixed_size_list(cell.type) or pa.types.is_struct(cell.type) or n > 64:
                    d = {"len": n}
                    if pa.types.is_fixed_size_list(cell.type) and n:
                        d["first"] = cell[0].as_py()
                        d["last"] = cell[n - 1].as_py()
                    row["data"][name] = d
                else:
                    row["data"][name] = {"len": n, "values": cell.to_pylist()}
            out.append(row)
    return out

reader = rr.chunk.RrdReader(sys.argv[1])
recordings, blueprints = reader.recordings(), reader.blueprints()
json.dump({
    "reader": rr.__version__,
    "recordings": [s.application_id for s in recordings],
    "blueprints": [s.application_id for s in blueprints],
    "recording": rows(reader, recordings[0]) if recordings else [],
    "blueprint": rows(reader, blueprints[0]) if blueprints else [],
}, sys.stdout)
"#;

fn header(frame: u64) -> Header {
    Header {
        stamp: Time {
            sec: 1_700_000_000 + frame as i32,
            nanosec: 250_000_000 + frame as u32 * 1000,
        },
        frame_id: "camera".into(),
    }
}

fn stamp_nanos(frame: u64) -> i64 {
    header(frame).stamp.as_nanos()
}

/// A sphere of `n` points on a golden spiral, a little larger each frame.
fn cloud(n: usize, frame: u64) -> Vec<[f32; 3]> {
    let r = 0.5 + 0.05 * frame as f32;
    (0..n)
        .map(|i| {
            let y = 1.0 - 2.0 * (i as f32 + 0.5) / n as f32;
            let ring = (1.0 - y * y).sqrt();
            let phi = i as f32 * 2.399_963;
            [r * ring * phi.cos(), r * y, r * ring * phi.sin()]
        })
        .collect()
}

fn image(frame: u64) -> Vec<u8> {
    (0..IMAGE_H)
        .flat_map(|y| {
            (0..IMAGE_W).flat_map(move |x| [(x * 8) as u8, (y * 10) as u8, (frame * 120) as u8])
        })
        .collect()
}

fn elapsed(level: usize) -> Duration {
    Duration::from_micros(12_345 * (level as u64 + 1))
}

fn drops(frame: u64) -> u64 {
    frame * 2
}

/// Writes `FRAMES` frames through the sink as the pipeline would: image, then the levels.
fn write_rrd(path: &Path, coloring: Coloring) {
    let options = RerunOptions {
        intrinsics: Some(K),
        coloring,
        recording_name: Some("rerun_rrd test".into()),
        ..RerunOptions::default()
    };
    let mut sink = RerunSink::new(&RerunTarget::Save(path.to_owned()), options).expect("open .rrd");
    for frame in 0..FRAMES {
        let h = header(frame);
        sink.image(&image(frame), IMAGE_W, IMAGE_H, &h, frame).expect("image");
        for (index, n) in LEVELS.into_iter().enumerate() {
            let points = cloud(n, frame);
            sink.level(&Level {
                elapsed: elapsed(index),
                ..Level::single(index, &points, &h, frame)
            })
            .expect("level");
        }
        sink.drops(drops(frame)).expect("drops");
    }
    sink.flush(Duration::from_secs(10)).expect("flush");
}

fn out_dir(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("rerun_rrd").join(name);
    std::fs::create_dir_all(&dir).expect("tmp dir");
    dir
}

fn dump(python: &Path, rrd: &Path) -> Value {
    let out =
        Command::new(python).arg("-c").arg(DUMP_PY).arg(rrd).output().expect("run the venv python");
    assert!(
        out.status.success(),
        "rerun-sdk reader failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("reader JSON")
}

/// Timed rows of an entity that carry `component`, by frame.
fn timed<'a>(d: &'a Value, entity: &str, component: &str) -> BTreeMap<i64, &'a Value> {
    let mut by_frame = BTreeMap::new();
    for row in d["recording"].as_array().expect("rows") {
        if row["entity"] == entity && row["static"] == false && row["data"].get(component).is_some()
        {
            let frame = row["time"][FRAME].as_i64().expect("frame is an integer");
            assert!(
                by_frame.insert(frame, row).is_none(),
                "two {component} rows for {entity} at frame {frame}"
            );
        }
    }
    by_frame
}

fn point(v: &Value) -> [f32; 3] {
    let a = v.as_array().expect("xyz");
    [0, 1, 2].map(|i| a[i].as_f64().expect("float") as f32)
}

fn scalar(row: &Value) -> f64 {
    row["data"]["Scalars:scalars"]["values"][0].as_f64().expect("scalar")
}

#[test]
fn pypi_reader_sees_entities_counts_points_and_timelines() {
    let Some(python) = common::venv_python("rerun") else { return };
    let rrd = out_dir("by_level").join("two_frames.rrd");
    write_rrd(&rrd, Coloring::ByLevel);
    let d = dump(&python, &rrd);
    assert_eq!(d["recordings"], serde_json::json!(["densepcr"]), "reader {}", d["reader"]);
    assert_eq!(d["blueprints"], serde_json::json!(["densepcr"]));

    let frames: Vec<i64> = (0..FRAMES as i64).collect();
    for (index, n) in LEVELS.into_iter().enumerate() {
        let rows = timed(&d, &cloud_path(n), "Points3D:positions");
        assert_eq!(rows.keys().copied().collect::<Vec<_>>(), frames, "{}", cloud_path(n));
        for (&frame, row) in &rows {
            assert_eq!(
                row["time"][SENSOR_TIME],
                stamp_nanos(frame as u64),
                "sensor_time of {} frame {frame}",
                cloud_path(n)
            );
            let positions = &row["data"]["Points3D:positions"];
            assert_eq!(positions["len"], n, "{} frame {frame}", cloud_path(n));
            let truth = cloud(n, frame as u64);
            assert_eq!(point(&positions["first"]), truth[0]);
            assert_eq!(point(&positions["last"]), truth[n - 1]);
            // One colour and one radius per level, denser levels smaller.
            assert_eq!(row["data"]["Points3D:colors"]["len"], 1);
            assert_eq!(row["data"]["Points3D:radii"]["len"], 1);
        }
        let latency = timed(&d, &inference_latency_path(n), "Scalars:scalars");
        assert_eq!(latency.keys().copied().collect::<Vec<_>>(), frames);
        for row in latency.values() {
            assert!((scalar(row) - elapsed(index).as_secs_f64() * 1e3).abs() < 1e-9, "{row}");
        }
        let since = timed(&d, &format!("/latency/since_stamp_ms/points_{n}"), "Scalars:scalars");
        assert_eq!(since.len(), FRAMES as usize, "end-to-end latency is logged per frame");
    }
    let radius = |n: usize| {
        timed(&d, &cloud_path(n), "Points3D:positions")[&0]["data"]["Points3D:radii"]["values"][0]
            .as_f64()
            .expect("radius")
    };
    assert!(
        radius(1024) > radius(4096) && radius(4096) > radius(16384),
        "radii shrink with density"
    );

    let images = timed(&d, IMAGE_PATH, "Image:buffer");
    assert_eq!(images.keys().copied().collect::<Vec<_>>(), frames);
    for (&frame, row) in &images {
        assert_eq!(row["time"][SENSOR_TIME], stamp_nanos(frame as u64));
        let bytes: Vec<u8> = row["data"]["Image:buffer"]["values"][0]
            .as_array()
            .expect("buffer")
            .iter()
            .map(|b| b.as_u64().expect("byte") as u8)
            .collect();
        assert_eq!(bytes, image(frame as u64), "image bytes of frame {frame}");
    }
    // The pinhole, column-major with the principal point in the last column.
    let pinhole = d["recording"]
        .as_array()
        .expect("rows")
        .iter()
        .find(|r| r["entity"] == IMAGE_PATH && r["data"].get("Pinhole:image_from_camera").is_some())
        .expect("a pinhole at the image");
    assert_eq!(
        pinhole["data"]["Pinhole:image_from_camera"]["first"],
        serde_json::json!([30.0, 0.0, 0.0, 0.0, 31.0, 0.0, 15.5, 11.5, 1.0])
    );
    assert_eq!(pinhole["data"]["Pinhole:resolution"]["first"], serde_json::json!([32.0, 24.0]));

    let drop_rows = timed(&d, "/drops", "Scalars:scalars");
    assert_eq!(
        drop_rows.iter().map(|(&f, r)| (f, scalar(r) as u64)).collect::<Vec<_>>(),
        vec![(0, drops(0)), (1, drops(1))]
    );

    // The blueprint: image view, one 3-D view per level, the latency plots.
    let mut views = BTreeSet::new();
    let mut queries = BTreeSet::new();
    let mut views_3d = 0;
    for row in d["blueprint"].as_array().expect("blueprint rows") {
        if let Some(class) = row["data"].get("ViewBlueprint:class_identifier") {
            let origin = &row["data"]["ViewBlueprint:space_origin"]["values"][0];
            let class = class["values"][0].as_str().expect("class");
            views_3d += usize::from(class == "3D");
            views.insert(format!("{class} {}", origin.as_str().expect("origin")));
        }
        if let Some(q) = row["data"].get("ViewContents:query") {
            queries.insert(q["values"][0].as_str().expect("query").to_owned());
        }
    }
    let want: BTreeSet<String> = [
        "2D /camera/image",
        "3D /world",
        "TimeSeries /latency/inference_ms",
        "TimeSeries /latency/since_stamp_ms",
        "TimeSeries /drops",
    ]
    .map(String::from)
    .into();
    assert_eq!(views, want);
    assert_eq!(views_3d, 3, "one 3-D view per level");
    // …each with its own eye, framing the object (the viewer's automatic one sits inside flat clouds).
    let eyes = d["blueprint"]
        .as_array()
        .expect("rows")
        .iter()
        .filter(|r| r["data"].get("EyeControls3D:position").is_some())
        .count();
    assert_eq!(eyes, 3, "an EyeControls3D per 3-D view");
    for n in [1024, 4096, 16384] {
        assert!(queries.contains(&format!("/world/cloud_{n}")), "{queries:?}");
    }
}

/// The detections mode: the boxes on the image, each object's cloud under its level, and the
/// objects of an earlier frame cleared when the next frame has others.
#[test]
fn detections_log_boxes_on_the_image_and_a_cloud_per_object() {
    use densepcr_msgs::vision_msgs::{BoundingBox2D, Detection2D, Point2D, Pose2D};
    use densepcr_node::pipeline::Objects;
    let Some(python) = common::venv_python("rerun") else { return };
    let rrd = out_dir("detections").join("objects.rrd");
    let options = RerunOptions { levels: vec![1024], ..RerunOptions::default() };
    let mut sink = RerunSink::new(&RerunTarget::Save(rrd.clone()), options).expect("open .rrd");
    let det = |cx: f64, id: &str| Detection2D {
        bbox: BoundingBox2D {
            center: Pose2D { position: Point2D { x: cx, y: 10.0 }, theta: 0.0 },
            size_x: 8.0,
            size_y: 6.0,
        },
        id: id.into(),
        ..Detection2D::default()
    };
    for (frame, ids) in [(0u64, vec![0u32, 2]), (1, vec![1])] {
        let h = header(frame);
        sink.image(&image(frame), IMAGE_W, IMAGE_H, &h, frame).expect("image");
        let objects = Objects {
            ids: ids.clone(),
            detections: ids.iter().map(|&i| det(5.0 + 10.0 * i as f64, &format!("t{i}"))).collect(),
        };
        sink.detections(&objects, &h, frame).expect("boxes");
        let points: Vec<[f32; 3]> = (0..ids.len() * 1024).map(|i| [i as f32, 0.0, 1.0]).collect();
        let level =
            Level { size: 1024, objects: Some(&objects), ..Level::single(0, &points, &h, frame) };
        sink.level(&level).expect("level");
    }
    sink.flush(Duration::from_secs(10)).expect("flush");
    let d = dump(&python, &rrd);
    let boxes = timed(&d, &format!("{IMAGE_PATH}/detections"), "Boxes2D:half_sizes");
    assert_eq!(boxes.keys().copied().collect::<Vec<_>>(), [0, 1]);
    assert_eq!(boxes[&0]["data"]["Boxes2D:half_sizes"]["len"], 2);
    let labels = &timed(&d, &format!("{IMAGE_PATH}/detections"), "Boxes2D:labels")[&1];
    assert_eq!(labels["data"]["Boxes2D:labels"]["values"], serde_json::json!(["t1"]));
    for (entity, frames) in [("object_0", vec![0]), ("object_2", vec![0]), ("object_1", vec![1])] {
        let rows = timed(&d, &format!("{}/{entity}", cloud_path(1024)), "Points3D:positions");
        assert_eq!(rows.keys().copied().collect::<Vec<_>>(), frames, "{entity}");
        for row in rows.values() {
            assert_eq!(row["data"]["Points3D:positions"]["len"], 1024, "{entity}");
        }
    }
    // Each frame clears the level's subtree before logging its objects.
    let clears = timed(&d, &cloud_path(1024), "Clear:is_recursive");
    assert_eq!(clears.keys().copied().collect::<Vec<_>>(), [0, 1]);
}

/// `cloud_frame:=camera`: placed clouds go under `/camera` (optical axes, RDF) beside the
/// image's `Pinhole`, which carries the camera the frame was placed with (not the nominal one),
/// and the 3-D views look at `/camera`.
#[test]
fn placed_clouds_sit_in_the_camera_space_under_the_real_pinhole() {
    let Some(python) = common::venv_python("rerun") else { return };
    let rrd = out_dir("camera-frame").join("placed.rrd");
    let options =
        RerunOptions { levels: vec![1024], camera_frame: true, ..RerunOptions::default() };
    let mut sink = RerunSink::new(&RerunTarget::Save(rrd.clone()), options).expect("open .rrd");
    let h = header(0);
    sink.set_camera(K, IMAGE_W, IMAGE_H);
    sink.image(&image(0), IMAGE_W, IMAGE_H, &h, 0).expect("image");
    let points: Vec<[f32; 3]> = (0..1024).map(|i| [0.001 * i as f32, -0.2, 2.5]).collect();
    let level = Level { placed: true, ..Level::single(0, &points, &h, 0) };
    sink.level(&level).expect("level");
    sink.flush(Duration::from_secs(10)).expect("flush");
    let d = dump(&python, &rrd);
    let rows = timed(&d, &camera_cloud_path(1024), "Points3D:positions");
    assert_eq!(rows.len(), 1, "one placed cloud under /camera");
    assert_eq!(rows[&0]["data"]["Points3D:positions"]["len"], 1024);
    assert_eq!(point(&rows[&0]["data"]["Points3D:positions"]["first"]), [0.0, -0.2, 2.5]);
    assert!(timed(&d, &cloud_path(1024), "Points3D:positions").is_empty(), "nothing in /world");
    let recording = d["recording"].as_array().expect("rows");
    let coords = recording
        .iter()
        .find(|r| r["entity"] == CAMERA_PATH && r["data"].get("ViewCoordinates:xyz").is_some())
        .expect("/camera view coordinates");
    assert_eq!(coords["static"], true);
    let pinhole = recording
        .iter()
        .find(|r| r["entity"] == IMAGE_PATH && r["data"].get("Pinhole:image_from_camera").is_some())
        .expect("pinhole");
    // Column-major 3×3: fx, 0, 0, 0, fy, 0, cx, cy, 1.
    assert_eq!(
        pinhole["data"]["Pinhole:image_from_camera"]["first"],
        serde_json::json!([K.fx, 0.0, 0.0, 0.0, K.fy, 0.0, K.cx, K.cy, 1.0])
    );
    let views: BTreeSet<String> = d["blueprint"]
        .as_array()
        .expect("blueprint")
        .iter()
        .filter_map(|r| {
            let class = r["data"].get("ViewBlueprint:class_identifier")?["values"][0].as_str()?;
            let origin = r["data"]["ViewBlueprint:space_origin"]["values"][0].as_str()?;
            Some(format!("{class} {origin}"))
        })
        .collect();
    assert!(views.contains("3D /camera"), "a 3-D view out of the camera: {views:?}");
    assert!(views.contains("2D /camera/image"), "{views:?}");
}

#[test]
fn height_colouring_gives_every_point_a_colour() {
    let Some(python) = common::venv_python("rerun") else { return };
    let rrd = out_dir("by_height").join("two_frames.rrd");
    write_rrd(&rrd, Coloring::ByHeight);
    let d = dump(&python, &rrd);
    for n in LEVELS {
        for (frame, row) in timed(&d, &cloud_path(n), "Points3D:positions") {
            assert_eq!(row["data"]["Points3D:colors"]["len"], n, "{} frame {frame}", cloud_path(n));
        }
    }
}

/// The second reader: the decoder of the rerun crate itself (`re_log_encoding`, compiled in with
/// the `sdk` feature), down to the typed `Position3D` components.
#[test]
fn crate_decoder_reads_the_same_file() {
    use rerun::external::re_log_encoding::DecoderApp;
    use rerun::external::re_log_types::{LogMsg, StoreKind};
    use rerun::log::Chunk;

    let rrd = out_dir("crate_reader").join("two_frames.rrd");
    write_rrd(&rrd, Coloring::ByLevel);
    let file = std::fs::File::open(&rrd).expect("open");
    let positions = rerun::Points3D::descriptor_positions().component;
    let mut kinds = BTreeSet::new();
    // entity → [(frame, sensor_time, point count, first point)]
    #[allow(clippy::type_complexity)]
    // entity → (frame, stamp, points, first point), read once below
    let mut seen: BTreeMap<String, Vec<(i64, i64, usize, [f32; 3])>> = BTreeMap::new();
    for msg in DecoderApp::decode_eager(BufReader::new(file)).expect("an .rrd") {
        let msg = msg.expect("decodes");
        kinds.insert(format!("{:?}", msg.store_id().kind()));
        let LogMsg::ArrowMsg(store, arrow) = msg else { continue };
        if store.kind() != StoreKind::Recording {
            continue;
        }
        let chunk = Chunk::from_arrow_msg(&arrow).expect("chunk");
        let entity = chunk.entity_path().to_string();
        if !entity.starts_with("/world/cloud_") {
            continue;
        }
        let indices = |t: &'static str| {
            chunk
                .iter_component_indices(t.into(), positions)
                .map(|(t, _)| t.as_i64())
                .collect::<Vec<_>>()
        };
        let (frames, stamps) = (indices(FRAME), indices(SENSOR_TIME));
        let clouds = chunk.iter_component::<rerun::components::Position3D>(positions);
        for ((frame, stamp), pts) in frames.into_iter().zip(stamps).zip(clouds) {
            let first = pts.first().map(|p| [p.x(), p.y(), p.z()]).unwrap_or_default();
            seen.entry(entity.clone()).or_default().push((frame, stamp, pts.len(), first));
        }
    }
    assert!(kinds.contains("Recording") && kinds.contains("Blueprint"), "{kinds:?}");
    for n in LEVELS {
        let mut rows = seen.remove(&cloud_path(n)).unwrap_or_default();
        rows.sort_by_key(|r| r.0);
        let want: Vec<_> =
            (0..FRAMES).map(|f| (f as i64, stamp_nanos(f), n, cloud(n, f)[0])).collect();
        assert_eq!(rows, want, "{}", cloud_path(n));
    }
    assert!(seen.is_empty(), "unexpected clouds {:?}", seen.keys());
}

#[test]
fn spawning_a_missing_viewer_says_how_to_get_one() {
    // A port of our own so a viewer that happens to run on 9876 is not picked up instead.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("free port")
        .port();
    let options = |exe: &str| RerunOptions {
        viewer_executable: Some(exe.into()),
        viewer_port: Some(port),
        ..RerunOptions::default()
    };
    let Err(e) = RerunSink::new(&RerunTarget::Spawn, options("densepcr-no-such-rerun-viewer"))
    else {
        panic!("spawned a viewer that does not exist")
    };
    assert!(matches!(e, RerunError::ViewerNotInstalled { .. }), "{e:?}");
    let msg = e.to_string();
    assert!(msg.contains("pip install rerun-sdk==0.36.3") && msg.contains("save=PATH"), "{msg}");

    let Err(e) = RerunSink::new(&RerunTarget::Spawn, options("/nonexistent/rerun")) else {
        panic!("spawned /nonexistent/rerun")
    };
    assert!(matches!(e, RerunError::ViewerMissing { .. }), "{e:?}");
    assert!(e.to_string().contains("save=PATH"), "{e}");
}

/// What the sink costs the pipeline thread per frame at full size (640×480 image, three levels),
/// into an .rrd. A measurement, not a check: `--run-ignored only` and read the output.
#[test]
#[ignore]
fn cost_per_frame() {
    let rrd = out_dir("cost").join("cost.rrd");
    let mut sink = RerunSink::new(&RerunTarget::Save(rrd), RerunOptions::default()).expect("open");
    let rgb = vec![128u8; 640 * 480 * 3];
    let clouds: Vec<Vec<[f32; 3]>> = LEVELS.iter().map(|&n| cloud(n, 0)).collect();
    let frames = 100u64;
    let (mut t_image, mut t_levels, mut t_finest) =
        (Duration::ZERO, Duration::ZERO, Duration::ZERO);
    for frame in 0..frames {
        let h = header(frame);
        let t = Instant::now();
        sink.image(&rgb, 640, 480, &h, frame).expect("image");
        t_image += t.elapsed();
        for (index, points) in clouds.iter().enumerate() {
            let t = Instant::now();
            sink.level(&Level {
                elapsed: elapsed(index),
                ..Level::single(index, points, &h, frame)
            })
            .expect("level");
            t_levels += t.elapsed();
            if index == 2 {
                t_finest += t.elapsed();
            }
        }
    }
    let t = Instant::now();
    sink.flush(Duration::from_secs(60)).expect("flush");
    let per = |d: Duration| d.as_secs_f64() * 1e3 / frames as f64;
    eprintln!(
        "rerun sink per frame: image {:.3} ms, three levels {:.3} ms (16384-point level {:.3} ms); final flush {:.1} ms",
        per(t_image),
        per(t_levels),
        per(t_finest),
        t.elapsed().as_secs_f64() * 1e3
    );
}
