//! The iceoryx2 sink against consumers in other processes: a plain iceoryx2 subscriber (this
//! test binary re-run as a child), iceoryx2's own Python binding (`examples/iox2_consumer.py`),
//! a consumer SIGKILLed while it holds samples, and a publisher SIGKILLed and restarted.
//!
//! Every cloud is a pure function of (level, sequence), so a reader in another process proves
//! each float exact by comparing with it (or by a CRC-32 of the bytes), and each header field
//! by what the parent published.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test

use densepcr_tests as common;

use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use densepcr_msgs::builtin_interfaces::Time;
use densepcr_msgs::shm::CloudHeader;
use densepcr_msgs::std_msgs::Header;
use densepcr_node::iox2::{Iox2Clouds, remove_stale_nodes, service_name};
use densepcr_node::pipeline::{Level, Sink};
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use serde_json::{Value, json};

const ROLE_ENV: &str = "DENSEPCR_IOX2_CHILD";
const PREFIX_ENV: &str = "DENSEPCR_IOX2_PREFIX";
const COUNT_ENV: &str = "DENSEPCR_IOX2_COUNT";
const SIZES: [usize; 3] = [1024, 4096, 16384];
/// Bounds every wait, so a broken peer fails the test instead of hanging it.
const PATIENCE: Duration = Duration::from_secs(60);
/// Longer than the 128 bytes the header holds, and 128 is inside a two-byte character.
const FRAME_ID: &str = "cámara_óptica_izquierda_montada_en_el_brazo_del_robot_número_siete_con_un_nombre_demasiado_largo_para_la_cabecera_de_iceoryx";

fn prefix(tag: &str) -> String {
    format!("densepcr_test_{}_{tag}", std::process::id())
}

/// The cloud of `level` in frame `seq`: distinct, non-round floats.
fn cloud(level: usize, seq: u64, n: usize) -> Vec<[f32; 3]> {
    (0..n)
        .map(|i| {
            let t = i as f32 / n as f32;
            [
                (t * std::f32::consts::TAU + seq as f32).sin(),
                t - 0.5 - level as f32,
                (seq as f32).mul_add(1e-3, t * t) / 3.0,
            ]
        })
        .collect()
}

fn stamp(seq: u64) -> Time {
    Time { sec: 1_700_000_000 + seq as i32, nanosec: 999_999_999 - seq as u32 }
}

fn truncated_frame_id() -> &'static str {
    let mut end = 128;
    while !FRAME_ID.is_char_boundary(end) {
        end -= 1;
    }
    &FRAME_ID[..end]
}

/// CRC-32 (IEEE, zlib's) of `bytes`, to compare with Python's `zlib.crc32`.
fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 { (crc >> 1) ^ 0xEDB8_8320 } else { crc >> 1 };
        }
    }
    !crc
}

fn le_bytes(points: &[[f32; 3]]) -> Vec<u8> {
    points.as_flattened().iter().flat_map(|f| f.to_le_bytes()).collect()
}

/// Publishes frame `seq` on every level of `clouds`; panics if a send fails.
fn publish_frame(clouds: &mut Iox2Clouds, sizes: &[usize], seq: u64, frame_id: &str) {
    let header = Header { stamp: stamp(seq), frame_id: frame_id.to_owned() };
    for (index, &n) in sizes.iter().enumerate() {
        let points = cloud(index, seq, n);
        let level = Level::single(index, &points, &header, seq);
        clouds
            .level(&level)
            .unwrap_or_else(|e| panic!("publishing level {index} of frame {seq}: {e:#}"));
    }
}

/// What follows our marker on a line of the child's. libtest prints `test child_process_entry
/// ... ` without a newline before the test body runs, so the first marked line does not start
/// with the marker.
fn marked(line: &str) -> Option<&str> {
    line.find("IOX2 ").map(|i| &line[i + 5..])
}

/// A child process that is SIGKILLed if the test ends before it does.
struct Peer {
    child: Child,
    lines: Receiver<String>,
}

