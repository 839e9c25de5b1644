//! `densepcr bag info|check|recover|play|record`: rosbag2-compatible MCAP tools
//! (densepcr-bags), with play and record over DDS through the node's adapters.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context as _, anyhow, bail};
use clap::{Args, Subcommand};
use densepcr_bags::distro::Distro;
use densepcr_bags::qos::{self as bag_qos, Qos};
use densepcr_bags::repair::{Severity, check, recover_bag};
use densepcr_bags::write::Compression;
use densepcr_bags::{Bag, BagMessage, BagWriter, Kind, Payload, WriterOptions};
use densepcr_msgs::RosMessage;
use densepcr_msgs::builtin_interfaces::Time;
use densepcr_msgs::diagnostic_msgs::DiagnosticArray;
use densepcr_msgs::rosgraph_msgs::Clock;
use densepcr_msgs::sensor_msgs::{CameraInfo, CompressedImage, Image, PointCloud2};
use densepcr_msgs::vision_msgs::{Detection2DArray, Detection3DArray};
use ros2_client::qos::{Durability, History, Liveliness, Reliability, WhenFull};
use ros2_client::{Publisher, QosProfile, Subscription};

use densepcr_node::dds::DdsContext;

/// How much one bag record may make the reader hold: a bag is input, and a damaged or hostile
/// one must not be able to claim gigabytes.
#[derive(Debug, Clone, Copy, Args)]
pub struct ReadLimits {
    /// Largest record or decompressed chunk accepted, in bytes (bigger ones end the readable
    /// part of the file, as damage does).
    #[arg(long, default_value_t = 1 << 30, value_name = "BYTES")]
    pub max_record_bytes: u64,
}

impl ReadLimits {
    pub fn options(self) -> densepcr_bags::read::ReadOptions {
        densepcr_bags::read::ReadOptions {
            max_record_bytes: self.max_record_bytes,
            ..Default::default()
        }
    }
}

/// Opens a bag with the reader limits the user gave.
pub fn open_bag(path: &std::path::Path, limits: ReadLimits) -> anyhow::Result<Bag> {
    Bag::open_with(path, limits.options()).with_context(|| format!("opening {}", path.display()))
}

#[derive(Debug, Subcommand)]
pub enum BagCommand {
    /// Summarise a bag like `ros2 bag info`: duration, start/end, size, compression, topics.
    Info {
        /// A `.mcap` file or a rosbag2 bag directory.
        bag: PathBuf,
        #[command(flatten)]
        limits: ReadLimits,
    },
    /// Validate a bag against the rosbag2 MCAP profile and, with --distro, against what that
    /// distro's `ros2 bag info` and `ros2 bag play` require; exit status 1 if it has errors.
    Check {
        bag: PathBuf,
        /// Also check the rules of these distros' rosbag2 (humble, jazzy; repeat or separate
        /// with commas).
        #[arg(long, value_delimiter = ',')]
        distro: Vec<Distro>,
        /// Also print warnings (departures from what rosbag2 itself writes).
        #[arg(long)]
        warnings: bool,
        #[command(flatten)]
        limits: ReadLimits,
    },
    /// Rewrite a damaged bag (e.g. from a killed recorder) into a valid one (`ros2 bag reindex`).
    Recover {
        input: PathBuf,
        output: PathBuf,
        /// Chunk compression of the output: zstd, lz4 or none.
        #[arg(long, default_value = "zstd")]
        compression: Compression,
        #[command(flatten)]
        limits: ReadLimits,
    },
    /// Publish a bag over DDS with its recorded QoS and timing.
    Play(PlayArgs),
    /// Record live DDS topics of densepcr's types into a bag.
    Record(RecordArgs),
}

#[derive(Debug, Args)]
pub struct PlayArgs {
    pub bag: PathBuf,
    /// Only these topics (default: every topic of a type densepcr knows).
    #[arg(long, num_args = 1..)]
    pub topics: Vec<String>,
    /// Playback rate: 2 plays twice as fast.
    #[arg(long, default_value_t = 1.0)]
    pub rate: f64,
    /// Start again at the end, until Ctrl-C.
    #[arg(long = "loop")]
    pub repeat: bool,
    /// Publish rosgraph_msgs/Clock on /clock (40 Hz and with every message), for use_sim_time.
    #[arg(long)]
    pub clock: bool,
    /// Seconds to wait after creating the publishers, so subscribers can match first.
    #[arg(long, default_value_t = 1.0)]
    pub delay: f64,
    /// Keep DDS on loopback (as ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST does).
    #[arg(long)]
    pub localhost_only: bool,
    #[command(flatten)]
    pub limits: ReadLimits,
}

