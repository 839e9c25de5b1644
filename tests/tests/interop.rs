//! The node against two independent ROS 2 / DDS implementations, each a Python process from the
//! interop venv (`scripts/py-venvs`, `tests/py/requirements-interop.txt`):
//!
//! * `tests/py/interop_cyclone.py`: Cyclone DDS (PyPI `cyclonedds`, its own C library) publishes
//!   `sensor_msgs/Image`, takes the three `PointCloud2` levels and reads the builtin topics for
//!   the DDS type names the node's endpoints announce. Cyclone matches by structure, ROS 2 by
//!   name, so the names are checked exactly.
//! * `tests/py/interop_rclpy.py`: rclpy over Fast DDS (PyPI `ros-jazzy-rclpy`,
//!   `rmw_fastrtps_cpp`) sees what `ros2 node list`, `ros2 node info`, `ros2 param list/get/set`
//!   and `ros2 topic echo` would, and drives the node with images.
//!
//! All DDS traffic stays on 127.0.0.1: the node with `localhost_only`, Cyclone with
//! `tests/py/cyclonedds-lo.xml` (interface `lo`, no multicast, unicast SPDP to 127.0.0.1), Fast
//! DDS with the loopback XML profile `interop_rclpy.py` writes (UDPv4 whitelisted to 127.0.0.1,
//! unicast locators and initial peers on 127.0.0.1, no multicast). Not `ROS_LOCALHOST_ONLY=1` /
//! `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`: with those, Jazzy's rmw_fastrtps still announces
//! unicast locators on every interface and the node sends to them. Each test has its own
//! domain id.
//!
//! Each peer prints one JSON object per line. It has its own deadline and reports what it was
//! waiting for; the test kills it past a hard limit and shows its stderr. Without the venv the
//! tests skip loudly, or fail under `CI`.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test helpers: a panic is a failed test

use densepcr_tests as common;

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use densepcr_node::dds::DdsOptions;
use densepcr_node::params::{NAMES, NodeParams};
use densepcr_node::ros_node::{NodeConfig, RunningNode};
use serde_json::{Value, json};

const LEVELS: [usize; 3] = [1024, 4096, 16384];
/// The peer's own deadline; the test's hard limit adds [`GRACE`].
const PEER_TIMEOUT: Duration = Duration::from_secs(90);
const GRACE: Duration = Duration::from_secs(30);

/// A domain of its own per test (lock files shared with every DDS test), below the ephemeral
/// port range the Python peers' stacks cannot share.
fn domain() -> u16 {
    common::dds_domain_in(2..100)
}