impl Peer {
    fn spawn(mut cmd: Command) -> Self {
        let mut child =
            cmd.stdout(Stdio::piped()).stderr(Stdio::inherit()).spawn().expect("spawn peer");
        let out = child.stdout.take().expect("peer stdout");
        let (tx, lines) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Self { child, lines }
    }

    /// This test binary again, running only `child_process_entry` in `role`.
    fn test_child(role: &str, prefix: &str, count: u64) -> Self {
        let mut cmd = Command::new(std::env::current_exe().expect("test binary"));
        cmd.args(["child_process_entry", "--exact", "--nocapture", "--test-threads=1"])
            .env(ROLE_ENV, role)
            .env(PREFIX_ENV, prefix)
            .env(COUNT_ENV, count.to_string());
        Self::spawn(cmd)
    }

    fn exited(&mut self) -> bool {
        self.child.try_wait().expect("peer status").is_some()
    }

    /// Lines the child printed with our marker, without it.
    fn drain(&self, into: &mut Vec<String>) {
        while let Ok(l) = self.lines.try_recv() {
            if let Some(rest) = marked(&l) {
                into.push(rest.to_owned());
            }
        }
    }

    fn wait_for_line(&self, what: &str) -> String {
        let deadline = Instant::now() + PATIENCE;
        while let Some(left) = deadline.checked_duration_since(Instant::now()) {
            match self.lines.recv_timeout(left) {
                Ok(l) if marked(&l).is_some_and(|m| m.starts_with(what)) => return l,
                Ok(_) => {}
                Err(_) => break,
            }
        }
        panic!("peer did not print `{what}` within {PATIENCE:?}");
    }

    fn kill(&mut self) {
        let _ = self.child.kill(); // SIGKILL
        let _ = self.child.wait();
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        if !self.exited() {
            self.kill();
        }
    }
}

/// Publishes frames from `first` on until `peer` exits; returns the last sequence + 1.
fn publish_until_exit(
    clouds: &mut Iox2Clouds,
    peer: &mut Peer,
    first: u64,
    out: &mut Vec<String>,
) -> u64 {
    let deadline = Instant::now() + PATIENCE;
    let mut seq = first;
    loop {
        peer.drain(out);
        if peer.exited() {
            break;
        }
        assert!(Instant::now() < deadline, "consumer did not finish within {PATIENCE:?}");
        // Only frames someone receives count toward what the consumer must see.
        if clouds.subscriber_counts().expect("counts").iter().all(|&n| n > 0) {
            publish_frame(clouds, &SIZES, seq, FRAME_ID);
            seq += 1;
        }
        std::thread::sleep(Duration::from_millis(3));
    }
    // What it printed just before exiting.
    std::thread::sleep(Duration::from_millis(50));
    peer.drain(out);
    let status = peer.child.wait().expect("status");
    assert!(status.success(), "consumer failed: {status}");
    seq
}

/// Checks one reported cloud against what was published for its (level, sequence).
fn check_report(r: &Value, published_until: u64) {
    let level = r["level"].as_u64().expect("level") as usize;
    let seq = r["sequence"].as_u64().expect("sequence");
    assert!(seq < published_until, "sequence {seq} was never published: {r}");
    let points = cloud(level, seq, SIZES[level]);
    assert_eq!(r["service"], json!(service_name(&r_prefix(r), SIZES[level])), "{r}");
    assert_eq!(r["point_count"], json!(SIZES[level]), "{r}");
    assert_eq!(r["stamp"], json!({"sec": stamp(seq).sec, "nanosec": stamp(seq).nanosec}), "{r}");
    assert_eq!(r["frame_id"], json!(truncated_frame_id()), "{r}");
    // As f32: serde_json's default float parsing may miss the last bit of an f64 (the CRC below
    // checks every float exactly).
    let first: Vec<f32> = r["first_point"]
        .as_array()
        .expect("first_point")
        .iter()
        .map(|v| v.as_f64().expect("number") as f32)
        .collect();
    assert_eq!(first, points[0].to_vec(), "{r}");
    assert_eq!(r["crc32"], json!(crc32(&le_bytes(&points))), "floats differ: {r}");
}