#[derive(Debug, Args)]
pub struct RecordArgs {
    /// Output `.mcap` file (or a rosbag2 directory with --dir).
    #[arg(short = 'o', long)]
    pub output: PathBuf,
    /// Topics as `NAME` or `NAME:TYPE` (`/camera/image_raw:sensor_msgs/msg/Image`). Without a
    /// type it is guessed from the name: *compressed* → CompressedImage, *points* → PointCloud2,
    /// *camera_info* → CameraInfo, *diagnostics* → DiagnosticArray, /clock → Clock, else Image.
    #[arg(required = true)]
    pub topics: Vec<String>,
    /// Write a rosbag2 bag directory (OUT/OUT_0.mcap + metadata.yaml) instead of one file.
    #[arg(long)]
    pub dir: bool,
    /// Subscribe reliable (default best effort, which matches every publisher).
    #[arg(long)]
    pub reliable: bool,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Stop after this many messages in all.
    #[arg(long)]
    pub max_messages: Option<u64>,
    #[arg(long, default_value = "zstd")]
    pub compression: Compression,
    /// Target uncompressed chunk size in bytes (a crash loses at most the open chunk).
    #[arg(long, default_value_t = 1 << 20)]
    pub chunk_size: u64,
    #[arg(long)]
    pub localhost_only: bool,
}

pub fn run(cmd: BagCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        BagCommand::Info { bag, limits } => {
            let b = open_bag(&bag, limits)?;
            print!("{}", densepcr_bags::info::render(&b));
            Ok(ExitCode::SUCCESS)
        }
        BagCommand::Check { bag, distro, warnings, limits } => {
            let b = open_bag(&bag, limits)?;
            let mut findings = check(&b);
            for d in distro {
                findings.extend(densepcr_bags::distro::check(&b, d));
            }
            let errors = findings.iter().filter(|f| f.severity == Severity::Error).count();
            for f in &findings {
                match f.severity {
                    Severity::Error => println!("error: {}", f.what),
                    Severity::Warning if warnings => println!("warning: {}", f.what),
                    Severity::Warning => {}
                }
            }
            let warns = findings.len() - errors;
            println!(
                "{}: {errors} errors, {warns} warnings, {} messages",
                bag.display(),
                b.message_count()
            );
            Ok(if errors == 0 { ExitCode::SUCCESS } else { ExitCode::FAILURE })
        }
        BagCommand::Recover { input, output, compression, limits } => {
            let r = recover_bag(
                &open_bag(&input, limits)?,
                &output,
                WriterOptions { compression, ..WriterOptions::default() },
            )
            .with_context(|| format!("recovering {}", input.display()))?;
            for s in &r.stops {
                println!("damage: reading stopped at byte {}: {}", s.offset, s.reason);
            }
            for p in &r.problems {
                println!("problem: {p}");
            }
            let lost = match r.lost {
                Some(n) => n.to_string(),
                None => format!(
                    "unknown (the input records no message count; {} bytes after the last readable record)",
                    r.unread_tail_bytes
                ),
            };
            println!(
                "saved {} messages ({} from cut chunks), lost {lost}, {} on undefined channels → {}",
                r.saved,
                r.from_cut_chunks,
                r.orphans,
                output.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        BagCommand::Play(args) => play(&args),
        BagCommand::Record(args) => record(&args),
    }
}

/// The recorded QoS as a ros2-client profile (the first offered profile; rosbag2 does the same
/// when all publishers agreed). Unknown/system-default policies keep ros2-client's defaults.
pub fn to_qos_profile(q: Option<&Qos>) -> QosProfile {
    let mut p = QosProfile::publisher_default()
        .reliability(Reliability::Reliable { when_full: WhenFull::DEFAULT })
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 10 });
    let Some(q) = q else { return p };
    match q.reliability {
        bag_qos::Reliability::BestEffort => p = p.reliability(Reliability::BestEffort),
        bag_qos::Reliability::Reliable => {
            p = p.reliability(Reliability::Reliable { when_full: WhenFull::DEFAULT })
        }
        _ => {}
    }
    match q.durability {
        bag_qos::Durability::TransientLocal => p = p.durability(Durability::TransientLocal),
        bag_qos::Durability::Volatile => p = p.durability(Durability::Volatile),
        _ => {}
    }
    match q.history {
        bag_qos::History::KeepAll => p = p.history(History::KeepAll),
        bag_qos::History::KeepLast if q.depth > 0 => {
            p = p.history(History::KeepLast {
                depth: usize::try_from(q.depth).unwrap_or(usize::MAX),
            })
        }
        _ => {}
    }
    let finite = |d: bag_qos::Duration| d.is_finite_nonzero().then(|| d.as_std());
    p = p
        .deadline(finite(q.deadline))
        .lifespan(finite(q.lifespan))
        .liveliness_lease(finite(q.liveliness_lease_duration));
    if q.liveliness == bag_qos::Liveliness::ManualByTopic {
        p = p.liveliness(Liveliness::ManualByTopic);
    }
    p
}

