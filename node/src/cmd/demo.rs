//! `densepcr demo`: the whole product once, on loopback, on the shipped model and sample bag.
//!
//! Three DDS participants in this process, as three separate ROS programs would be: a player
//! publishing the bag's camera topic, the node (the same [`RunningNode`] as `densepcr node`,
//! recording into `demo-out.mcap` and logging to Rerun), and a listener subscribing every level
//! as an ordinary ROS consumer does. Latency is arrival at the listener − publish by the player.
//!
//! `--detections` plays a bag with a `vision_msgs/Detection2DArray` topic beside the camera
//! (by default the shipped `bags/samples/sample-detections.mcap`: three objects per frame),
//! and runs the node with `input:=detections`: every object of a frame in one batch.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result, bail};
use clap::Args;
use densepcr_bags::{Bag, Payload};
use densepcr_model::metrics::percentile;
use densepcr_msgs::cloud::points_from_point_cloud2;
use densepcr_msgs::sensor_msgs::{CompressedImage, Image, PointCloud2};
use densepcr_msgs::vision_msgs::Detection2DArray;
use densepcr_node::dds::{DdsContext, DdsOptions, cloud_qos};
use densepcr_node::input::{InputImage, InputSettings, prepare, prepare_detections};
use densepcr_node::params::{ImageReliability, InputMode, NodeParams, Transport};
use densepcr_node::ros_node::{NodeConfig, RunningNode, resolve_checkpoint};
use ros2_client::{Publisher, Subscription};

/// A shipped sample bag (in the working directory's checkout, or this build's).
fn shipped(name: &str) -> Option<PathBuf> {
    let rel = Path::new("bags/samples").join(name);
    let here = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(&rel);
    [rel, here].into_iter().find(|p| p.exists())
}

#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Output directory (demo-out.mcap, demo.rrd, preview.png).
    #[arg(long, default_value = "densepcr-demo")]
    pub out: PathBuf,
    /// Input bag (default: the shipped sample bag, bags/samples/sample.mcap; with
    /// --detections, bags/samples/sample-detections.mcap).
    #[arg(long)]
    pub bag: Option<PathBuf>,
    /// Detections mode: also play the bag's vision_msgs/Detection2DArray topic and run the node
    /// with `-p input:=detections` (every detected object reconstructed, one batch per frame).
    #[arg(long)]
    pub detections: bool,
    /// Image topic of the bag (default: /camera/image_raw if present, else the first image topic).
    #[arg(long)]
    pub topic: Option<String>,
    /// Model checkpoint (default: the shipped model, models/densepcr-sh3d.safetensors).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Playback rate: 2 plays twice as fast as recorded.
    #[arg(long, default_value_t = 1.0)]
    pub rate: f64,
    /// Play at the recorded timing only, even if the node falls behind (frames it drops are
    /// then reported as missing). By default the player waits for each frame's finest level
    /// before the next, so a slow machine still reconstructs every frame.
    #[arg(long)]
    pub no_wait: bool,
    /// Also stream to a Rerun viewer started now (needs `rerun` on PATH); demo.rrd is written
    /// either way.
    #[arg(long)]
    pub spawn: bool,
    /// Publish the bag's own header stamps (as `ros2 bag play` does) instead of stamping each
    /// frame with the time it is sent, as a live camera would. Latency since the stamp is then
    /// meaningless in /diagnostics and Rerun.
    #[arg(long)]
    pub keep_stamps: bool,
    /// Give up on a frame's clouds after this many seconds.
    #[arg(long, default_value_t = 20.0)]
    pub frame_timeout: f64,
}

/// DDS domain of the demo: `ROS_DOMAIN_ID` if set, else one derived from the process id, so two
/// demos (or a demo beside a robot's graph on domain 0) do not see each other.
fn demo_domain() -> Result<u16> {
    match std::env::var("ROS_DOMAIN_ID") {
        Ok(v) if !v.trim().is_empty() => {
            v.trim().parse::<u16>().with_context(|| format!("ROS_DOMAIN_ID={v:?} is not a number"))
        }
        _ => Ok(120 + (std::process::id() % 100) as u16),
    }
}

enum AnyImagePublisher {
    Raw(Publisher<Image>),
    Compressed(Publisher<CompressedImage>),
}

struct Arrival {
    /// Wall time of arrival at the listener, and the cloud.
    at: Instant,
    /// Points per object: the level.
    points: usize,
    stamp_ns: i64,
}