fn py_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/py")
}

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("interop")
        .join(format!("{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

fn start_node(domain_id: u16, checkpoint: &Path) -> RunningNode {
    let params = NodeParams {
        checkpoint: checkpoint.display().to_string(),
        iceoryx2: false,
        ..NodeParams::default()
    };
    let dds = DdsOptions::default().domain_id(domain_id).localhost_only(true);
    let node = RunningNode::start(NodeConfig::new(dds, params)).expect("node starts");
    assert_eq!(node.input_topic, "/image");
    assert_eq!(node.cloud_topics, LEVELS.map(|n| format!("/densepcr/points_{n}")));
    node
}

/// Environment variables of the host that would change how a peer joins DDS.
const INHERITED_DDS_VARS: [&str; 9] = [
    "CYCLONEDDS_URI",
    "RMW_IMPLEMENTATION",
    "ROS_DOMAIN_ID",
    "ROS_LOCALHOST_ONLY",
    "ROS_AUTOMATIC_DISCOVERY_RANGE",
    "ROS_STATIC_PEERS",
    "FASTRTPS_DEFAULT_PROFILES_FILE",
    "FASTDDS_DEFAULT_PROFILES_FILE",
    "ROS_DISCOVERY_SERVER",
];

/// Runs a peer script to its end and returns its JSON lines. Panics with its events and stderr
/// when it fails, and kills it (then panics) when it runs past `limit`.
fn run_peer(
    python: &Path,
    script: &str,
    args: &[String],
    env: &[(&str, String)],
    limit: Duration,
) -> Vec<Value> {
    let mut cmd = Command::new(python);
    cmd.arg(py_dir().join(script))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    for k in INHERITED_DDS_VARS {
        cmd.env_remove(k);
    }
    cmd.env("PYTHONUNBUFFERED", "1").envs(env.iter().map(|(k, v)| (*k, v.as_str())));
    let mut child = cmd.spawn().unwrap_or_else(|e| panic!("starting {script}: {e}"));
    let (tx, rx) = mpsc::channel::<String>();
    let stdout = child.stdout.take().expect("stdout");
    let out_thread = std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let mut stderr = child.stderr.take().expect("stderr");
    let err_thread = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = stderr.read_to_string(&mut s);
        s
    });

    let started = Instant::now();
    let mut events = Vec::new();
    let mut timed_out = false;
    loop {
        let left = limit.saturating_sub(started.elapsed());
        if left.is_zero() {
            timed_out = true;
            break;
        }
        match rx.recv_timeout(left.min(Duration::from_millis(500))) {
            Ok(line) => {
                eprintln!("{script} +{:.1}s: {line}", started.elapsed().as_secs_f64());
                events.push(
                    serde_json::from_str(&line)
                        .unwrap_or_else(|_| json!({ "event": "text", "line": line })),
                );
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
    }
    // stdout is closed (or we gave up): the process ends now, or is made to.
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        if timed_out || started.elapsed() > limit {
            timed_out = true;
            let _ = child.kill();
            break child.wait().expect("wait after kill");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let _ = out_thread.join();
    let stderr = err_thread.join().unwrap_or_default();
    let shown: Vec<String> = events.iter().map(Value::to_string).collect();
    assert!(
        !timed_out,
        "{script} killed after {limit:?}\nevents:\n{}\nstderr:\n{stderr}",
        shown.join("\n")
    );
    assert!(
        status.success(),
        "{script} failed ({status})\nevents:\n{}\nstderr:\n{stderr}",
        shown.join("\n")
    );
    events
}

fn events<'a>(all: &'a [Value], kind: &str) -> Vec<&'a Value> {
    all.iter().filter(|e| e["event"] == kind).collect()
}

fn one<'a>(all: &'a [Value], kind: &str) -> &'a Value {
    let found = events(all, kind);
    assert_eq!(found.len(), 1, "expected one {kind:?} event in {all:#?}");
    found[0]
}

/// The cloud of level `n` among `clouds` (one per level), checked: x/y/z FLOAT32 at 0/4/8,
/// 16-byte points, one row, the input's stamp and the expected frame.
fn level<'a>(clouds: &[&'a Value], n: usize, stamp: [u64; 2], frame_id: &str) -> &'a Value {
    let topic = format!("/densepcr/points_{n}");
    let found: Vec<&Value> = clouds.iter().copied().filter(|c| c["topic"] == topic).collect();
    assert_eq!(found.len(), 1, "one cloud on {topic} expected: {clouds:#?}");
    let c = found[0];
    let what = format!("cloud {c}");
    assert_eq!(c["stamp"], json!(stamp), "{what}");
    assert_eq!(c["frame_id"], frame_id, "{what}");
    assert_eq!((&c["height"], &c["width"]), (&json!(1), &json!(n)), "{what}");
    assert_eq!(
        (&c["point_step"], &c["row_step"], &c["data_len"]),
        (&json!(16), &json!(16 * n), &json!(16 * n)),
        "{what}"
    );
    assert_eq!(c["fields"], json!([["x", 0, 7, 1], ["y", 4, 7, 1], ["z", 8, 7, 1]]), "{what}");
    assert_eq!(c["is_dense"], true, "{what}");
    c
}