/// A publisher of any of our types.
enum AnyPublisher {
    Image(Publisher<Image>),
    CompressedImage(Publisher<CompressedImage>),
    PointCloud2(Publisher<PointCloud2>),
    CameraInfo(Publisher<CameraInfo>),
    DiagnosticArray(Publisher<DiagnosticArray>),
    Clock(Publisher<Clock>),
    Detection2DArray(Publisher<Detection2DArray>),
    Detection3DArray(Publisher<Detection3DArray>),
}

fn publisher<M: RosMessage + 'static>(
    ctx: &DdsContext,
    topic: &str,
    qos: &QosProfile,
) -> anyhow::Result<Publisher<M>> {
    let t = ctx.topic::<M>(topic, qos)?;
    ctx.node()
        .create_publisher::<M>(&t, Some(qos.clone()))
        .map_err(|e| anyhow!("publisher {topic}: {e}"))
}

impl AnyPublisher {
    fn new(ctx: &DdsContext, kind: Kind, topic: &str, qos: &QosProfile) -> anyhow::Result<Self> {
        Ok(match kind {
            Kind::Image => Self::Image(publisher(ctx, topic, qos)?),
            Kind::CompressedImage => Self::CompressedImage(publisher(ctx, topic, qos)?),
            Kind::PointCloud2 => Self::PointCloud2(publisher(ctx, topic, qos)?),
            Kind::CameraInfo => Self::CameraInfo(publisher(ctx, topic, qos)?),
            Kind::DiagnosticArray => Self::DiagnosticArray(publisher(ctx, topic, qos)?),
            Kind::Clock => Self::Clock(publisher(ctx, topic, qos)?),
            Kind::Detection2DArray => Self::Detection2DArray(publisher(ctx, topic, qos)?),
            Kind::Detection3DArray => Self::Detection3DArray(publisher(ctx, topic, qos)?),
        })
    }

    fn publish(&self, p: Payload) -> anyhow::Result<()> {
        // The error carries the whole message back; keep only its description.
        let r = match (self, p) {
            (Self::Image(x), Payload::Image(m)) => x.publish(m).map_err(|e| e.to_string()),
            (Self::CompressedImage(x), Payload::CompressedImage(m)) => {
                x.publish(m).map_err(|e| e.to_string())
            }
            (Self::PointCloud2(x), Payload::PointCloud2(m)) => {
                x.publish(m).map_err(|e| e.to_string())
            }
            (Self::CameraInfo(x), Payload::CameraInfo(m)) => {
                x.publish(m).map_err(|e| e.to_string())
            }
            (Self::DiagnosticArray(x), Payload::DiagnosticArray(m)) => {
                x.publish(m).map_err(|e| e.to_string())
            }
            (Self::Clock(x), Payload::Clock(m)) => x.publish(m).map_err(|e| e.to_string()),
            (Self::Detection2DArray(x), Payload::Detection2DArray(m)) => {
                x.publish(m).map_err(|e| e.to_string())
            }
            (Self::Detection3DArray(x), Payload::Detection3DArray(m)) => {
                x.publish(m).map_err(|e| e.to_string())
            }
            (_, p) => Err(format!("{:?} payload on a publisher of another type", p.kind())),
        };
        r.map_err(|e| anyhow!(e))
    }
}

fn ctrl_c() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    if let Err(e) = ctrlc::set_handler(move || s.store(true, Ordering::SeqCst)) {
        tracing::warn!("no Ctrl-C handler: {e}");
    }
    stop
}

