//! `densepcr node` as a process: argument errors are clear and exit non-zero before touching
//! the network; SIGINT and SIGTERM stop a running node within a second with exit 0.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test helpers: a panic is a failed test

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};
use densepcr_model::net::checkpoint::{StoredDtype, save};
use densepcr_model::net::{Config, DensePcr};

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_densepcr"));
    c.env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        .env("ROS_DOMAIN_ID", domain().to_string())
        .env_remove("RUST_LOG");
    c
}

fn domain() -> u16 {
    // A domain no other test process holds (densepcr_tests::dds_domain).
    densepcr_tests::dds_domain()
}

fn checkpoint() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("densepcr-node-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    let path = dir.join("model.safetensors");
    if !path.exists() {
        let cfg = Config::paper_div(8);
        let vm = VarMap::new();
        DensePcr::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).expect("model");
        save(&vm, &cfg, &BTreeMap::new(), StoredDtype::F32, &path).expect("save");
    }
    path
}

fn fails_with(args: &[&str], want: &str) {
    let out = bin().arg("node").args(args).output().expect("runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
    assert!(err.contains(want), "{args:?}: {err:?} lacks {want:?}");
}

#[test]
fn bad_arguments_and_parameters_are_named() {
    fails_with(
        &["--ros-args", "-p", "imgae_transport:=raw"],
        "unknown parameter \"imgae_transport\"",
    );
    fails_with(&["--ros-args", "-p", "image_transport:=theora"], "not raw or compressed");
    fails_with(&["--ros-args", "-p"], "-p");
    fails_with(&["--ros-args", "--frobnicate"], "--frobnicate");
    fails_with(&["--ros-args", "-r", "__ns:=bad//ns"], "namespace");
    fails_with(&["extra"], "unexpected argument \"extra\"");
    fails_with(
        &["--ros-args", "--params-file", "/nonexistent/params.yaml"],
        "/nonexistent/params.yaml",
    );
    fails_with(
        &["--ros-args", "-p", "checkpoint:=/nonexistent/model.safetensors"],
        "/nonexistent/model.safetensors",
    );
    let ck = format!("checkpoint:={}", checkpoint().display());
    fails_with(&["--ros-args", "-p", &ck, "-p", "levels:=[2048]"], "2048 is not a level");
}

/// Starts a node, waits for its "up" line, sends `signal`, and checks it exits 0 within 1 s.
fn stops_on(signal: &str) {
    let ck = checkpoint();
    let mut child = bin()
        .args([
            "node",
            "--ros-args",
            "-p",
            &format!("checkpoint:={}", ck.display()),
            "-p",
            "iceoryx2:=false",
            "-r",
            &format!("__node:=densepcr_{}", signal.to_lowercase()),
        ])
        .stderr(Stdio::piped())
        .spawn()
        .expect("node starts");
    let stderr = child.stderr.take().expect("stderr");
    let mut lines = BufReader::new(stderr).lines();
    let start = Instant::now();
    let mut seen = Vec::new();
    loop {
        let line = lines.next().expect("node printed its up line").expect("utf-8");
        seen.push(line.clone());
        if line.contains("up:") {
            break;
        }
        assert!(start.elapsed() < Duration::from_secs(60), "{seen:?}");
    }
    assert!(
        seen.last().is_some_and(|l| l.contains(&format!("/densepcr_{}", signal.to_lowercase()))),
        "{seen:?}"
    );
    let pid = child.id().to_string();
    // The node re-executed itself with two malloc arenas (same pid, same arguments).
    let environ = std::fs::read(format!("/proc/{pid}/environ")).expect("environ");
    assert!(
        environ.split(|&b| b == 0).any(|v| v == b"MALLOC_ARENA_MAX=2"),
        "no MALLOC_ARENA_MAX=2 in the node's environment"
    );
    let sent = Instant::now();
    assert!(
        Command::new("kill").args([&format!("-{signal}"), &pid]).status().expect("kill").success()
    );
    let deadline = Instant::now() + Duration::from_secs(5);
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        assert!(Instant::now() < deadline, "node still running 5 s after SIG{signal}");
        std::thread::sleep(Duration::from_millis(10));
    };
    let took = sent.elapsed();
    let rest: Vec<String> = lines.map_while(Result::ok).collect();
    assert_eq!(status.code(), Some(0), "SIG{signal}: {rest:?}");
    assert!(!rest.iter().any(|l| l.contains("panicked")), "{rest:?}");
    // Behaviour, not a benchmark: "within a second" is the contract users script against.
    assert!(took < Duration::from_secs(1), "SIG{signal} took {took:?}");
}