fn r_prefix(r: &Value) -> String {
    let s = r["service"].as_str().expect("service");
    s.rsplit_once("/points_").map(|(p, _)| p.to_owned()).expect("service name")
}

fn check_every_level(reports: &[Value], per_level: u64, published_until: u64) {
    let mut seen = HashMap::new();
    for r in reports {
        check_report(r, published_until);
        *seen.entry(r["level"].as_u64().expect("level")).or_insert(0u64) += 1;
    }
    for level in 0..SIZES.len() as u64 {
        assert!(
            seen.get(&level).copied().unwrap_or(0) >= per_level,
            "level {level}: {seen:?} of {per_level}"
        );
    }
}

fn parse(lines: &[String], kind: &str) -> Vec<Value> {
    lines
        .iter()
        .filter_map(|l| l.strip_prefix(kind))
        .map(|j| serde_json::from_str(j.trim()).expect("report JSON"))
        .collect()
}

// ---------------------------------------------------------------------------------------------
// The child side: plain iceoryx2, none of our sink code.

/// Runs only when a test re-invokes this binary with `DENSEPCR_IOX2_CHILD` set; a no-op otherwise.
#[test]
fn child_process_entry() {
    let Ok(role) = std::env::var(ROLE_ENV) else { return };
    let prefix = std::env::var(PREFIX_ENV).expect("prefix");
    let count: u64 = std::env::var(COUNT_ENV).expect("count").parse().expect("count");
    match role.as_str() {
        "subscriber" => child_subscriber(&prefix, count, false),
        "holder" => child_subscriber(&prefix, count, true),
        "publisher" => child_publisher(&prefix),
        other => panic!("unknown child role {other}"),
    }
}

fn open_level(
    node: &Node<ipc::Service>,
    prefix: &str,
    n: usize,
) -> iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [f32], CloudHeader>
{
    let name = ServiceName::new(&service_name(prefix, n)).expect("service name");
    let deadline = Instant::now() + PATIENCE;
    loop {
        match node
            .service_builder(&name)
            .publish_subscribe::<[f32]>()
            .user_header::<CloudHeader>()
            .open()
        {
            Ok(s) => return s,
            Err(e) if Instant::now() > deadline => panic!("service {name} not there: {e}"),
            Err(e) => {
                eprintln!("child: {name}: {e}");
                std::thread::sleep(Duration::from_millis(500))
            }
        }
    }
}

fn report(prefix: &str, h: &CloudHeader, payload: &[f32]) -> Value {
    let level = h.level as usize;
    let bytes: Vec<u8> = payload.iter().flat_map(|f| f.to_le_bytes()).collect();
    let exact = payload == cloud(level, h.sequence, h.point_count as usize).as_flattened();
    assert!(exact, "level {level} seq {} arrived with other floats", h.sequence);
    json!({
        "service": service_name(prefix, SIZES.get(level).copied().unwrap_or(0)),
        "level": h.level,
        "point_count": h.point_count,
        "sequence": h.sequence,
        "stamp": {"sec": h.stamp_sec, "nanosec": h.stamp_nanosec},
        "frame_id": h.frame_id(),
        "first_point": payload.get(..3).map(|p| p.iter().map(|&f| f64::from(f)).collect::<Vec<_>>()),
        "crc32": crc32(&bytes),
    })
}

