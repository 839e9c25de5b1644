//! Delivery latency of one cloud through the node's two transports, in this process.
//!
//! `cargo bench -p densepcr --bench transport -- [dds|iox2] [--samples N] [--warmup N]
//! [--gap-ms MS] [--domain D]`
//!
//! - **DDS** (ros2-client 0.12 over RustDDS, loopback only): the node's own
//!   [`CloudPublishers`] (QoS [`cloud_qos`]`(2)`: reliable, volatile, keep-last 2) in one
//!   [`DdsContext`], a subscription in a second context on the same domain, both built with
//!   `localhost_only(true)`. Timed from the call of `Sink::level` (which packs the points into a
//!   `PointCloud2`, CDR-encodes and writes it) until the subscriber's `take()` returns it
//!   (decoded), polling `take()` in a loop that yields the CPU between polls (so RustDDS's own
//!   threads run on a 2-core machine).
//! - **iceoryx2**: the node's [`Iox2Clouds`] sink, and a plain `ipc::Service` subscriber on
//!   `service_name(prefix, n)` in this process. Timed from the call of `Sink::level` (loan,
//!   header, copy of the points into shared memory, send) until `receive()` returns the sample.
//!
//! One cloud is in flight at a time: the next is published only after the previous arrived,
//! `--gap-ms` later (default 2 ms). Each case is `--warmup` (default 100) untimed samples, then
//! `--samples` (default 2000) timed ones; p50/p99 are nearest-rank percentiles of those.
//! Prints a Markdown table.
//!
//! `… --bench transport -- camera --rate HZ --frames N [--warmup-frames K] [--domain D]` is a
//! helper for `scripts/bench-node`, not a benchmark of its own: a camera and a listener for a
//! running `densepcr node` (the real binary) on domain D (default 150), loopback only. It
//! publishes the sample bag's `/camera/image_raw` frames round-robin on `/image` at HZ with a
//! camera driver's reliable QoS (what `-p image_reliability:=reliable` matches; `bag play`
//! offers the bag's best-effort QoS, which a reliable subscription does not match), each
//! restamped uniquely, subscribes `/densepcr/points_{1024,4096,16384}` and prints per-level
//! latency (arrival at the listener − publish by the camera) and how many clouds never came.
//! For `scripts/soak` it also takes `--seconds S` (frames = rate × S), `--size WxH` (frames
//! resized to that, e.g. 640x480), `--window S` (a table row per S seconds of sending: per-level
//! p50/p99 and missing clouds, and the node's RSS when `--node-pid PID` is given), and `--bad`
//! (a flood of inputs the node must reject, oversized and malformed in turn, with a valid frame
//! every tenth so the node is seen to keep working). With `--detections N` (for
//! `scripts/bench-detections`, a node with `-p input:=detections`) each frame also goes out with
//! a `Detection2DArray` of N boxes of the same stamp on `/detections`, published just before the
//! image, tiling the image in a grid; a level's latency is then that of the cloud holding all N
//! objects.
#![allow(clippy::expect_used, clippy::unwrap_used)] // benchmark and test code: a panic is a failed run

use std::time::{Duration, Instant};

use anyhow::{Context as _, anyhow, bail};
use densepcr_msgs::builtin_interfaces::Time;
use densepcr_msgs::sensor_msgs::PointCloud2;
use densepcr_msgs::shm::CloudHeader;
use densepcr_msgs::std_msgs::Header;
use densepcr_msgs::vision_msgs::Detection2DArray;
use densepcr_node::dds::{CloudPublishers, DdsContext, DdsOptions, cloud_qos};
use densepcr_node::iox2::{Iox2Clouds, remove_stale_nodes, service_name};
use densepcr_node::pipeline::{Level, Sink};
use iceoryx2::prelude::*;
use ros2_client::Subscription;

const SIZES: [usize; 3] = [1024, 4096, 16384];
/// A sample that has not arrived by then is counted as lost.
const PATIENCE: Duration = Duration::from_secs(5);
const DISCOVERY: Duration = Duration::from_secs(20);

struct Opts {
    camera: bool,
    rate: f64,
    frames: usize,
    warmup_frames: usize,
    dds: bool,
    iox2: bool,
    samples: usize,
    warmup: usize,
    gap: Duration,
    domain: u16,
    seconds: Option<f64>,
    size: Option<(u32, u32)>,
    window: Option<f64>,
    node_pid: Option<u32>,
    bad: bool,
    detections: usize,
}