fn stamp_ns(t: &densepcr_msgs::builtin_interfaces::Time) -> i64 {
    i64::from(t.sec) * 1_000_000_000 + i64::from(t.nanosec)
}

/// The frames to play: one image topic of the input bag, and with `--detections` its
/// Detection2DArray topic.
struct Input {
    bag_path: PathBuf,
    topic_name: String,
    /// (log time, message) in bag order, images and detections interleaved.
    frames: Vec<(u64, Payload)>,
    compressed: bool,
    detections_topic: Option<String>,
}

impl Input {
    /// Camera frames (the detections are not counted).
    fn images(&self) -> usize {
        self.frames.iter().filter(|f| !matches!(f.1, Payload::Detection2DArray(_))).count()
    }

    fn load(args: &DemoArgs) -> Result<Self> {
        let name = if args.detections { "sample-detections.mcap" } else { "sample.mcap" };
        let bag_path = match (&args.bag, shipped(name)) {
            (Some(p), _) => p.clone(),
            (None, Some(p)) => p,
            (None, None) => bail!("no shipped sample bag (bags/samples/{name}); pass --bag FILE"),
        };
        let bag =
            Bag::open(&bag_path).with_context(|| format!("opening {}", bag_path.display()))?;
        let topic = match &args.topic {
            Some(t) => {
                bag.topic(t).with_context(|| format!("no topic {t} in {}", bag_path.display()))?
            }
            None => bag
                .topic("/camera/image_raw")
                .filter(|&i| bag.topics[i].kind.is_some_and(|k| k.is_image()))
                .or_else(|| bag.topics.iter().position(|t| t.kind.is_some_and(|k| k.is_image())))
                .with_context(|| {
                    format!("no Image or CompressedImage topic in {}", bag_path.display())
                })?,
        };
        let topic_name = bag.topics[topic].name.clone();
        let detections = match args.detections {
            false => None,
            true => Some(
                (0..bag.topics.len())
                    .find(|&i| bag.topics[i].kind == Some(densepcr_bags::Kind::Detection2DArray))
                    .with_context(|| {
                        format!("--detections: no Detection2DArray topic in {}", bag_path.display())
                    })?,
            ),
        };
        let topics: Vec<usize> = std::iter::once(topic).chain(detections).collect();
        let mut frames: Vec<(u64, Payload)> = Vec::new();
        for item in bag.payloads(Some(&topics)) {
            let (m, p) = item.with_context(|| format!("reading {}", bag_path.display()))?;
            frames.push((m.log_time, p));
        }
        let Some(compressed) = frames.iter().find_map(|f| match f.1 {
            Payload::Image(_) => Some(false),
            Payload::CompressedImage(_) => Some(true),
            _ => None,
        }) else {
            bail!("{topic_name} in {} has no messages", bag_path.display());
        };
        let detections_topic = detections.map(|i| bag.topics[i].name.clone());
        Ok(Self { bag_path, topic_name, frames, compressed, detections_topic })
    }
}

/// Where the demo writes.
struct Outputs {
    bag: PathBuf,
    rrd: PathBuf,
    preview: PathBuf,
}

/// The node, as `densepcr node --ros-args -r image:=<topic> -p image_reliability:=reliable …`,
/// with the input settings it frames images by.
fn start_node(
    args: &DemoArgs,
    input: &Input,
    checkpoint: &Path,
    out: &Outputs,
    dds: DdsOptions,
) -> Result<(RunningNode, InputSettings)> {
    let params = NodeParams {
        checkpoint: checkpoint.display().to_string(),
        image_transport: if input.compressed { Transport::Compressed } else { Transport::Raw },
        image_reliability: ImageReliability::Reliable,
        record: out.bag.display().to_string(),
        rerun: if cfg!(feature = "rerun") {
            format!("save:{}", out.rrd.display())
        } else {
            String::new()
        },
        iceoryx2_prefix: format!("densepcr_demo_{}", std::process::id()),
        lazy: false,
        input: if input.detections_topic.is_some() {
            InputMode::Detections
        } else {
            InputMode::Centre
        },
        ..NodeParams::default()
    };
    let remap_from = if input.compressed { "/image/compressed" } else { "/image" }.to_owned();
    let remap_to = input.topic_name.clone();
    let detections_to = input.detections_topic.clone().unwrap_or_else(|| "/detections".into());
    let settings = InputSettings::from_params(&params);
    let mut cfg = NodeConfig::new(dds, params);
    cfg.remap = Arc::new(move |n: &str| match n {
        _ if n == remap_from => remap_to.clone(),
        "/detections" => detections_to.clone(),
        _ => n.to_owned(),
    });
    #[cfg(feature = "rerun")]
    if args.spawn {
        match densepcr_node::rerun_sink::RerunSink::new(
            &densepcr_node::rerun_sink::RerunTarget::Spawn,
            Default::default(),
        ) {
            Ok(v) => cfg.extra_sinks.push(Box::new(v)),
            Err(e) => eprintln!("densepcr demo: no live viewer: {e}"),
        }
    }
    #[cfg(not(feature = "rerun"))]
    if args.spawn {
        eprintln!("densepcr demo: built without the `rerun` feature; --spawn ignored");
    }
    Ok((RunningNode::start(cfg).context("starting the node")?, settings))
}