#[test]
fn cyclone_dds_sends_images_and_receives_every_level_with_ros_type_names() {
    let Some(python) = common::venv_python("interop") else { return };
    let d = domain();
    let dir = scratch("cyclone");
    let node = start_node(d, &common::random_checkpoint(&dir.join("model.safetensors")));

    let config = py_dir().join("cyclonedds-lo.xml");
    let timeout = PEER_TIMEOUT.as_secs().to_string();
    let args = [
        "--stamp-sec",
        "1234",
        "--stamp-nanosec",
        "567",
        "--frame-id",
        "cyclone_camera",
        "--timeout",
        &timeout,
    ]
    .map(str::to_owned);
    let env = [
        ("CYCLONEDDS_URI", format!("file://{}", config.display())),
        ("ROS_DOMAIN_ID", d.to_string()),
    ];
    let ev = run_peer(&python, "interop_cyclone.py", &args, &env, PEER_TIMEOUT + GRACE);
    let stats = node.shutdown();

    // The names ROS 2 matches on: one type per topic, exactly rosidl's DDS names; and the QoS.
    let announced = |kind: &str, topic: &str| -> Vec<Value> {
        events(&ev, kind)
            .into_iter()
            .filter(|e| e["topic"] == topic)
            .map(|e| json!([e["type_name"], e["reliability"], e["durability"]]))
            .collect()
    };
    for n in LEVELS {
        let topic = format!("rt/densepcr/points_{n}");
        let want = json!(["sensor_msgs::msg::dds_::PointCloud2_", "Reliable", "Volatile"]);
        assert_eq!(announced("publication", &topic), [want], "the node's writer on {topic}");
    }
    let want = json!(["sensor_msgs::msg::dds_::Image_", "BestEffort", "Volatile"]);
    assert_eq!(announced("subscription", "rt/image"), [want], "the node's image reader");

    // Cyclone's Image reached the node, every level came back with its stamp and frame id.
    let clouds = events(&ev, "cloud");
    assert_eq!(clouds.len(), LEVELS.len(), "{clouds:#?}");
    for n in LEVELS {
        let c = level(&clouds, n, [1234, 567], "cyclone_camera");
        assert_eq!(c["is_bigendian"], false);
        assert_eq!(c["finite"], true, "{c}");
        assert!(c["spread"].as_f64().is_some_and(|s| s > 0.0), "all points equal: {c}");
    }
    assert!(one(&ev, "done")["images_sent"].as_u64().is_some_and(|n| n >= 1));
    assert!(stats.processed >= 1, "{stats:?}");
    assert!(stats.rejected.is_empty(), "the node rejected Cyclone's images: {:?}", stats.rejected);
    assert_eq!(stats.inference_errors, 0);
    let _ = std::fs::remove_dir_all(&dir);
}