fn parse_args() -> anyhow::Result<Opts> {
    let mut o = Opts {
        camera: false,
        rate: 5.0,
        frames: 100,
        warmup_frames: 5,
        dds: false,
        iox2: false,
        samples: 2000,
        warmup: 100,
        gap: Duration::from_millis(2),
        domain: 151,
        seconds: None,
        size: None,
        window: None,
        node_pid: None,
        bad: false,
        detections: 0,
    };
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = |name: &str| args.next().with_context(|| format!("{name} needs a value"));
        match a.as_str() {
            "camera" => o.camera = true,
            "--rate" => o.rate = value("--rate")?.parse()?,
            "--frames" => o.frames = value("--frames")?.parse()?,
            "--warmup-frames" => o.warmup_frames = value("--warmup-frames")?.parse()?,
            "dds" => o.dds = true,
            "iox2" | "iceoryx2" => o.iox2 = true,
            "--samples" => o.samples = value("--samples")?.parse()?,
            "--warmup" => o.warmup = value("--warmup")?.parse()?,
            "--gap-ms" => o.gap = Duration::from_secs_f64(value("--gap-ms")?.parse::<f64>()? / 1e3),
            "--domain" => o.domain = value("--domain")?.parse()?,
            "--seconds" => o.seconds = Some(value("--seconds")?.parse()?),
            "--window" => o.window = Some(value("--window")?.parse()?),
            "--node-pid" => o.node_pid = Some(value("--node-pid")?.parse()?),
            "--bad" => o.bad = true,
            "--detections" => o.detections = value("--detections")?.parse()?,
            "--size" => {
                let v = value("--size")?;
                let (w, h) = v.split_once('x').with_context(|| format!("--size {v}: want WxH"))?;
                o.size = Some((w.parse()?, h.parse()?));
            }
            // `cargo bench` passes `--bench`; criterion-style filters are ignored.
            _ => {}
        }
    }
    if o.camera && !(o.rate > 0.0 && o.rate.is_finite()) {
        bail!("--rate must be a positive number");
    }
    if let Some(s) = o.seconds {
        o.frames = (s * o.rate).round().max(1.0) as usize;
    }
    if !o.camera && !o.dds && !o.iox2 {
        o.dds = true;
        o.iox2 = true;
    }
    if o.samples == 0 {
        bail!("--samples must be at least 1");
    }
    Ok(o)
}

/// `VmRSS`/`VmHWM`… of a process, KiB.
fn vm_kib(pid: u32, key: &str) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status.lines().find_map(|l| {
        l.strip_prefix(key)?.strip_prefix(':')?.trim().strip_suffix("kB")?.trim().parse().ok()
    })
}

/// An input the node must reject, of kind `i % 9` (a valid frame is sent every tenth instead).
fn bad_frame(
    i: usize,
    mut m: densepcr_msgs::sensor_msgs::Image,
) -> densepcr_msgs::sensor_msgs::Image {
    match i % 9 {
        // Bigger than the soak's max_pixels (1 MP), with all its bytes: 6 MB each.
        0 | 5 => {
            (m.width, m.height, m.step) = (1920, 1080, 1920 * 3);
            m.data = vec![128; 1920 * 1080 * 3];
        }
        // 64 MP claimed, nothing sent: refused on the header alone.
        1 => {
            (m.width, m.height, m.step) = (8000, 8000, 24000);
            m.data.clear();
        }
        2 => m.data.truncate(m.data.len() / 3),
        3 => m.encoding = "yuv422_yuy2_unknown".into(),
        4 => m.step = m.width,
        6 => m.data.extend_from_slice(&[0; 4096]),
        7 => (m.width, m.height) = (0, 0),
        _ => m.encoding.clear(),
    }
    m
}