/// An ordinary ROS consumer of every level; once discovery is done, it collects arrivals on
/// its own thread.
struct Listener {
    ctx: DdsContext,
    /// The subscriptions, with each one's level size, until [`Listener::collect`] hands them
    /// to the thread.
    subs: Vec<(Subscription<PointCloud2>, usize)>,
    arrivals: Arc<Mutex<Vec<Arrival>>>,
    /// The newest cloud of each point count.
    last_clouds: Arc<Mutex<BTreeMap<usize, PointCloud2>>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Listener {
    fn new(dds: DdsOptions, topics: &[String], sizes: &[usize]) -> Result<Self> {
        let ctx = DdsContext::new(dds)?;
        let subs = topics
            .iter()
            .zip(sizes)
            .map(|(t, &n)| {
                let topic = ctx.topic::<PointCloud2>(t, &cloud_qos(5))?;
                let sub =
                    ctx.node().create_subscription::<PointCloud2>(&topic, Some(cloud_qos(5)))?;
                Ok((sub, n))
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            ctx,
            subs,
            arrivals: Arc::default(),
            last_clouds: Arc::default(),
            stop: Arc::default(),
            thread: None,
        })
    }

    fn all_matched(&self) -> bool {
        let node = self.ctx.node();
        self.subs.iter().all(|s| s.0.get_publisher_count(&node) > 0)
    }

    /// Starts the thread that takes every cloud as it arrives.
    fn collect(&mut self) -> Result<()> {
        let subs = std::mem::take(&mut self.subs);
        let (arrivals, last_clouds, stop) =
            (self.arrivals.clone(), self.last_clouds.clone(), self.stop.clone());
        self.thread =
            Some(std::thread::Builder::new().name("listener".into()).spawn(move || {
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    let mut any = false;
                    for (sub, points) in &subs {
                        let points = *points;
                        while let Ok(Some((c, _))) = sub.take() {
                            let at = Instant::now();
                            any = true;
                            lock(&arrivals).push(Arrival {
                                at,
                                points,
                                stamp_ns: stamp_ns(&c.header.stamp),
                            });
                            lock(&last_clouds).insert(points, c);
                        }
                    }
                    if !any {
                        std::thread::sleep(Duration::from_micros(500));
                    }
                }
                drop(subs);
            })?);
        Ok(())
    }

    fn has(&self, stamp: i64, points: usize) -> bool {
        lock(&self.arrivals).iter().any(|a| a.stamp_ns == stamp && a.points == points)
    }

    fn count(&self) -> usize {
        lock(&self.arrivals).len()
    }

    /// Stops the thread: every arrival, and the newest cloud of each point count.
    fn finish(mut self) -> Result<(Vec<Arrival>, BTreeMap<usize, PointCloud2>)> {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if self.thread.take().is_some_and(|t| t.join().is_err()) {
            bail!("the listener thread panicked");
        }
        drop(self.ctx);
        Ok((
            std::mem::take(&mut *lock(&self.arrivals)),
            std::mem::take(&mut *lock(&self.last_clouds)),
        ))
    }
}

/// A camera driver's reliable publisher of the bag's topic.
struct Player {
    ctx: DdsContext,
    publisher: AnyImagePublisher,
    detections: Option<Publisher<Detection2DArray>>,
    /// The stamp each bag stamp was given when sent, so an image and its detections, which
    /// share a stamp in the bag, share the new one too.
    restamped: Mutex<BTreeMap<i64, densepcr_msgs::builtin_interfaces::Time>>,
    /// Bag stamps whose detections went out already (each is sent once: a second array of one
    /// stamp would be late for the node's pairing).
    sent_detections: Mutex<std::collections::BTreeSet<i64>>,
}