fn play(args: &PlayArgs) -> anyhow::Result<ExitCode> {
    if !(args.rate.is_finite() && args.rate > 0.0) {
        bail!("--rate must be a positive number");
    }
    let bag = open_bag(&args.bag, args.limits)?;
    let ctx = DdsContext::from_env(args.localhost_only)?;
    let mut pubs: Vec<Option<AnyPublisher>> = Vec::with_capacity(bag.topics.len());
    let mut selected = Vec::new();
    for (i, t) in bag.topics.iter().enumerate() {
        let wanted = args.topics.is_empty() || args.topics.contains(&t.name);
        let p = match (wanted, t.kind) {
            (true, Some(kind)) => {
                let qos = to_qos_profile(t.qos.as_ref().ok().and_then(|q| q.first()));
                selected.push(i);
                Some(AnyPublisher::new(&ctx, kind, &t.name, &qos)?)
            }
            (true, None) => {
                eprintln!(
                    "densepcr bag play: skipping {} ({}: not a type densepcr publishes)",
                    t.name, t.type_name
                );
                None
            }
            (false, _) => None,
        };
        pubs.push(p);
    }
    for n in &args.topics {
        if bag.topic(n).is_none() {
            eprintln!("densepcr bag play: no topic {n} in the bag");
        }
    }
    if selected.is_empty() {
        bail!("nothing to play");
    }
    let clock = if args.clock {
        let qos = QosProfile::publisher_default()
            .reliability(Reliability::BestEffort)
            .history(History::KeepLast { depth: 1 });
        Some(publisher::<Clock>(&ctx, "/clock", &qos)?)
    } else {
        None
    };
    let stop = ctrl_c();
    std::thread::sleep(Duration::from_secs_f64(args.delay.max(0.0)));
    let mut published = 0u64;
    'outer: while let Some((t0, _)) = bag.time_range() {
        let wall0 = Instant::now();
        let mut next_clock = Instant::now();
        for item in bag.payloads(Some(&selected)) {
            let (m, payload) = match item {
                Ok(x) => x,
                Err(e) => {
                    tracing::warn!("skipping: {e}");
                    continue;
                }
            };
            let due = wall0 + Duration::from_secs_f64((m.log_time - t0) as f64 / 1e9 / args.rate);
            loop {
                if stop.load(Ordering::SeqCst) {
                    break 'outer;
                }
                let now = Instant::now();
                if let Some(c) = &clock
                    && now >= next_clock
                {
                    let sim =
                        t0 + (now.duration_since(wall0).as_secs_f64() * args.rate * 1e9) as u64;
                    let _ = c.publish(Clock {
                        clock: Time::from_nanos(
                            i64::try_from(sim.min(m.log_time)).unwrap_or(i64::MAX),
                        ),
                    });
                    next_clock = now + Duration::from_millis(25);
                }
                if now >= due {
                    break;
                }
                let wake = if clock.is_some() { due.min(next_clock) } else { due };
                std::thread::sleep(
                    wake.saturating_duration_since(now).min(Duration::from_millis(50)),
                );
            }
            if let Some(c) = &clock {
                let _ = c.publish(Clock {
                    clock: Time::from_nanos(i64::try_from(m.log_time).unwrap_or(i64::MAX)),
                });
            }
            if let Some(p) = pubs.get(m.topic).and_then(Option::as_ref) {
                if let Err(e) = p.publish(payload) {
                    tracing::warn!("{}: {e:#}", bag.topics[m.topic].name);
                } else {
                    published += 1;
                }
            }
        }
        if !args.repeat {
            break;
        }
    }
    // Give reliable writers a moment to deliver before the participant leaves.
    std::thread::sleep(Duration::from_millis(300));
    println!("published {published} messages from {}", args.bag.display());
    Ok(ExitCode::SUCCESS)
}

/// `NAME` or `NAME:TYPE` → (name, kind).
pub fn parse_topic(spec: &str) -> anyhow::Result<(String, Kind)> {
    // A type has a '/' after the ':'; a topic name has no ':'.
    if let Some((name, ty)) = spec.split_once(':') {
        let kind =
            Kind::from_type_name(ty).ok_or_else(|| anyhow!("{ty}: not a type densepcr records"))?;
        return Ok((name.to_owned(), kind));
    }
    let l = spec.to_ascii_lowercase();
    let kind = if l.contains("compressed") {
        Kind::CompressedImage
    } else if l.contains("points") || l.contains("cloud") {
        Kind::PointCloud2
    } else if l.contains("camera_info") {
        Kind::CameraInfo
    } else if l.contains("diagnostics") {
        Kind::DiagnosticArray
    } else if l == "/clock" || l == "clock" {
        Kind::Clock
    } else {
        Kind::Image
    };
    Ok((spec.to_owned(), kind))
}

enum AnySubscription {
    Image(Subscription<Image>),
    CompressedImage(Subscription<CompressedImage>),
    PointCloud2(Subscription<PointCloud2>),
    CameraInfo(Subscription<CameraInfo>),
    DiagnosticArray(Subscription<DiagnosticArray>),
    Clock(Subscription<Clock>),
    Detection2DArray(Subscription<Detection2DArray>),
    Detection3DArray(Subscription<Detection3DArray>),
}