/// Receives `count` clouds per level and reports each; a `hold`er keeps the first samples it
/// gets, stops reading and waits to be killed.
fn child_subscriber(prefix: &str, count: u64, hold: bool) {
    let node = NodeBuilder::new().create::<ipc::Service>().expect("node");
    let services: Vec<_> = SIZES.iter().map(|&n| open_level(&node, prefix, n)).collect();
    let subs: Vec<_> =
        services.iter().map(|s| s.subscriber_builder().create().expect("subscriber")).collect();
    println!("IOX2 ready");
    let mut got = vec![0u64; subs.len()];
    let mut held = Vec::new();
    let deadline = Instant::now() + PATIENCE;
    while got.iter().any(|&g| g < count) {
        assert!(Instant::now() < deadline, "child got {got:?} of {count}");
        for (i, s) in subs.iter().enumerate() {
            if got[i] >= count {
                continue;
            }
            if let Some(sample) = s.receive().expect("receive") {
                println!("IOX2 cloud {}", report(prefix, sample.user_header(), sample.payload()));
                got[i] += 1;
                if hold {
                    held.push(sample);
                }
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    if hold {
        println!("IOX2 holding {}", held.len());
        loop {
            std::thread::sleep(Duration::from_secs(1));
        }
    }
}

/// Our sink in a process of its own, publishing until it is killed.
fn child_publisher(prefix: &str) {
    let mut clouds = Iox2Clouds::new(prefix, &SIZES).expect("sink");
    println!("IOX2 started {}", clouds.stale_removed());
    let frame_id = format!("run-{}", std::process::id());
    for seq in 0.. {
        publish_frame(&mut clouds, &SIZES, seq, &frame_id);
        std::thread::sleep(Duration::from_millis(3));
    }
}

// ---------------------------------------------------------------------------------------------

#[test]
fn a_subscriber_in_another_process_gets_every_field_and_float() {
    let prefix = prefix("roundtrip");
    let mut clouds = Iox2Clouds::new(&prefix, &SIZES).expect("sink");
    assert!(!clouds.active(), "no consumer yet");
    let mut peer = Peer::test_child("subscriber", &prefix, 3);
    let mut out = Vec::new();
    let until = publish_until_exit(&mut clouds, &mut peer, 0, &mut out);
    let reports = parse(&out, "cloud ");
    check_every_level(&reports, 3, until);
    drop(clouds);
    let _ = remove_stale_nodes();
}

#[test]
fn the_python_binding_reads_every_level_exactly() {
    let Some(py) = common::venv_python("iox2") else { return };
    let prefix = prefix("python");
    let mut clouds = Iox2Clouds::new(&prefix, &SIZES).expect("sink");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/iox2_consumer.py");
    let mut cmd = Command::new(py);
    cmd.arg(script).args(["--prefix", &prefix, "--count", "3", "--json", "--timeout", "60"]);
    let mut peer = Peer::spawn(cmd);
    let mut lines = Vec::new();
    let deadline = Instant::now() + PATIENCE;
    let mut seq = 0;
    // The consumer's lines carry no marker: collect them all.
    loop {
        while let Ok(l) = peer.lines.try_recv() {
            lines.push(l);
        }
        if peer.exited() {
            break;
        }
        assert!(Instant::now() < deadline, "python consumer did not finish");
        if clouds.subscriber_counts().expect("counts").iter().all(|&n| n > 0) {
            publish_frame(&mut clouds, &SIZES, seq, FRAME_ID);
            seq += 1;
        }
        std::thread::sleep(Duration::from_millis(3));
    }
    std::thread::sleep(Duration::from_millis(50));
    while let Ok(l) = peer.lines.try_recv() {
        lines.push(l);
    }
    let status = peer.child.wait().expect("status");
    assert!(status.success(), "iox2_consumer.py failed: {status}\n{}", lines.join("\n"));
    let reports: Vec<Value> =
        lines.iter().map(|l| serde_json::from_str(l).expect("JSON line")).collect();
    check_every_level(&reports, 3, seq);
    drop(clouds);
    let _ = remove_stale_nodes();
}

#[test]
fn a_consumer_killed_while_holding_samples_blocks_nothing() {
    let prefix = prefix("holder");
    let mut clouds = Iox2Clouds::new(&prefix, &SIZES).expect("sink");
    let mut holder = Peer::test_child("holder", &prefix, 2);
    holder.wait_for_line("ready");
    let deadline = Instant::now() + PATIENCE;
    while !clouds.subscriber_counts().expect("counts").iter().all(|&n| n > 0) {
        assert!(Instant::now() < deadline, "holder never connected");
        std::thread::sleep(Duration::from_millis(5));
    }
    // Until it holds all it may borrow and has stopped reading.
    let mut seq = 0;
    let mut out = Vec::new();
    while !out.iter().any(|l: &String| l.starts_with("holding")) {
        assert!(Instant::now() < deadline && !holder.exited(), "holder did not start holding");
        publish_frame(&mut clouds, &SIZES, seq, FRAME_ID);
        seq += 1;
        holder.drain(&mut out);
        std::thread::sleep(Duration::from_millis(3));
    }
    for r in parse(&out, "cloud ") {
        check_report(&r, seq);
    }
    // Far more than its buffer and borrow allowance: every send still succeeds at once.
    for _ in 0..100 {
        publish_frame(&mut clouds, &SIZES, seq, FRAME_ID);
        seq += 1;
    }
    assert!(clouds.active(), "the holder is still there");
    holder.kill();
    for _ in 0..100 {
        publish_frame(&mut clouds, &SIZES, seq, FRAME_ID);
        seq += 1;
    }
    // Its ports are gone with it: the node would go idle again.
    assert_eq!(clouds.subscriber_counts().expect("counts"), vec![0, 0, 0]);
    assert!(!clouds.active());

    let mut fresh = Peer::test_child("subscriber", &prefix, 3);
    let mut out = Vec::new();
    let until = publish_until_exit(&mut clouds, &mut fresh, seq, &mut out);
    let reports = parse(&out, "cloud ");
    assert!(
        reports.iter().all(|r| r["sequence"].as_u64().expect("seq") >= seq),
        "old samples reached the new consumer"
    );
    check_every_level(&reports, 3, until);
    drop(clouds);
    let _ = remove_stale_nodes();
}

/// Processes of nodes still registered with iceoryx2, dead or alive.
fn registered_pids() -> Vec<u32> {
    let mut pids = Vec::new();
    Node::<ipc::Service>::list(Config::global_config(), |state| {
        let details = match &state {
            NodeState::Alive(v) => v.details().clone(),
            NodeState::Dead(v) => v.details().clone(),
            _ => None,
        };
        if let Some(d) = details {
            pids.push(d.process_id().value() as u32);
        }
        CallbackProgression::Continue
    })
    .expect("node list");
    pids
}

#[test]
fn a_killed_publisher_is_replaced_cleanly() {
    let prefix = prefix("restart");
    let mut publisher = Peer::test_child("publisher", &prefix, 0);
    publisher.wait_for_line("started");
    let node = NodeBuilder::new().create::<ipc::Service>().expect("node");
    let service = open_level(&node, &prefix, SIZES[2]);
    let subscriber = service.subscriber_builder().create().expect("subscriber");

    // More restarts than the service has publisher slots: each needs the dead one cleaned.
    for round in 0..4 {
        let pid = publisher.child.id();
        let want_frame = format!("run-{pid}");
        let deadline = Instant::now() + PATIENCE;
        let mut from_this_run = 0;
        while from_this_run < 3 {
            assert!(Instant::now() < deadline, "round {round}: nothing from publisher {pid}");
            if let Some(s) = subscriber.receive().expect("receive") {
                let h = *s.user_header();
                if h.frame_id() == Some(want_frame.as_str()) {
                    assert_eq!((h.level, h.point_count), (2, SIZES[2] as u32));
                    assert_eq!(h.stamp(), stamp(h.sequence));
                    assert!(
                        s.payload() == cloud(2, h.sequence, SIZES[2]).as_flattened(),
                        "round {round}: floats"
                    );
                    from_this_run += 1;
                }
            } else {
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        publisher.kill();
        publisher = Peer::test_child("publisher", &prefix, 0);
        publisher.wait_for_line("started");
        // Whoever cleaned up (the new publisher at start, or iceoryx2 itself), nothing of the
        // killed process is left registered.
        assert!(
            !registered_pids().contains(&pid),
            "round {round}: dead publisher {pid} still registered"
        );
    }
    publisher.kill();
    drop(subscriber);
    drop(service);
    drop(node);
    let _ = remove_stale_nodes();
}