impl Player {
    fn new(dds: DdsOptions, input: &Input) -> Result<Self> {
        let ctx = DdsContext::new(dds)?;
        let qos = cloud_qos(5);
        let publisher = if input.compressed {
            AnyImagePublisher::Compressed(
                ctx.publisher::<CompressedImage>(&input.topic_name, &qos)?,
            )
        } else {
            AnyImagePublisher::Raw(ctx.publisher::<Image>(&input.topic_name, &qos)?)
        };
        let detections = match &input.detections_topic {
            Some(t) => Some(ctx.publisher::<Detection2DArray>(t, &qos)?),
            None => None,
        };
        Ok(Self {
            ctx,
            publisher,
            detections,
            restamped: Mutex::default(),
            sent_detections: Mutex::default(),
        })
    }

    fn matched(&self) -> bool {
        let node = self.ctx.node();
        let subscribers = match &self.publisher {
            AnyImagePublisher::Raw(p) => p.get_subscription_count(&node),
            AnyImagePublisher::Compressed(p) => p.get_subscription_count(&node),
        };
        let detections =
            self.detections.as_ref().is_none_or(|p| p.get_subscription_count(&node) > 0);
        subscribers > 0 && detections
    }

    /// Publishes one frame, stamped now unless `keep_stamp`; returns its stamp (`None` for the
    /// detections, which go out with their image's new stamp).
    fn publish(&self, payload: &Payload, keep_stamp: bool) -> Result<Option<i64>> {
        let mut payload = payload.clone();
        let is_detections = matches!(payload, Payload::Detection2DArray(_));
        let header = match &mut payload {
            Payload::Image(m) => &mut m.header,
            Payload::CompressedImage(m) => &mut m.header,
            Payload::Detection2DArray(m) => &mut m.header,
            _ => return Ok(None),
        };
        let original = stamp_ns(&header.stamp);
        if is_detections && !lock(&self.sent_detections).insert(original) {
            return Ok(None);
        }
        if !keep_stamp {
            header.stamp = *lock(&self.restamped)
                .entry(original)
                .or_insert_with(densepcr_msgs::builtin_interfaces::Time::now);
        }
        let stamp = stamp_ns(&header.stamp);
        if let Payload::Detection2DArray(mut m) = payload {
            let p = self.detections.as_ref().context("detections without a publisher")?;
            for d in &mut m.detections {
                d.header.stamp = m.header.stamp;
            }
            p.publish(m).map_err(|e| anyhow::anyhow!("publishing detections: {e}"))?;
            return Ok(None);
        }
        let r = match (&self.publisher, payload) {
            (AnyImagePublisher::Raw(p), Payload::Image(m)) => {
                p.publish(m).map_err(|e| e.to_string())
            }
            (AnyImagePublisher::Compressed(p), Payload::CompressedImage(m)) => {
                p.publish(m).map_err(|e| e.to_string())
            }
            _ => Err("mixed image types on one topic".to_owned()),
        };
        r.map_err(|e| anyhow::anyhow!("publishing a frame: {e}"))?;
        Ok(Some(stamp))
    }
}

