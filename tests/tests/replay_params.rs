//! One input path: the live node, given ROS arguments (`roi`, `levels`, `transform`, `frame_id`,
//! a namespace), records its input and its clouds; `densepcr replay` of that recording with the
//! same arguments gives the same clouds, bit for bit, on the same topics; and without them it
//! gives other clouds, so the arguments are what made them equal.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test helpers: a panic is a failed test

use densepcr_tests as common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use densepcr_bags::{Bag, Payload};
use densepcr_msgs::builtin_interfaces::Time;
use densepcr_msgs::cloud::points_from_point_cloud2;
use densepcr_msgs::sensor_msgs::{Image, PointCloud2};
use densepcr_msgs::std_msgs::Header;
use densepcr_node::dds::{DdsContext, DdsOptions, cloud_qos};
use densepcr_node::launch::Launch;
use densepcr_node::ros_node::{NodeConfig, RunningNode};

const WAIT: Duration = Duration::from_secs(60);

fn scratch() -> PathBuf {
    let d = std::env::temp_dir().join(format!("densepcr-replay-params-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("scratch");
    d
}

/// A 200×150 frame whose content differs in every region and between stamps, so a crop
/// elsewhere gives another input.
fn image(stamp_sec: i32) -> Image {
    let (w, h) = (200u32, 150u32);
    let data = (0..h)
        .flat_map(|y| {
            (0..w).flat_map(move |x| {
                [
                    (x * 7 + y) as u8,
                    (y * 5 + x * x / 50) as u8,
                    (stamp_sec as u32 * 40 + x / 3) as u8,
                ]
            })
        })
        .collect();
    Image {
        header: Header {
            stamp: Time { sec: stamp_sec, nanosec: 7 },
            frame_id: "camera_optical".into(),
        },
        height: h,
        width: w,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: w * 3,
        data,
    }
}

/// (topic, stamp sec) → (frame id, points) of every cloud in a bag.
type Clouds = BTreeMap<(String, i32), (String, Vec<[f32; 3]>)>;

fn clouds(path: &Path) -> Clouds {
    let bag = Bag::open(path).expect("open");
    let mut out = BTreeMap::new();
    for m in bag.payloads(None) {
        let (raw, p) = m.expect("message");
        if let Payload::PointCloud2(c) = p {
            let pts = points_from_point_cloud2(&c).expect("cloud");
            out.insert(
                (bag.topics[raw.topic].name.clone(), c.header.stamp.sec),
                (c.header.frame_id.clone(), pts),
            );
        }
    }
    out
}

fn replay(input: &Path, out: &Path, ros_args: &[String]) {
    let mut cmd = Command::new(densepcr_tests::densepcr_bin());
    cmd.arg("replay").arg(input).arg("--out").arg(out);
    if !ros_args.is_empty() {
        cmd.arg("--ros-args").args(ros_args);
    }
    let o = cmd.output().expect("run replay");
    assert!(o.status.success(), "replay failed: {}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn replay_with_the_node_arguments_gives_the_live_node_clouds() {
    let dir = scratch();
    let ck = common::random_checkpoint(&dir.join("model.safetensors"));
    let recording = dir.join("live.mcap");
    let args: Vec<String> = [
        "-r",
        "__ns:=/robot",
        "-p",
        "roi:=[40,10,64,80]",
        "-p",
        "levels:=[1024,16384]",
        "-p",
        "transform:=[0.0,-1.0,0.0,0.5,1.0,0.0,0.0,0.0,0.0,0.0,1.0,-0.25]",
        "-p",
        "frame_id:=object",
        "-p",
        &format!("checkpoint:={}", ck.display()),
    ]
    .map(str::to_owned)
    .to_vec();
    let mut node_args = args.clone();
    node_args.extend(
        ["-p", "iceoryx2:=false", "-p", "image_reliability:=reliable", "-p"].map(str::to_owned),
    );
    node_args.push(format!("record:={}", recording.display()));
    let launch = Launch::from_ros_args(&node_args).expect("node arguments");

    let domain = densepcr_tests::dds_domain();
    let dds = DdsOptions::default()
        .domain_id(domain)
        .localhost_only(true)
        .namespace(&launch.namespace)
        .node_name(&launch.name);
    let mut cfg = NodeConfig::new(dds, launch.params.clone());
    cfg.remap = launch.remap();
    let node = RunningNode::start(cfg).expect("node starts");
    assert_eq!(node.input_topic, "/robot/image");
    assert_eq!(node.cloud_topics, ["/robot/densepcr/points_1024", "/robot/densepcr/points_16384"]);

    let ctx = DdsContext::new(
        DdsOptions::default().domain_id(domain).node_name("peer").localhost_only(true),
    )
    .expect("context");
    let t = ctx.topic::<PointCloud2>("/robot/densepcr/points_16384", &cloud_qos(5)).expect("topic");
    let finest = ctx
        .node()
        .create_subscription::<PointCloud2>(&t, Some(cloud_qos(5)))
        .expect("subscription");
    // Reliable, as the node subscribes with `image_reliability:=reliable`.
    let camera = ctx.publisher::<Image>("/robot/image", &cloud_qos(5)).expect("camera");
    for stamp in [1, 2, 3] {
        let msg = image(stamp);
        let start = Instant::now();
        let mut done = false;
        while !done {
            assert!(start.elapsed() < WAIT, "no finest cloud of stamp {stamp}");
            let _ = camera.publish(msg.clone());
            let until = Instant::now() + Duration::from_millis(300);
            while !done && Instant::now() < until {
                while let Ok(Some((c, _))) = finest.take() {
                    done |= c.header.stamp.sec == stamp;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        }
    }
    node.shutdown();
    drop(ctx);

    let live = clouds(&recording);
    let keys: Vec<(String, i32)> = live.keys().cloned().collect();
    let want: Vec<(String, i32)> = ["/robot/densepcr/points_1024", "/robot/densepcr/points_16384"]
        .iter()
        .flat_map(|t| (1..=3).map(move |s| (t.to_string(), s)))
        .collect();
    assert_eq!(keys, want, "the live node's clouds: the chosen levels, every stamp");
    assert!(live.values().all(|(f, _)| f == "object"));

    let same = dir.join("replay.mcap");
    replay(&recording, &same, &args);
    let replayed = clouds(&same);
    assert_eq!(
        replayed.keys().collect::<Vec<_>>(),
        live.keys().collect::<Vec<_>>(),
        "topics and stamps"
    );
    for (k, (frame, pts)) in &live {
        let (rf, rp) = &replayed[k];
        assert_eq!(rf, frame, "{k:?} frame id");
        assert!(rp == pts, "{k:?}: replay's points differ from the live node's");
    }

    // Without the arguments: the default topics and levels, the image's frame and other points.
    let plain = dir.join("plain.mcap");
    replay(
        &recording,
        &plain,
        &[format!("checkpoint:={}", ck.display())]
            .iter()
            .flat_map(|p| ["-p".to_owned(), p.clone()])
            .collect::<Vec<_>>(),
    );
    let other = clouds(&plain);
    let (frame, pts) = &other[&("/densepcr/points_16384".to_owned(), 2)];
    assert_eq!(frame, "camera_optical");
    assert!(
        pts != &live[&("/robot/densepcr/points_16384".to_owned(), 2)].1,
        "the arguments changed nothing"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