/// `input:=detections` against a camera and a detector on Cyclone DDS: every frame's objects
/// come back as one cloud per level with an `id` field, and as a `Detection3DArray` with the
/// detector's results and ids; a frame without detections gives an empty cloud and array.
#[test]
fn cyclone_dds_detections_give_one_cloud_per_frame_with_ids_and_3d_boxes() {
    let Some(python) = common::venv_python("interop") else { return };
    let d = domain();
    let dir = scratch("detections");
    let params = NodeParams {
        checkpoint: common::random_checkpoint(&dir.join("model.safetensors")).display().to_string(),
        iceoryx2: false,
        input: densepcr_node::params::InputMode::Detections,
        ..NodeParams::default()
    };
    let dds = DdsOptions::default().domain_id(d).localhost_only(true);
    let node = RunningNode::start(NodeConfig::new(dds, params)).expect("node starts");
    let config = py_dir().join("cyclonedds-lo.xml");
    let frames = 6u64;
    let args = ["--frames".to_owned(), frames.to_string(), "--timeout".into(), "60".into()];
    let env = [
        ("CYCLONEDDS_URI", format!("file://{}", config.display())),
        ("ROS_DOMAIN_ID", d.to_string()),
    ];
    let ev = run_peer(&python, "detections_cyclone.py", &args, &env, PEER_TIMEOUT + GRACE);
    let stats = node.shutdown();

    let type_of = |kind: &str, topic: &str| -> Vec<Value> {
        events(&ev, kind)
            .iter()
            .filter(|e| e["topic"] == topic)
            .map(|e| e["type_name"].clone())
            .collect()
    };
    assert_eq!(
        type_of("subscription", "rt/detections"),
        [json!("vision_msgs::msg::dds_::Detection2DArray_")]
    );
    assert_eq!(
        type_of("publication", "rt/densepcr/detections_3d"),
        [json!("vision_msgs::msg::dds_::Detection3DArray_")]
    );
    let by_stamp = |kind: &str| -> std::collections::BTreeMap<u64, Value> {
        events(&ev, kind)
            .into_iter()
            .map(|e| (e["stamp"].as_u64().expect("stamp"), e.clone()))
            .collect()
    };
    let (clouds, boxes) = (by_stamp("cloud"), by_stamp("boxes"));
    assert_eq!(clouds.len() as u64, frames, "{clouds:#?}");
    for k in 0..frames {
        let (c, b) = (&clouds[&(2000 + k)], &boxes[&(2000 + k)]);
        assert_eq!(c["frame_id"], "camera_optical_frame");
        assert_eq!(b["frame_id"], "camera_optical_frame");
        let fields = json!([["x", 0, 7, 1], ["y", 4, 7, 1], ["z", 8, 7, 1], ["id", 12, 6, 1]]);
        assert_eq!(c["fields"], fields, "{c}");
        if k % 3 == 2 {
            // "Nothing seen": an empty cloud and an empty array, with the image's header.
            assert_eq!((&c["width"], &c["data_len"]), (&json!(0), &json!(0)), "{c}");
            assert_eq!(b["ids"], json!([]), "{b}");
        } else {
            // Detections 0 and 1 reconstructed, 1024 points each; the 2-pixel box skipped.
            assert_eq!(
                (&c["width"], &c["height"], &c["point_step"]),
                (&json!(2048), &json!(1), &json!(16))
            );
            assert_eq!(c["ids"], json!({"0": 1024, "1": 1024}), "{c}");
            assert_eq!(c["finite"], true);
            assert_eq!(b["ids"], json!(["a", "b"]), "{b}");
            assert_eq!(b["classes"], json!([["chair"], ["table"]]), "{b}");
            assert_eq!(b["headers"], json!([2000 + k, 2000 + k]));
            for size in b["sizes"].as_array().expect("sizes") {
                let s: Vec<f64> =
                    size.as_array().expect("xyz").iter().filter_map(Value::as_f64).collect();
                assert!(s.len() == 3 && s.iter().all(|v| v.is_finite() && *v > 0.0), "{b}");
            }
        }
    }
    let det = stats.detections.expect("detection stats");
    assert_eq!((det.frames, det.objects, det.sync.paired), (frames, 8, frames), "{det:?}");
    assert_eq!(det.skipped.get("small_box"), Some(&4), "{det:?}");
    assert_eq!((det.sync.unpaired, det.sync.late, det.sync.dropped), ([0, 0], [0, 0], [0, 0]));
    assert_eq!(stats.inference_errors, 0);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn rclpy_sees_the_node_its_parameters_clouds_and_diagnostics() {
    let Some(python) = common::venv_python("interop") else { return };
    let d = domain();
    let dir = scratch("rclpy");
    let ck = common::random_checkpoint(&dir.join("model.safetensors"));
    let node = start_node(d, &ck);

    let ros_home = dir.join("ros_home");
    std::fs::create_dir_all(&ros_home).expect("ROS_HOME");
    let get = "frame_id,levels,image_transport,checkpoint,iceoryx2,lazy";
    let timeout = PEER_TIMEOUT.as_secs().to_string();
    let args = [
        "--get",
        get,
        "--stamp-sec",
        "4321",
        "--stamp-nanosec",
        "89",
        "--frame-id",
        "rclpy_camera",
        "--set-frame-id",
        "object_from_rclpy",
        "--diagnostic-name",
        "densepcr: reconstruction",
        "--timeout",
        &timeout,
    ]
    .map(str::to_owned);
    let env = [
        ("ROS_DOMAIN_ID", d.to_string()),
        ("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp".to_owned()),
        ("ROS_HOME", ros_home.display().to_string()),
        ("ROS_LOG_DIR", ros_home.join("log").display().to_string()),
    ];
    let ev = run_peer(&python, "interop_rclpy.py", &args, &env, PEER_TIMEOUT + GRACE);
    let frame_after = node.params.lock().expect("params").frame_id.clone();
    let stats = node.shutdown();

    // ros2 node list
    let nodes = &one(&ev, "nodes")["nodes"];
    assert!(nodes.as_array().expect("nodes").contains(&json!(["densepcr", "/"])), "{nodes}");

    // ros2 node info: the graph by node, with rosidl's type names demangled from the DDS ones.
    let graph = one(&ev, "graph");
    let has = |list: &str, topic: &str, ty: &str| {
        graph[list].as_array().expect(list).contains(&json!([topic, [ty]]))
    };
    for n in LEVELS {
        assert!(
            has("publishers", &format!("/densepcr/points_{n}"), "sensor_msgs/msg/PointCloud2"),
            "{graph:#}"
        );
    }
    assert!(has("publishers", "/diagnostics", "diagnostic_msgs/msg/DiagnosticArray"), "{graph:#}");
    assert!(has("subscriptions", "/image", "sensor_msgs/msg/Image"), "{graph:#}");
    for srv in ["get_parameters", "list_parameters", "set_parameters"] {
        let ty = match srv {
            "get_parameters" => "rcl_interfaces/srv/GetParameters",
            "list_parameters" => "rcl_interfaces/srv/ListParameters",
            _ => "rcl_interfaces/srv/SetParameters",
        };
        assert!(has("services", &format!("/densepcr/{srv}"), ty), "{graph:#}");
    }
    // ros2 topic info -v: the endpoint GIDs map to the node (ros_discovery_info), QoS as offered.
    let endpoint = |node: &str, ty: &str, reliability: &str| json!([{ "node": node, "namespace": "/", "type": ty, "reliability": reliability, "durability": "VOLATILE" }]);
    for n in LEVELS {
        let topic = format!("/densepcr/points_{n}");
        assert_eq!(
            graph["endpoints"][&topic],
            endpoint("densepcr", "sensor_msgs/msg/PointCloud2", "RELIABLE"),
            "{topic}"
        );
    }
    assert_eq!(
        graph["endpoints"]["/image"],
        endpoint("densepcr", "sensor_msgs/msg/Image", "BEST_EFFORT"),
        "/image"
    );

    // ros2 param list / get
    let names = one(&ev, "list_params")["names"].as_array().expect("names").clone();
    for name in NAMES.iter().chain(&["use_sim_time"]) {
        assert!(names.contains(&json!(name)), "{name} not listed: {names:?}");
    }
    let values = &one(&ev, "get_params")["values"];
    let string = |v: &str| json!({ "type": 4, "value": v });
    assert_eq!(values["frame_id"], string(""));
    assert_eq!(values["levels"], json!({ "type": 7, "value": LEVELS }));
    assert_eq!(values["image_transport"], string("raw"));
    assert_eq!(values["checkpoint"], string(&ck.display().to_string()));
    assert_eq!(values["iceoryx2"], json!({ "type": 1, "value": false }));
    assert_eq!(values["lazy"], json!({ "type": 1, "value": true }));

    // The clouds of rclpy's image: its stamp, its frame (the frame_id parameter is empty).
    let clouds = events(&ev, "cloud");
    let tagged = |tag: &str| clouds.iter().filter(|c| c["tag"] == tag).copied().collect::<Vec<_>>();
    let initial = tagged("initial");
    assert_eq!(initial.len(), LEVELS.len(), "{clouds:#?}");
    for n in LEVELS {
        level(&initial, n, [4321, 89], "rclpy_camera");
    }

    // ros2 param set: frame_id changes at runtime, a read-only parameter is refused with a reason.
    let set = one(&ev, "set_param");
    assert_eq!(set["frame_id"], json!([true, ""]), "{set}");
    assert_eq!(set["checkpoint"][0], false, "setting checkpoint at runtime was accepted: {set}");
    assert!(
        set["checkpoint"][1].as_str().is_some_and(|r| r.contains("read-only")),
        "no reason given: {set}"
    );
    assert_eq!(set["after"]["frame_id"], string("object_from_rclpy"), "{set}");
    assert_eq!(set["after"]["checkpoint"], string(&ck.display().to_string()), "{set}");
    assert_eq!(frame_after, "object_from_rclpy");
    let after = tagged("after_set");
    assert_eq!(after.len(), LEVELS.len(), "{clouds:#?}");
    for n in LEVELS {
        level(&after, n, [4322, 89], "object_from_rclpy");
    }

    // /diagnostics as diagnostic_aggregator / rqt_robot_monitor read it.
    let diag = one(&ev, "diagnostics");
    assert_eq!(diag["name"], "densepcr: reconstruction", "{diag}");
    assert_eq!(diag["hardware_id"], "densepcr", "{diag}");
    assert_eq!(diag["level"], 0, "not OK: {diag}");
    assert_eq!(diag["values"]["input topic"], "/image", "{diag}");
    assert_eq!(diag["values"]["inputs rejected"], "0", "{diag}");
    for n in LEVELS {
        let published: u64 = diag["values"][format!("points_{n} published")]
            .as_str()
            .and_then(|v| v.parse().ok())
            .unwrap_or(0);
        assert!(published >= 2, "points_{n}: {diag}");
    }
    one(&ev, "done");
    assert!(stats.rejected.is_empty(), "the node rejected rclpy's images: {:?}", stats.rejected);
    assert_eq!(stats.inference_errors, 0);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The rclpy example in docs/node.md, run as written (tests/py/readme_rclpy.py extracts it) against
/// a node started as the README says (`-r image:=/camera/image_raw`): it prints the stamp and
/// size of the 16384-point clouds it receives.
#[test]
fn the_documented_rclpy_example_works_as_written() {
    let Some(python) = common::venv_python("interop") else { return };
    let d = domain();
    let dir = scratch("readme");
    let ck = common::random_checkpoint(&dir.join("model.safetensors"));
    let params = NodeParams {
        checkpoint: ck.display().to_string(),
        iceoryx2: false,
        ..NodeParams::default()
    };
    let dds = DdsOptions::default().domain_id(d).localhost_only(true);
    let mut cfg = NodeConfig::new(dds, params);
    cfg.remap = std::sync::Arc::new(|t: &str| {
        if t == "/image" { "/camera/image_raw".to_owned() } else { t.to_owned() }
    });
    let node = RunningNode::start(cfg).expect("node starts");
    assert_eq!(node.input_topic, "/camera/image_raw");
    let ros_home = dir.join("ros_home");
    std::fs::create_dir_all(&ros_home).expect("ROS_HOME");
    let readme = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/node.md");
    let args =
        [readme.display().to_string(), "--timeout".into(), PEER_TIMEOUT.as_secs().to_string()];
    let env = [
        ("ROS_DOMAIN_ID", d.to_string()),
        ("ROS_HOME", ros_home.display().to_string()),
        ("ROS_LOG_DIR", ros_home.join("log").display().to_string()),
    ];
    let ev = run_peer(&python, "readme_rclpy.py", &args, &env, PEER_TIMEOUT + GRACE);
    let stats = node.shutdown();
    let done = one(&ev, "done");
    assert!(done["clouds"].as_u64().is_some_and(|n| n >= 1), "{done}");
    let first = done["first"].as_str().expect("a printed line");
    assert!(
        first.contains("builtin_interfaces.msg.Time(sec=") && first.ends_with("16384 points"),
        "{first}"
    );
    assert!(stats.processed >= 1);
}