fn subscription<M: RosMessage + 'static>(
    ctx: &DdsContext,
    topic: &str,
    qos: &QosProfile,
) -> anyhow::Result<Subscription<M>> {
    let t = ctx.topic::<M>(topic, qos)?;
    ctx.node()
        .create_subscription::<M>(&t, Some(qos.clone()))
        .map_err(|e| anyhow!("subscription {topic}: {e}"))
}

fn take_into<M: BagMessage + 'static>(
    s: &Subscription<M>,
    w: &mut BagWriter,
    id: densepcr_bags::write::TopicId,
) -> anyhow::Result<u64> {
    let mut n = 0;
    while let Some((msg, _info)) = s.take().map_err(|e| anyhow!("{e}"))? {
        let now = Time::now();
        w.write(id, &msg, u64::try_from(now.as_nanos()).unwrap_or(0))?;
        n += 1;
    }
    Ok(n)
}

fn record(args: &RecordArgs) -> anyhow::Result<ExitCode> {
    let specs: Vec<(String, Kind)> =
        args.topics.iter().map(|s| parse_topic(s)).collect::<anyhow::Result<_>>()?;
    let options = WriterOptions {
        compression: args.compression,
        chunk_size: args.chunk_size,
        ..WriterOptions::default()
    };
    let mut w = if args.dir {
        BagWriter::create_dir(&args.output, options)?
    } else {
        BagWriter::create(&args.output, options)?
    };
    let ctx = DdsContext::from_env(args.localhost_only)?;
    let (reliability, offered) = if args.reliable {
        (Reliability::Reliable { when_full: WhenFull::DEFAULT }, Qos::reliable(10))
    } else {
        (Reliability::BestEffort, Qos::sensor_data())
    };
    let qos = QosProfile::subscription_default()
        .reliability(reliability)
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 10 });
    let mut subs = Vec::new();
    for (name, kind) in &specs {
        let resolved = ctx.resolve(name)?.to_string();
        let id = w.add_topic(&resolved, *kind, &[offered])?;
        let s = match kind {
            Kind::Image => AnySubscription::Image(subscription(&ctx, name, &qos)?),
            Kind::CompressedImage => {
                AnySubscription::CompressedImage(subscription(&ctx, name, &qos)?)
            }
            Kind::PointCloud2 => AnySubscription::PointCloud2(subscription(&ctx, name, &qos)?),
            Kind::CameraInfo => AnySubscription::CameraInfo(subscription(&ctx, name, &qos)?),
            Kind::DiagnosticArray => {
                AnySubscription::DiagnosticArray(subscription(&ctx, name, &qos)?)
            }
            Kind::Clock => AnySubscription::Clock(subscription(&ctx, name, &qos)?),
            Kind::Detection2DArray => {
                AnySubscription::Detection2DArray(subscription(&ctx, name, &qos)?)
            }
            Kind::Detection3DArray => {
                AnySubscription::Detection3DArray(subscription(&ctx, name, &qos)?)
            }
        };
        eprintln!("densepcr bag record: {resolved} ({})", kind.type_name());
        subs.push((s, id));
    }
    let stop = ctrl_c();
    let start = Instant::now();
    let mut last_flush = Instant::now();
    let mut total = 0u64;
    while !stop.load(Ordering::SeqCst) {
        for (s, id) in &subs {
            total += match s {
                AnySubscription::Image(s) => take_into(s, &mut w, *id)?,
                AnySubscription::CompressedImage(s) => take_into(s, &mut w, *id)?,
                AnySubscription::PointCloud2(s) => take_into(s, &mut w, *id)?,
                AnySubscription::CameraInfo(s) => take_into(s, &mut w, *id)?,
                AnySubscription::DiagnosticArray(s) => take_into(s, &mut w, *id)?,
                AnySubscription::Clock(s) => take_into(s, &mut w, *id)?,
                AnySubscription::Detection2DArray(s) => take_into(s, &mut w, *id)?,
                AnySubscription::Detection3DArray(s) => take_into(s, &mut w, *id)?,
            };
        }
        // A slow topic must not sit in memory: at most a second of it is lost on a crash.
        if last_flush.elapsed() >= Duration::from_secs(1) {
            w.flush()?;
            last_flush = Instant::now();
        }
        if args.duration.is_some_and(|d| start.elapsed().as_secs_f64() >= d)
            || args.max_messages.is_some_and(|m| total >= m)
        {
            break;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let summary = w.finish()?;
    println!(
        "recorded {} messages into {} ({} bytes)",
        summary.messages,
        summary.path.display(),
        summary.bytes
    );
    Ok(ExitCode::SUCCESS)
}