#[test]
fn sigint_stops_the_node_cleanly() {
    stops_on("INT");
}

#[test]
fn sigterm_stops_the_node_cleanly() {
    stops_on("TERM");
}

/// Faults: a checkpoint that is truncated, corrupt, of another architecture, of another tool, or
/// empty is refused by every command that loads one, with its path and the reason, exit 1, no
/// panic, and the node never joins DDS with it.
#[test]
fn broken_checkpoints_are_refused_clearly_by_every_command() {
    let dir = std::env::temp_dir().join(format!("densepcr-node-cli-broken-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    let good = std::fs::read(checkpoint()).expect("checkpoint");
    let header_len = u64::from_le_bytes(good[..8].try_into().unwrap()) as usize;
    let mut corrupt = good.clone();
    // Inside the JSON header: the file no longer parses as safetensors.
    corrupt[8 + header_len / 2..8 + header_len / 2 + 8].copy_from_slice(b"\x00\xff{]\"\x01\"\x7f");
    let wrong_arch = {
        // paper-div4's tensors under paper-div8's config: every shape disagrees.
        let vm = VarMap::new();
        DensePcr::new(
            &Config::paper_div(4),
            VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu),
        )
        .expect("model");
        let p = dir.join("wrong-arch.safetensors");
        save(&vm, &Config::paper_div(8), &BTreeMap::new(), StoredDtype::F32, &p).expect("save");
        std::fs::read(&p).expect("read")
    };
    let foreign = {
        let data = vec![0u8; 16];
        let view = safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![2, 2], &data)
            .expect("view");
        safetensors::serialize([("weight", view)], None).expect("serialize")
    };
    let cases: [(&str, Vec<u8>, &str); 5] = [
        ("truncated", good[..good.len() / 2].to_vec(), "not a valid safetensors"),
        ("corrupt", corrupt, "not a valid safetensors"),
        ("wrong-arch", wrong_arch, "has shape"),
        ("foreign", foreign, "no densepcr config"),
        ("empty", Vec::new(), "not a valid safetensors"),
    ];
    let sample = concat!(env!("CARGO_MANIFEST_DIR"), "/../bags/samples/sample.mcap");
    let image = dir.join("in.png");
    image::RgbImage::from_pixel(32, 24, image::Rgb([200, 10, 10])).save(&image).expect("png");
    for (name, bytes, reason) in cases {
        let ck = dir.join(format!("{name}.safetensors"));
        std::fs::write(&ck, &bytes).expect("write");
        let ck_s = ck.to_str().expect("utf8");
        let out_dir = dir.join(format!("out-{name}"));
        let runs: [Vec<String>; 5] = [
            ["node", "--ros-args", "-p"]
                .iter()
                .map(|s| s.to_string())
                .chain([format!("checkpoint:={ck_s}")])
                .collect(),
            [
                "average",
                checkpoint().to_str().unwrap(),
                ck_s,
                "-o",
                out_dir.join("a.safetensors").to_str().unwrap(),
            ]
            .map(String::from)
            .to_vec(),
            [
                "replay",
                sample,
                "--out",
                out_dir.join("r.mcap").to_str().unwrap(),
                "--checkpoint",
                ck_s,
            ]
            .map(String::from)
            .to_vec(),
            [
                "infer",
                image.to_str().unwrap(),
                "--out",
                out_dir.to_str().unwrap(),
                "--checkpoint",
                ck_s,
            ]
            .map(String::from)
            .to_vec(),
            ["info", "--checkpoint", ck_s].map(String::from).to_vec(),
        ];
        for args in runs {
            let out = bin().args(&args).output().expect("runs");
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(1), "{name}: {args:?}: {err}");
            assert!(
                err.contains(ck_s) && err.contains(reason),
                "{name}: {args:?}: {err:?} lacks the path or {reason:?}"
            );
            assert!(!err.contains("panicked"), "{name}: {args:?}: {err}");
        }
        assert!(!out_dir.join("r.mcap").exists(), "{name}: replay left an output behind");
        assert!(!out_dir.join("a.safetensors").exists(), "{name}: average left an output behind");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// Faults: the node SIGKILLed while it records. `densepcr bag recover` turns what it left into
/// a valid bag holding every message of every complete chunk (counted independently with the
/// `mcap` crate's own reader) and says how many it saved; the test prints what was lost.
#[test]
fn a_node_killed_while_recording_leaves_a_recoverable_bag() {
    use densepcr_msgs::sensor_msgs::{Image, PointCloud2};
    use densepcr_node::dds::{DdsContext, DdsOptions, cloud_qos, sensor_data_qos};

    let dir = std::env::temp_dir().join(format!("densepcr-node-cli-kill-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    let bag = dir.join("killed.mcap");
    let d = domain();
    let mut child = bin()
        .env("ROS_DOMAIN_ID", d.to_string())
        .args([
            "node",
            "--ros-args",
            "-p",
            &format!("checkpoint:={}", checkpoint().display()),
            "-p",
            "iceoryx2:=false",
        ])
        .args(["-p", &format!("record:={}", bag.display()), "-r", "__node:=densepcr_killed"])
        .stderr(Stdio::null())
        .spawn()
        .expect("node starts");
    let ctx = DdsContext::new(
        DdsOptions::default().domain_id(d).node_name("camera").localhost_only(true),
    )
    .expect("dds");
    let cam = ctx.publisher::<Image>("/image", &sensor_data_qos()).expect("camera");
    let t =
        ctx.topic::<PointCloud2>("/densepcr_killed/points_16384", &cloud_qos(5)).expect("topic");
    let finest =
        ctx.node().create_subscription::<PointCloud2>(&t, Some(cloud_qos(5))).expect("sub");
    // Frames until well past a few 1 MiB chunks (each frame records ~360 KB), one at a time.
    let (mut seen, mut sec, mut sent, mut clouds) =
        (std::collections::BTreeSet::new(), 1, 0u64, 0u64);
    let start = Instant::now();
    while seen.len() < 12 {
        assert!(start.elapsed() < Duration::from_secs(120), "only {} frames came back", seen.len());
        let img = test_image(sec);
        if cam.publish(img).is_ok() {
            sent += 1;
        }
        std::thread::sleep(Duration::from_millis(150));
        while let Ok(Some((c, _))) = finest.take() {
            seen.insert(c.header.stamp.sec);
            clouds += 1;
        }
        if seen.contains(&sec) {
            sec += 1;
        }
    }
    child.kill().expect("SIGKILL");
    child.wait().expect("reaped");

    let bytes = std::fs::read(&bag).expect("the killed bag");
    let mut in_complete_chunks = 0u64;
    for r in mcap::read::ChunkFlattener::new_with_options(
        &bytes,
        mcap::read::Options::IgnoreEndMagic.into(),
    )
    .expect("magic")
    {
        match r {
            Ok(mcap::records::Record::Message { .. }) => in_complete_chunks += 1,
            Ok(_) => {}
            Err(_) => break,
        }
    }
    let fixed = dir.join("recovered.mcap");
    let out = bin()
        .args(["bag", "recover", bag.to_str().unwrap(), fixed.to_str().unwrap()])
        .output()
        .expect("recover");
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{text}");
    let back =
        densepcr_bags::read::read_all(&std::fs::read(&fixed).expect("recovered")).expect("valid");
    assert!(back.complete && back.undecodable == 0, "{back:?}");
    assert!(
        back.messages >= in_complete_chunks && in_complete_chunks > 0,
        "{} saved, {in_complete_chunks} in complete chunks",
        back.messages
    );
    assert!(text.contains(&format!("saved {}", back.messages)), "{text}");
    let check = bin()
        .args(["bag", "check", fixed.to_str().unwrap(), "--distro", "humble,jazzy"])
        .output()
        .expect("check");
    assert!(check.status.success(), "{}", String::from_utf8_lossy(&check.stdout));
    // The node records every image it receives and three levels per frame it processed (each
    // finest cloud that came back is one); loopback loses none of either here.
    let recorded = sent + 3 * clouds;
    eprintln!(
        "killed after {sent} images / {clouds} frames (~{recorded} messages recorded): {in_complete_chunks} in complete chunks, {} recovered, ~{} lost (the chunk in memory)",
        back.messages,
        recorded.saturating_sub(back.messages)
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// The README's JPEG node line as written (plus a test node name and no iceoryx2), fed by the
/// README's `bag play … --rate 2 --loop --clock` on the sample bag's compressed topic: the bag
/// it records holds the JPEG input and only the two asked levels, and `/clock` is published.
#[test]
fn the_readme_jpeg_line_and_bag_play_clock_work_as_written() {
    let dir = std::env::temp_dir().join(format!("densepcr-node-cli-jpeg-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    std::fs::create_dir_all(&dir).expect("tmp dir");
    let (run, clk) = (dir.join("run.mcap"), dir.join("clock.mcap"));
    let d = domain().to_string();
    let mut node = bin()
        .env("ROS_DOMAIN_ID", &d)
        .args(["node", "--ros-args", "-r", "image/compressed:=/camera/image_raw/compressed"])
        .args([
            "-p",
            "image_transport:=compressed",
            "-p",
            "levels:=[1024, 4096]",
            "-p",
            &format!("record:={}", run.display()),
        ])
        .args(["-p", "iceoryx2:=false", "-r", "__node:=densepcr_jpeg"])
        .stderr(Stdio::piped())
        .spawn()
        .expect("node starts");
    let stderr = node.stderr.take().expect("stderr");
    let mut lines = BufReader::new(stderr).lines();
    for line in lines.by_ref() {
        if line.expect("stderr line").contains("up:") {
            break;
        }
    }
    std::thread::spawn(move || lines.for_each(drop)); // keep draining so the node never blocks
    let sample =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../bags/samples/sample.mcap");
    let mut play = bin()
        .env("ROS_DOMAIN_ID", &d)
        .args([
            "bag",
            "play",
            sample.to_str().unwrap(),
            "--topics",
            "/camera/image_raw/compressed",
            "--rate",
            "2",
            "--loop",
            "--clock",
            "--localhost-only",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("bag play");
    let rec = bin()
        .env("ROS_DOMAIN_ID", &d)
        .args([
            "bag",
            "record",
            "-o",
            clk.to_str().unwrap(),
            "/clock",
            "--max-messages",
            "20",
            "--duration",
            "60",
            "--localhost-only",
        ])
        .output()
        .expect("bag record");
    // At rate 2 the 8 frames (4 s of bag) loop every 2 s; give the node a few of them.
    std::thread::sleep(Duration::from_secs(6));
    assert!(
        Command::new("kill")
            .args(["-INT", &node.id().to_string()])
            .status()
            .expect("kill")
            .success()
    );
    let status = node.wait().expect("node exits");
    let _ = play.kill();
    let _ = play.wait();
    assert!(rec.status.success(), "{}", String::from_utf8_lossy(&rec.stderr));
    assert!(status.success(), "node exit {status:?}");

    let count = |bag: &densepcr_bags::read::Bag, topic: &str| {
        bag.topic(topic).map_or(0, |t| bag.messages(Some(&[t])).filter(|m| m.is_ok()).count())
    };
    let bag = densepcr_bags::read::Bag::open(&run).expect("the node's bag");
    let names: Vec<&str> = bag.topics.iter().map(|t| t.name.as_str()).collect();
    assert!(count(&bag, "/camera/image_raw/compressed") >= 2, "{names:?}");
    let (n1, n4) =
        (count(&bag, "/densepcr_jpeg/points_1024"), count(&bag, "/densepcr_jpeg/points_4096"));
    assert!(n1 >= 2 && n4 >= 2, "levels recorded: 1024 ×{n1}, 4096 ×{n4} ({names:?})");
    assert_eq!(
        count(&bag, "/densepcr_jpeg/points_16384"),
        0,
        "levels:=[1024, 4096] still produced 16384 ({names:?})"
    );
    let clock = densepcr_bags::read::Bag::open(&clk).expect("the /clock bag");
    assert_eq!(clock.topics.first().map(|t| t.type_name.as_str()), Some("rosgraph_msgs/msg/Clock"));
    assert_eq!(clock.message_count(), 20);
    // The node's recording and `bag record`'s play on Humble and on Jazzy.
    for b in [&bag, &clock] {
        let e = densepcr_bags::distro::errors(b);
        assert!(e.is_empty(), "{}: {e:#?}", b.path.display());
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// A 96×64 RGB frame stamped `sec`.
fn test_image(sec: i32) -> densepcr_msgs::sensor_msgs::Image {
    let (w, h) = (96, 64);
    densepcr_msgs::sensor_msgs::Image {
        header: densepcr_msgs::std_msgs::Header {
            stamp: densepcr_msgs::builtin_interfaces::Time { sec, nanosec: 0 },
            frame_id: "cam".into(),
        },
        height: h,
        width: w,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: w * 3,
        data: (0..w * h * 3).map(|i| (i * 7 % 251) as u8).collect(),
    }
}

/// Feeds `/image` of domain `d` with small frames until `stop` is set.
fn feed_images(
    d: u16,
    topic: &'static str,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> std::thread::JoinHandle<()> {
    use densepcr_msgs::sensor_msgs::Image;
    use densepcr_node::dds::{DdsContext, DdsOptions, sensor_data_qos};
    std::thread::spawn(move || {
        let ctx = DdsContext::new(
            DdsOptions::default().domain_id(d).node_name("camera").localhost_only(true),
        )
        .expect("dds");
        let cam = ctx.publisher::<Image>(topic, &sensor_data_qos()).expect("camera");
        let mut sec = 1;
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            let img = test_image(sec);
            let _ = cam.publish(img);
            sec += 1;
            std::thread::sleep(Duration::from_millis(200));
        }
    })
}

/// The README's `densepcr shm-echo --level 16384 --count …` against a whole `densepcr node`
/// process, then the node SIGKILLed (its iceoryx2 services and ports left behind) and started
/// again under the same prefix: the new node cleans up after the dead one and shm-echo gets its
/// clouds.
#[test]
fn shm_echo_sees_the_node_and_its_replacement_after_sigkill() {
    let prefix = format!("densepcr_k9_{}", std::process::id());
    let d = domain();
    let start_node = || {
        let mut child = bin()
            .env("ROS_DOMAIN_ID", d.to_string())
            .args(["node", "--ros-args", "-p", &format!("checkpoint:={}", checkpoint().display())])
            .args(["-p", &format!("iceoryx2_prefix:={prefix}"), "-r", "__node:=densepcr_k9"])
            .stderr(Stdio::piped())
            .spawn()
            .expect("node starts");
        let mut lines = BufReader::new(child.stderr.take().expect("stderr")).lines();
        for line in lines.by_ref() {
            if line.expect("stderr line").contains("up:") {
                break;
            }
        }
        std::thread::spawn(move || lines.for_each(drop));
        child
    };
    let echo = || {
        let o = bin()
            .args([
                "shm-echo",
                "--prefix",
                &prefix,
                "--level",
                "16384",
                "--count",
                "3",
                "--timeout",
                "60",
            ])
            .output()
            .expect("shm-echo");
        let out =
            String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "shm-echo: {out}");
        assert!(out.contains(&format!("{prefix}/points_16384: 3 clouds")), "{out}");
        out
    };
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let feeder = feed_images(d, "/image", stop.clone());
    let mut first = start_node();
    echo();
    first.kill().expect("SIGKILL");
    first.wait().expect("reaped");
    let mut second = start_node();
    echo();
    assert!(
        Command::new("kill")
            .args(["-INT", &second.id().to_string()])
            .status()
            .expect("kill")
            .success()
    );
    assert!(second.wait().expect("exit").success());
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    feeder.join().expect("feeder");
}