/// Waits until the node sees the player and the listener sees every level.
fn discover(player: &Player, listener: &Listener) -> Result<()> {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let (player_matched, listener_matched) = (player.matched(), listener.all_matched());
        if player_matched && listener_matched {
            return Ok(());
        }
        if Instant::now() > deadline {
            bail!(
                "DDS discovery on loopback did not complete in 20 s (player matched: {player_matched}, listener matched: {listener_matched})"
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Plays the frames at the recorded timing × rate (waiting for each frame's finest level unless
/// `--no-wait`): the stamp and send time of every frame sent.
fn play(
    args: &DemoArgs,
    input: &Input,
    player: &Player,
    listener: &Listener,
    levels: usize,
    finest: usize,
) -> Result<Vec<(i64, Instant)>> {
    let t0_log = input.frames[0].0;
    let t0 = Instant::now();
    let mut sent: Vec<(i64, Instant)> = Vec::new();
    let bar = indicatif::ProgressBar::new(input.frames.len() as u64).with_style(
        indicatif::ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} frames {elapsed}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_prefix("densepcr demo");
    let images = input.frames.iter().filter(|f| !matches!(f.1, Payload::Detection2DArray(_)));
    bar.set_length(images.count() as u64);
    for (log_time, payload) in &input.frames {
        let due =
            t0 + Duration::from_secs_f64(log_time.saturating_sub(t0_log) as f64 / 1e9 / args.rate);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        let at = Instant::now();
        let Some(stamp) = player.publish(payload, args.keep_stamps)? else { continue };
        // The detections of this image may come after it in the bag: send them before waiting.
        if input.detections_topic.is_some() {
            let next = input.frames.iter().skip_while(|f| !std::ptr::eq(&f.1, payload)).nth(1);
            if let Some((_, d @ Payload::Detection2DArray(_))) = next {
                player.publish(d, args.keep_stamps)?;
            }
        }
        sent.push((stamp, at));
        if !args.no_wait {
            let give_up = Instant::now() + Duration::from_secs_f64(args.frame_timeout);
            while Instant::now() < give_up && !listener.has(stamp, finest) {
                std::thread::sleep(Duration::from_millis(2));
            }
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    // Let the last frame's levels arrive.
    let give_up = Instant::now() + Duration::from_secs_f64(args.frame_timeout);
    while Instant::now() < give_up && listener.count() < sent.len() * levels {
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(200));
    Ok(sent)
}

/// One row per level: (points, clouds arrived, latency p50, p99), and what never arrived.
type Rows = Vec<(usize, usize, Option<f64>, Option<f64>)>;

fn latencies(
    sizes: &[usize],
    sent: &[(i64, Instant)],
    arrivals: &[Arrival],
) -> (Rows, Vec<String>) {
    let mut rows = Vec::new();
    let mut missing = Vec::new();
    for &n in sizes {
        let mut lat: Vec<f64> = Vec::new();
        for (stamp, at) in sent {
            match arrivals.iter().find(|a| a.points == n && a.stamp_ns == *stamp) {
                Some(a) => lat.push(a.at.duration_since(*at).as_secs_f64() * 1e3),
                None => missing.push(format!(
                    "points_{n} of the frame stamped {}.{:09}",
                    stamp / 1_000_000_000,
                    stamp % 1_000_000_000
                )),
            }
        }
        rows.push((n, lat.len(), percentile(&lat, 50.0), percentile(&lat, 99.0)));
    }
    (rows, missing)
}

/// The last frame's crop (through the node's own input path) beside every level it got; in
/// the detections mode, its first object's.
fn write_preview(
    input: &Input,
    settings: &InputSettings,
    sizes: &[usize],
    last: &BTreeMap<usize, PointCloud2>,
    png: &Path,
) -> Result<bool> {
    let levels: Vec<Vec<[f32; 3]>> = sizes
        .iter()
        .filter_map(|n| Some((*n, last.get(n)?)))
        .filter_map(|(n, c)| {
            let mut p = points_from_point_cloud2(c).ok()?;
            p.truncate(n);
            (p.len() == n).then_some(p)
        })
        .collect();
    let Some((_, image)) =
        input.frames.iter().rev().find(|f| !matches!(f.1, Payload::Detection2DArray(_)))
    else {
        return Ok(false);
    };
    let msg = match image {
        Payload::Image(m) => InputImage::Raw(m.clone()),
        Payload::CompressedImage(m) => InputImage::Compressed(m.clone()),
        _ => return Ok(false),
    };
    let stamp = msg.header().stamp;
    let detections = input.frames.iter().find_map(|f| match &f.1 {
        Payload::Detection2DArray(d) if d.header.stamp == stamp => Some(d),
        _ => None,
    });
    let crop = match detections {
        None => match prepare(&msg, 0, settings) {
            Ok(p) => p.crop,
            Err(_) => return Ok(false),
        },
        Some(d) => {
            let choose = NodeParams::default().detections;
            let Ok(p) = prepare_detections(&msg, d, 0, settings, &choose) else { return Ok(false) };
            let side = settings.side;
            let first: Vec<u8> =
                p.frame.input.iter().take((side * side * 3) as usize).map(|&v| v as u8).collect();
            match image::RgbImage::from_raw(side, side, first) {
                Some(img) => img,
                None => return Ok(false),
            }
        }
    };
    if levels.len() != sizes.len() {
        return Ok(false);
    }
    super::infer::preview(&crop, &levels)
        .save(png)
        .with_context(|| format!("writing {}", png.display()))?;
    Ok(true)
}

pub fn run(args: &DemoArgs) -> Result<ExitCode> {
    if !(args.rate > 0.0 && args.rate.is_finite()) {
        bail!("--rate must be a positive number, got {}", args.rate);
    }
    let input = Input::load(args)?;
    let checkpoint = resolve_checkpoint(args.checkpoint.clone())?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let out = Outputs {
        bag: args.out.join("demo-out.mcap"),
        rrd: args.out.join("demo.rrd"),
        preview: args.out.join("preview.png"),
    };
    let started = Instant::now();

    let domain = demo_domain()?;
    let dds = |name: &str| {
        DdsOptions::default().domain_id(domain).localhost_only(true).node_name(name).namespace("/")
    };
    eprintln!(
        "densepcr demo: {} frames of {} from {}, DDS domain {domain} on loopback only",
        input.images(),
        input.topic_name,
        input.bag_path.display()
    );
    let (node, settings) = start_node(args, &input, &checkpoint, &out, dds("densepcr"))?;
    // The published levels, by their topics' `points_<n>`.
    let published: Vec<usize> =
        node.cloud_topics.iter().filter_map(|t| t.rsplit("points_").next()?.parse().ok()).collect();
    let mut listener =
        Listener::new(dds("densepcr_demo_listener"), &node.cloud_topics, &published)?;
    let player = Player::new(dds("densepcr_demo_player"), &input)?;
    discover(&player, &listener)?;
    listener.collect()?;

    let sizes: Vec<usize> = lock(&node.stats).levels.iter().map(|l| l.points).collect();
    let finest = sizes.iter().copied().max().unwrap_or(16384);
    let sent = play(args, &input, &player, &listener, sizes.len(), finest)?;
    let (arrivals, last) = listener.finish()?;
    let stats = node.shutdown();
    drop(player);

    let (rows, missing) = latencies(&sizes, &sent, &arrivals);
    let wrote_preview = write_preview(&input, &settings, &sizes, &last, &out.preview)?;

    println!();
    println!("densepcr demo ({:.1} s)", started.elapsed().as_secs_f64());
    println!(
        "  model        {}",
        checkpoint.canonicalize().unwrap_or_else(|_| checkpoint.clone()).display()
    );
    println!(
        "  input        {} ({}{}, {} frames, rate ×{})",
        input.bag_path.display(),
        input.topic_name,
        input.detections_topic.as_ref().map_or_else(String::new, |t| format!(" + {t}")),
        input.images(),
        args.rate
    );
    if let Some(d) = &stats.detections {
        let skipped: u64 = d.skipped.values().sum();
        println!(
            "  objects      {} reconstructed in {} frames (one batch each), {skipped} detections skipped, {} images unpaired",
            d.objects,
            d.frames,
            d.sync.unpaired[0] + d.sync.late[0] + d.sync.dropped[0]
        );
    }
    println!(
        "  frames in    {} published, {} received by the node, {} dropped (newest-frame policy), {} rejected",
        sent.len(),
        stats.frames_in,
        stats.dropped,
        stats.rejected.values().sum::<u64>()
    );
    println!();
    println!("  | level | clouds out | latency p50 | latency p99 |");
    println!("  |---|---|---|---|");
    for (n, got, p50, p99) in &rows {
        let ms = |v: &Option<f64>| v.map_or_else(|| "–".to_owned(), |v| format!("{v:.1} ms"));
        println!("  | {n} | {got}/{} | {} | {} |", sent.len(), ms(p50), ms(p99));
    }
    println!();
    println!(
        "  latency: the listener's arrival time − the player's publish time, over DDS on loopback"
    );
    println!("  wrote        {}", out.bag.display());
    if cfg!(feature = "rerun") {
        println!("  wrote        {}   (open with: rerun {})", out.rrd.display(), out.rrd.display());
    }
    if wrote_preview {
        println!("  wrote        {}", out.preview.display());
    }
    if missing.is_empty() {
        println!("  every level arrived for every frame");
        Ok(ExitCode::SUCCESS)
    } else {
        println!("  MISSING {} clouds:", missing.len());
        for m in missing.iter().take(20) {
            println!("    {m}");
        }
        Ok(ExitCode::FAILURE)
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}