/// One row per `window` seconds of sending: frames sent, per-level p50/p99 and missing, RSS.
fn print_windows(
    window: f64,
    t0: Instant,
    sent: &[(i64, Instant)],
    arrivals: &[(usize, i64, Instant)],
    rss: &[(f64, u64)],
) {
    let end = sent.last().map_or(0.0, |s| s.1.duration_since(t0).as_secs_f64());
    let n_windows = (end / window).floor() as usize + 1;
    println!(
        "| window (s) | frames | 1024 p50 / p99 | 4096 p50 / p99 | 16384 p50 / p99 | missing (of 16384) | node RSS max |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|");
    for w in 0..n_windows {
        let (a, b) = (w as f64 * window, (w + 1) as f64 * window);
        let in_w: Vec<&(i64, Instant)> = sent
            .iter()
            .filter(|s| (a..b).contains(&s.1.duration_since(t0).as_secs_f64()))
            .collect();
        let mut cells = Vec::new();
        let mut missing = 0;
        for &n in &SIZES {
            let mut lat: Vec<f64> = in_w
                .iter()
                .filter_map(|(ns, at)| {
                    arrivals
                        .iter()
                        .find(|x| x.0 == n && x.1 == *ns)
                        .map(|x| x.2.duration_since(*at).as_secs_f64() * 1e6)
                })
                .collect();
            lat.sort_by(f64::total_cmp);
            if n == SIZES[2] {
                missing = in_w.len() - lat.len();
            }
            cells.push(format!("{} / {}", fmt_us(pct(&lat, 50.0)), fmt_us(pct(&lat, 99.0))));
        }
        let mem = rss.iter().filter(|r| (a..b).contains(&r.0)).map(|r| r.1).max();
        println!(
            "| {a:.0}–{b:.0} | {} | {} | {} | {} | {missing} | {} |",
            in_w.len(),
            cells[0],
            cells[1],
            cells[2],
            mem.map_or("–".into(), |k| format!("{:.1} MiB", k as f64 / 1024.0))
        );
    }
    if let (Some(first), Some(max)) =
        (rss.iter().find(|r| r.0 >= window), rss.iter().map(|r| r.1).max())
    {
        let last = rss.last().map_or(0, |r| r.1);
        println!();
        println!(
            "Node RSS after the first window {:.1} MiB, at the end {:.1} MiB ({:+.1} %), peak {:.1} MiB.",
            first.1 as f64 / 1024.0,
            last as f64 / 1024.0,
            100.0 * (last as f64 - first.1 as f64) / first.1 as f64,
            max as f64 / 1024.0
        );
    }
    println!();
}

/// The cloud of `n` points (distinct, non-round floats; the content does not matter to timing).
fn cloud(n: usize) -> Vec<[f32; 3]> {
    (0..n)
        .map(|i| {
            let t = i as f32 / n as f32;
            [(t * std::f32::consts::TAU).sin(), t - 0.5, t * t / 3.0]
        })
        .collect()
}

/// The message of number `seq` carries it in its stamp.
fn header(seq: u64) -> Header {
    Header {
        stamp: Time {
            sec: 1_700_000_000 + (seq % 1_000_000_000) as i32,
            nanosec: (seq % 1_000_000_000) as u32,
        },
        frame_id: "camera".into(),
    }
}

#[derive(Default)]
struct Case {
    transport: &'static str,
    points: usize,
    wire_bytes: usize,
    /// Publish → arrival, µs.
    delivery: Vec<f64>,
    /// Publish call alone (until `level()` returns), µs.
    call: Vec<f64>,
    lost: usize,
}

/// Nearest-rank percentile of sorted values.
fn pct(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

fn fmt_us(us: f64) -> String {
    if us.is_nan() {
        "–".into()
    } else if us >= 1000.0 {
        format!("{:.2} ms", us / 1000.0)
    } else {
        format!("{us:.1} µs")
    }
}

fn fmt_bytes(b: usize) -> String {
    if b >= 1024 { format!("{} KiB", b / 1024) } else { format!("{b} B") }
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "?".into())
}

fn now_utc() -> String {
    std::process::Command::new("date")
        .args(["-u", "+%F %T UTC"])
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .map(|s| s.trim().to_owned())
        .unwrap_or_else(|| "?".into())
}

fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines().find_map(|l| {
                l.strip_prefix("model name")
                    .map(|v| v.trim_start_matches([' ', '\t', ':']).to_owned())
            })
        })
        .unwrap_or_else(|| "?".into())
}

