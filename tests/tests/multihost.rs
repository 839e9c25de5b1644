//! Two hosts: the node in one network namespace, the camera (`densepcr bag play`) and a viewer
//! (`densepcr bag record`) in another, joined by a veth pair that this test makes, with
//! addresses (10.213.x.0/24) that exist only inside the two namespaces: nothing else is
//! reachable from them, so nothing leaves. Then the link is cut (`ip link set down`) for 10 s
//! and brought back: clouds stop during the cut and resume without restarting anything.
//!
//! Needs root (`ip netns`); outside CI it skips with a SKIPPED line when it cannot make them.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test

use densepcr_tests as common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

struct Netns {
    names: [String; 2],
    links: [String; 2],
}

fn ip(args: &[&str]) -> bool {
    Command::new("ip").args(args).stderr(Stdio::null()).status().is_ok_and(|s| s.success())
}

fn must(args: &[&str]) {
    assert!(ip(args), "ip {}", args.join(" "));
}

impl Netns {
    /// Two namespaces `a` (10.213.N.1) and `b` (10.213.N.2) and the veth between them.
    fn new() -> Option<Self> {
        let id = std::process::id() % 10000;
        let n = Self {
            names: [format!("dpcr-a-{id}"), format!("dpcr-b-{id}")],
            links: [format!("dpa{id}"), format!("dpb{id}")],
        };
        if !ip(&["netns", "add", &n.names[0]]) {
            assert!(
                std::env::var_os("CI").is_none(),
                "cannot create a network namespace (needs root and iproute2)"
            );
            eprintln!("SKIPPED (not in CI): cannot create a network namespace (needs root)");
            return None;
        }
        must(&["netns", "add", &n.names[1]]);
        must(&["link", "add", &n.links[0], "type", "veth", "peer", "name", &n.links[1]]);
        let subnet = 1 + id % 250;
        for (i, (ns, link)) in n.names.iter().zip(&n.links).enumerate() {
            must(&["link", "set", link, "netns", ns]);
            must(&["-n", ns, "addr", "add", &format!("10.213.{subnet}.{}/24", i + 1), "dev", link]);
            must(&["-n", ns, "link", "set", "lo", "up"]);
        }
        n.up(0);
        n.up(1);
        Some(n)
    }

    /// Brings side `i` up with its routes: the subnet (the kernel's) and multicast for SPDP.
    fn up(&self, i: usize) {
        must(&["-n", &self.names[i], "link", "set", &self.links[i], "up"]);
        must(&["-n", &self.names[i], "route", "replace", "224.0.0.0/4", "dev", &self.links[i]]);
    }

    fn down(&self, i: usize) {
        must(&["-n", &self.names[i], "link", "set", &self.links[i], "down"]);
    }

    fn spawn(&self, i: usize, args: &[&str], log: &Path) -> Child {
        Command::new("ip")
            .args(["netns", "exec", &self.names[i]])
            .arg(densepcr_tests::densepcr_bin())
            .args(args)
            // The subnet, not loopback: the only way between the two is the veth.
            .env_remove("ROS_LOCALHOST_ONLY")
            .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
            .env("ROS_DOMAIN_ID", "7")
            .env_remove("RUST_LOG")
            .stdout(std::fs::File::create(log.with_extension("out")).expect("log"))
            .stderr(std::fs::File::create(log).expect("log"))
            .spawn()
            .expect("spawn in namespace")
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        for ns in &self.names {
            let _ = ip(&["netns", "del", ns]);
        }
    }
}

fn now_s() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).expect("clock").as_secs_f64()
}

#[test]
fn a_cut_link_between_two_hosts_heals_without_restarts() {
    let Some(net) = Netns::new() else { return };
    let dir = std::env::temp_dir().join(format!("densepcr-multihost-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let ck = common::random_checkpoint(&dir.join("model.safetensors"));
    let sample: PathBuf =
        [env!("CARGO_MANIFEST_DIR"), "..", "bags", "samples", "sample.mcap"].iter().collect();
    let out = dir.join("clouds.mcap");

    let mut node = net.spawn(
        0,
        &[
            "node",
            "--ros-args",
            "-r",
            "image:=/camera/image_raw",
            "-p",
            &format!("checkpoint:={}", ck.display()),
            "-p",
            "iceoryx2:=false",
        ],
        &dir.join("node.log"),
    );
    let mut viewer = net.spawn(
        1,
        &[
            "bag",
            "record",
            "-o",
            out.to_str().unwrap(),
            "--duration",
            "42",
            "/densepcr/points_1024",
        ],
        &dir.join("record.log"),
    );
    let mut camera = net.spawn(
        1,
        &[
            "bag",
            "play",
            sample.to_str().unwrap(),
            "--loop",
            "--rate",
            "2",
            "--topics",
            "/camera/image_raw",
        ],
        &dir.join("play.log"),
    );

    // ~14 s of service (discovery included), a 10 s cut, then the rest of the 42 s.
    std::thread::sleep(Duration::from_secs(14));
    let cut = now_s();
    net.down(0);
    std::thread::sleep(Duration::from_secs(10));
    net.up(0);
    let restored = now_s();
    let deadline = Instant::now() + Duration::from_secs(60);
    let status = loop {
        if let Some(s) = viewer.try_wait().expect("wait") {
            break s;
        }
        assert!(Instant::now() < deadline, "the recorder did not stop");
        std::thread::sleep(Duration::from_millis(200));
    };
    let _ = camera.kill();
    let _ = camera.wait();
    let node_alive = node.try_wait().expect("wait").is_none();
    let _ = node.kill();
    let _ = node.wait();
    let log = |n: &str| std::fs::read_to_string(dir.join(n)).unwrap_or_default();
    assert!(status.success(), "record: {}", log("record.log"));
    assert!(node_alive, "the node exited: {}", log("node.log"));

    // Arrival (log) times of the clouds the viewer got, relative to the cut.
    let bag = densepcr_bags::read::Bag::open(&out).expect("the viewer's bag");
    let times: Vec<f64> =
        bag.messages(None).map(|m| m.expect("message").log_time as f64 / 1e9).collect();
    let before = times.iter().filter(|&&t| t < cut).count();
    let during = times.iter().filter(|&&t| t > cut + 1.0 && t < restored).count();
    let after: Vec<f64> = times.iter().copied().filter(|&t| t >= restored).collect();
    let resumed = after.first().map(|t| t - restored);
    eprintln!(
        "multihost: {} clouds; {before} before the cut, {during} during it, {} after; first {:.1} s after the link came back",
        times.len(),
        after.len(),
        resumed.unwrap_or(f64::NAN)
    );
    assert!(before >= 5, "too few clouds before the cut: {before}\n{}", log("node.log"));
    assert_eq!(during, 0, "clouds crossed a cut link?");
    assert!(
        after.len() >= 5,
        "delivery did not resume: {} after\n{}",
        after.len(),
        log("node.log")
    );
    std::fs::remove_dir_all(&dir).ok();
}