/// One case: `warmup + samples` clouds of `n` points through `sink`, each polled for with
/// `take` (`Ok(Some(wire bytes))` once this header's cloud is there; `idle` between polls).
#[allow(clippy::too_many_arguments)]
fn measure(
    o: &Opts,
    transport: &'static str,
    sink: &mut dyn Sink,
    index: usize,
    n: usize,
    seq: &mut u64,
    idle: fn(),
    mut take: impl FnMut(&Header, u64) -> anyhow::Result<Option<usize>>,
) -> anyhow::Result<Case> {
    let points = cloud(n);
    let mut case = Case { transport, points: n, ..Case::default() };
    for i in 0..o.warmup + o.samples {
        let h = header(*seq);
        let level = Level::single(index, &points, &h, *seq);
        let t0 = Instant::now();
        sink.level(&level)?;
        let call = t0.elapsed();
        let got = loop {
            match take(&h, *seq)? {
                Some(bytes) => break Some((t0.elapsed(), bytes)),
                None if t0.elapsed() > PATIENCE => break None,
                None => idle(),
            }
        };
        match got {
            Some((dt, bytes)) => {
                case.wire_bytes = bytes;
                if i >= o.warmup {
                    case.delivery.push(dt.as_secs_f64() * 1e6);
                    case.call.push(call.as_secs_f64() * 1e6);
                }
            }
            None if i >= o.warmup => case.lost += 1,
            None => {}
        }
        *seq += 1;
        std::thread::sleep(o.gap);
    }
    Ok(case)
}

/// `n` boxes tiling `image` in a grid of about square cells (90 % of a cell each), stamped like
/// it, each with one class hypothesis, as a detector would publish them.
fn grid_detections(image: &densepcr_msgs::sensor_msgs::Image, n: usize) -> Detection2DArray {
    let cols = (n as f64).sqrt().ceil() as usize;
    let rows = n.div_ceil(cols);
    let (cw, ch) = (f64::from(image.width) / cols as f64, f64::from(image.height) / rows as f64);
    let detections = (0..n)
        .map(|k| {
            let (c, r) = ((k % cols) as f64, (k / cols) as f64);
            let b = [(c + 0.05) * cw, (r + 0.05) * ch, 0.9 * cw, 0.9 * ch];
            densepcr_ml::sample_bag::detection(&image.header, k.to_string(), "object", b)
        })
        .collect();
    Detection2DArray { header: image.header.clone(), detections }
}

// ---------------------------------------------------------------------------------------------
// DDS

fn dds_context(domain: u16, name: &str) -> anyhow::Result<DdsContext> {
    DdsContext::new(DdsOptions::default().domain_id(domain).node_name(name).localhost_only(true))
}

fn bench_dds(o: &Opts) -> anyhow::Result<Vec<Case>> {
    let node = dds_context(o.domain, "densepcr_bench")?;
    let listener = dds_context(o.domain, "densepcr_bench_listener")?;
    let mut sink = CloudPublishers::new(&node, &SIZES, 2)?;
    let subs: Vec<Subscription<PointCloud2>> = sink
        .topics()
        .iter()
        .map(|t| {
            let topic = listener.topic::<PointCloud2>(t, &cloud_qos(2))?;
            listener
                .node()
                .create_subscription::<PointCloud2>(&topic, Some(cloud_qos(2)))
                .map_err(|e| anyhow!("subscription {t}: {e}"))
        })
        .collect::<anyhow::Result<_>>()?;
    let start = Instant::now();
    while sink.subscription_counts().contains(&0) {
        if start.elapsed() > DISCOVERY {
            bail!("DDS: not matched after {DISCOVERY:?}: {:?}", sink.subscription_counts());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    eprintln!("dds: matched after {:?} on domain {} (loopback only)", start.elapsed(), o.domain);
    // Let the subscriber side finish matching too (its reader learns of the writer separately).
    std::thread::sleep(Duration::from_millis(500));

    let mut cases = Vec::new();
    let mut seq = 0u64;
    for (index, (&n, sub)) in SIZES.iter().zip(&subs).enumerate() {
        let case = measure(
            o,
            "DDS (RustDDS, loopback, reliable keep-last 2)",
            &mut sink,
            index,
            n,
            &mut seq,
            std::thread::yield_now,
            |h, _| {
                match sub.take().map_err(|e| anyhow!("take: {e}"))? {
                    Some((m, _)) if m.header.stamp == h.stamp => {
                        if m.width as usize != n {
                            bail!("DDS: {} points arrived, {n} sent", m.width);
                        }
                        Ok(Some(m.data.len()))
                    }
                    // An older one (e.g. a resend): not ours, keep polling.
                    _ => Ok(None),
                }
            },
        )?;
        eprintln!("dds: {n} points done");
        cases.push(case);
    }
    drop(subs);
    drop(sink);
    Ok(cases)
}

// ---------------------------------------------------------------------------------------------
// iceoryx2

fn bench_iox2(o: &Opts) -> anyhow::Result<Vec<Case>> {
    let prefix = format!("densepcr_bench_{}", std::process::id());
    let mut sink = Iox2Clouds::new(&prefix, &SIZES)?;
    let node =
        NodeBuilder::new().create::<ipc::Service>().map_err(|e| anyhow!("iceoryx2 node: {e:?}"))?;
    let mut services = Vec::new();
    let mut subs = Vec::new();
    for &n in &SIZES {
        let name = ServiceName::new(&service_name(&prefix, n))
            .map_err(|e| anyhow!("service name: {e:?}"))?;
        let service = node
            .service_builder(&name)
            .publish_subscribe::<[f32]>()
            .user_header::<CloudHeader>()
            .open()
            .map_err(|e| anyhow!("open {name}: {e}"))?;
        subs.push(
            service.subscriber_builder().create().map_err(|e| anyhow!("subscriber {name}: {e}"))?,
        );
        services.push(service);
    }
    // Connects the subscribers to the publishers.
    if !sink.active() {
        bail!("iceoryx2: the subscribers are not connected");
    }

    let mut cases = Vec::new();
    let mut seq = 0u64;
    for (index, (&n, sub)) in SIZES.iter().zip(&subs).enumerate() {
        let case = measure(
            o,
            "iceoryx2 0.10 (shared memory)",
            &mut sink,
            index,
            n,
            &mut seq,
            std::hint::spin_loop,
            |_, seq| match sub.receive().map_err(|e| anyhow!("receive: {e}"))? {
                Some(s) if s.user_header().sequence == seq => {
                    if s.payload().len() != 3 * n || s.user_header().point_count as usize != n {
                        bail!("iceoryx2: {} floats arrived, {} sent", s.payload().len(), 3 * n);
                    }
                    Ok(Some(std::mem::size_of_val(s.payload())))
                }
                _ => Ok(None),
            },
        )?;
        eprintln!("iox2: {n} points done");
        cases.push(case);
    }
    drop(subs);
    drop(services);
    drop(node);
    drop(sink);
    let _ = remove_stale_nodes();
    Ok(cases)
}

// ---------------------------------------------------------------------------------------------
// Camera + listener for the real node (scripts/bench-node)

fn camera(o: &Opts) -> anyhow::Result<()> {
    use densepcr_bags::{Bag, Payload};
    use densepcr_msgs::sensor_msgs::Image;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, Mutex};

    let bag_path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../bags/samples/sample.mcap");
    let bag = Bag::open(&bag_path).with_context(|| format!("opening {}", bag_path.display()))?;
    let topic = bag.topic("/camera/image_raw").context("no /camera/image_raw in the sample bag")?;
    let mut images: Vec<Image> = Vec::new();
    for item in bag.payloads(Some(&[topic])) {
        if let (_, Payload::Image(m)) = item.map_err(|e| anyhow!("reading the bag: {e}"))? {
            images.push(m);
        }
    }
    if images.is_empty() {
        bail!("no images in {}", bag_path.display());
    }
    if let Some((w, h)) = o.size {
        for m in &mut images {
            let rgb = densepcr_msgs::pixels::image_to_rgb(m, u64::MAX)
                .map_err(|e| anyhow!("sample frame: {e}"))?;
            let big = image::imageops::resize(&rgb, w, h, image::imageops::FilterType::Triangle);
            m.width = w;
            m.height = h;
            m.encoding = "rgb8".into();
            m.step = w * 3;
            m.data = big.into_raw();
        }
    }

    let cam = dds_context(o.domain, "densepcr_bench_camera")?;
    let listener = dds_context(o.domain, "densepcr_bench_listener")?;
    let publisher = cam.publisher::<Image>("/image", &cloud_qos(5))?;
    let detector = (o.detections > 0)
        .then(|| cam.publisher::<Detection2DArray>("/detections", &cloud_qos(5)))
        .transpose()?;
    let subs: Vec<(usize, Subscription<PointCloud2>)> = SIZES
        .iter()
        .map(|&n| {
            let t = format!("/densepcr/points_{n}");
            let topic = listener.topic::<PointCloud2>(&t, &cloud_qos(5))?;
            let sub = listener
                .node()
                .create_subscription::<PointCloud2>(&topic, Some(cloud_qos(5)))
                .map_err(|e| anyhow!("subscription {t}: {e}"))?;
            Ok((n, sub))
        })
        .collect::<anyhow::Result<_>>()?;
    let start = Instant::now();
    loop {
        let cam_ok = publisher.get_subscription_count(&cam.node()) > 0
            && detector.as_ref().is_none_or(|d| d.get_subscription_count(&cam.node()) > 0);
        let listen_ok = subs.iter().all(|(_, s)| s.get_publisher_count(&listener.node()) > 0);
        if cam_ok && listen_ok {
            break;
        }
        if start.elapsed() > Duration::from_secs(60) {
            bail!(
                "camera: the node is not there on domain {} (image matched: {cam_ok}, clouds matched: {listen_ok})",
                o.domain
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    eprintln!(
        "camera: matched the node after {:?} on domain {} (loopback only)",
        start.elapsed(),
        o.domain
    );
    // The node's lazy check sees the listener.
    std::thread::sleep(Duration::from_secs(1));

    // (level points, stamp ns, arrival)
    let arrivals: Arc<Mutex<Vec<(usize, i64, Instant)>>> = Arc::default();
    let stop = Arc::new(AtomicBool::new(false));
    let objects = o.detections.max(1);
    let collector = {
        let (arrivals, stop) = (arrivals.clone(), stop.clone());
        std::thread::Builder::new().name("listener".into()).spawn(
            move || -> anyhow::Result<()> {
                while !stop.load(Ordering::Relaxed) {
                    let mut any = false;
                    for (_, sub) in &subs {
                        while let Some((c, _)) = sub.take().map_err(|e| anyhow!("take: {e}"))? {
                            let at = Instant::now();
                            any = true;
                            let ns = i64::from(c.header.stamp.sec) * 1_000_000_000
                                + i64::from(c.header.stamp.nanosec);
                            arrivals.lock().map_err(|_| anyhow!("poisoned"))?.push((
                                (c.width * c.height) as usize / objects,
                                ns,
                                at,
                            ));
                        }
                    }
                    if !any {
                        // Sleeping, not spinning: the node under test needs both cores.
                        std::thread::sleep(Duration::from_micros(500));
                    }
                }
                Ok(())
            },
        )?
    };

    // The node's resident memory over the run (`--node-pid`), sampled twice a second.
    let rss: Arc<Mutex<Vec<(f64, u64)>>> = Arc::default();
    let t0 = Instant::now();
    let sampler = o.node_pid.map(|pid| {
        let (rss, stop) = (rss.clone(), stop.clone());
        std::thread::spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                if let Some(kib) = vm_kib(pid, "VmRSS") {
                    rss.lock().expect("rss").push((t0.elapsed().as_secs_f64(), kib));
                }
                std::thread::sleep(Duration::from_millis(500));
            }
        })
    });
    let total = o.warmup_frames + o.frames;
    let period = Duration::from_secs_f64(1.0 / o.rate);
    let mut sent: Vec<(i64, Instant)> = Vec::with_capacity(total);
    let (mut rejected_sent, mut blocked) = (0u64, 0u64);
    for i in 0..total {
        let due = t0 + period * i as u32;
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        let mut m = images[i % images.len()].clone();
        if o.bad && i % 10 != 9 {
            // A reliable writer full of 6 MB frames blocks, then times out, as it would for a
            // real camera: counted, not fatal.
            match publisher.publish(bad_frame(i, m)) {
                Ok(()) => rejected_sent += 1,
                Err(_) => blocked += 1,
            }
            continue;
        }
        // Wall-clock stamps, as a live camera sends: `shm-echo` and /diagnostics measure
        // now − stamp, and each frame's stamp is unique at any rate.
        m.header.stamp = Time::now();
        let ns = i64::from(m.header.stamp.sec) * 1_000_000_000 + i64::from(m.header.stamp.nanosec);
        if let Some(d) = &detector {
            d.publish(grid_detections(&m, o.detections)).context("publishing detections")?;
        }
        let at = Instant::now();
        match publisher.publish(m) {
            Ok(()) => {}
            // Under the flood the camera's own reliable writer backs up (see above).
            Err(_) if o.bad => {
                blocked += 1;
                continue;
            }
            Err(e) => bail!("publishing a frame: {e}"),
        }
        if i >= o.warmup_frames {
            sent.push((ns, at));
        }
    }
    let play = t0.elapsed();
    // The last frames' levels.
    let give_up = Instant::now() + Duration::from_secs(10);
    while Instant::now() < give_up {
        let last = sent.last().map(|s| s.0);
        if arrivals
            .lock()
            .map_err(|_| anyhow!("poisoned"))?
            .iter()
            .any(|a| Some(a.1) == last && a.0 == SIZES[2])
        {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(500));
    stop.store(true, Ordering::Relaxed);
    collector.join().map_err(|_| anyhow!("the listener panicked"))??;
    if let Some(s) = sampler {
        s.join().map_err(|_| anyhow!("the sampler panicked"))?;
    }
    let arrivals = std::mem::take(&mut *arrivals.lock().map_err(|_| anyhow!("poisoned"))?);
    let rss = std::mem::take(&mut *rss.lock().map_err(|_| anyhow!("poisoned"))?);
    if o.bad {
        println!(
            "{rejected_sent} inputs to reject sent (oversized, too short, unknown encoding, bad step, 8000×8000 claimed), {blocked} more not accepted by the camera's reliable writer (full, timed out), a valid frame every tenth."
        );
        println!();
    }
    if let Some(w) = o.window {
        print_windows(w, t0, &sent, &arrivals, &rss);
    }

    let with = if o.detections > 0 {
        format!(", {} detections a frame (every level holds all of them)", o.detections)
    } else {
        String::new()
    };
    println!(
        "Node image → level latency{with}, {}, camera at {:.1} Hz ({} frames after {} warm-up, played in {:.1} s), \
         load average {}; latency = arrival at the listener − publish by the camera, DDS on loopback.",
        now_utc(),
        o.rate,
        sent.len(),
        o.warmup_frames,
        play.as_secs_f64(),
        loadavg()
    );
    println!();
    println!("| input rate | level | clouds out | missing | p50 | p99 | max |");
    println!("|---:|---:|---:|---:|---:|---:|---:|");
    for &n in &SIZES {
        let mut lat: Vec<f64> = sent
            .iter()
            .filter_map(|(ns, at)| {
                arrivals
                    .iter()
                    .find(|a| a.0 == n && a.1 == *ns)
                    .map(|a| a.2.duration_since(*at).as_secs_f64() * 1e6)
            })
            .collect();
        lat.sort_by(f64::total_cmp);
        println!(
            "| {:.0} Hz | {n} | {}/{} | {} | {} | {} | {} |",
            o.rate,
            lat.len(),
            sent.len(),
            sent.len() - lat.len(),
            fmt_us(pct(&lat, 50.0)),
            fmt_us(pct(&lat, 99.0)),
            fmt_us(lat.last().copied().unwrap_or(f64::NAN))
        );
    }
    drop(publisher);
    Ok(())
}

// ---------------------------------------------------------------------------------------------

fn main() -> anyhow::Result<()> {
    let o = parse_args()?;
    if o.camera {
        return camera(&o);
    }
    let started = now_utc();
    let load_before = loadavg();
    let mut cases = Vec::new();
    if o.dds {
        cases.extend(bench_dds(&o)?);
    }
    if o.iox2 {
        cases.extend(bench_iox2(&o)?);
    }
    println!(
        "Transport latency, {started}, {} × {}, load average {load_before} before / {} after; \
         {} timed samples per case after {} warm-up, {:.1} ms apart, one in flight.",
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0),
        cpu_model(),
        loadavg(),
        o.samples,
        o.warmup,
        o.gap.as_secs_f64() * 1e3
    );
    println!();
    println!(
        "| transport | points | payload | p50 | p99 | min | max | mean | `level()` call p50 | lost |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for c in &mut cases {
        c.delivery.sort_by(f64::total_cmp);
        c.call.sort_by(f64::total_cmp);
        let d = &c.delivery;
        let mean = if d.is_empty() { f64::NAN } else { d.iter().sum::<f64>() / d.len() as f64 };
        println!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            c.transport,
            c.points,
            fmt_bytes(c.wire_bytes),
            fmt_us(pct(d, 50.0)),
            fmt_us(pct(d, 99.0)),
            fmt_us(d.first().copied().unwrap_or(f64::NAN)),
            fmt_us(d.last().copied().unwrap_or(f64::NAN)),
            fmt_us(mean),
            fmt_us(pct(&c.call, 50.0)),
            c.lost
        );
    }
    Ok(())
}
