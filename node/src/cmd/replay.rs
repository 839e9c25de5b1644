//! `densepcr replay IN.mcap --out OUT.mcap [--ros-args …]`: the node's pipeline offline, no
//! DDS. Reads every `Image`/`CompressedImage` of one topic, reconstructs each through the node's
//! own input path and parameters (`roi`, `levels`, `transform`, `frame_id`, `max_pixels`,
//! `max_message_bytes`, `checkpoint`, the namespace and remaps), and writes a bag with the input
//! images and the `PointCloud2` levels on the topics the node would publish
//! (`/densepcr/points_<n>` by default, stamps from the images).
//!
//! With `-p input:=detections` it also reads the bag's `vision_msgs/Detection2DArray` topic
//! (the node's `detections` topic, else the first of that type), pairs each image with its
//! detections by stamp as the node does (`sync_slop`, `sync_queue`), and writes the clouds of
//! every object with their `id` field and the `~/detections_3d` boxes.
//!
//! Deterministic: log times come from the input bag, the model runs on the CPU, so the same
//! input and checkpoint give the same bytes (tested across runs and thread counts).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context as _, bail};
use clap::Args;
use densepcr_bags::qos::Qos;
use densepcr_bags::write::Compression;
use densepcr_bags::{Bag, Kind, Payload, WriterOptions};
use densepcr_msgs::vision_msgs::Detection2DArray;

use densepcr_node::camera::{CameraInputs, CloudFrameMode, Depth, place_frame};
use densepcr_node::diagnostics::PlacementStats;
use densepcr_node::input::{InputImage, InputSettings, prepare, prepare_detections};
use densepcr_node::launch::Launch;
use densepcr_node::mcap_sink::McapRecorder;
use densepcr_node::params::InputMode;
use densepcr_node::pipeline::{Frame, Level, Pipeline, Sink};
use densepcr_node::sync::{SyncOptions, Synchronizer};

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// Input bag (`.mcap` or rosbag2 directory).
    pub input: PathBuf,
    /// Output bag (`.mcap`).
    #[arg(long)]
    pub out: PathBuf,
    /// Image topic (default: the first Image/CompressedImage topic in the bag).
    #[arg(long)]
    pub topic: Option<String>,
    /// With `-p input:=detections`: the Detection2DArray topic (default: the node's
    /// `detections` topic if the bag has it, else the bag's first Detection2DArray topic).
    #[arg(long)]
    pub detections_topic: Option<String>,
    /// Model checkpoint (default: the shipped model, models/densepcr-sh3d.safetensors).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Also write, per frame, the image with every placed cloud's finest published level
    /// projected onto it and the boxes they were fitted to (`frame_NNNNNN.png`), with
    /// `-p cloud_frame:=camera`.
    #[arg(long, value_name = "DIR")]
    pub overlay: Option<PathBuf>,
    /// Chunk compression of the output: zstd, lz4 or none.
    #[arg(long, default_value = "zstd")]
    pub compression: Compression,
    #[command(flatten)]
    pub limits: super::bag::ReadLimits,
    /// The node's ROS arguments, last on the line as rcl takes them: `--ros-args -p roi:=[…]
    /// -p levels:=[1024] -p transform:=[…] -p frame_id:=… --params-file F -r __ns:=/robot`.
    /// The frames are processed as `densepcr node` with these arguments would process them.
    #[arg(long = "ros-args", num_args = 0.., allow_hyphen_values = true, value_name = "ARGS")]
    pub ros_args: Option<Vec<String>>,
}

/// What a replay did.
#[derive(Debug, Clone, Default)]
pub struct ReplayReport {
    pub frames: u64,
    pub skipped: u64,
    /// Detections mode: objects reconstructed, and images or arrays left without a partner.
    pub objects: u64,
    pub unpaired: u64,
    pub total: Duration,
    pub model: Duration,
    /// `cloud_frame:=camera`: objects placed by distance source, frames not placed.
    pub placement: Option<PlacementStats>,
}

/// `--overlay`: the folder, and the finest published level of the frame being processed
/// (points and ids), as [`Capture`] took it from the pipeline.
struct Overlay {
    dir: PathBuf,
    points: Captured,
}

type Captured = Arc<Mutex<(Vec<[f32; 3]>, Option<Vec<u32>>)>>;

/// A sink that keeps one level's points for the overlay.
struct Capture {
    level: usize,
    points: Captured,
}

impl Sink for Capture {
    fn name(&self) -> &str {
        "overlay"
    }
    fn level(&mut self, level: &Level<'_>) -> anyhow::Result<()> {
        if level.size == self.level {
            *self.points.lock().unwrap_or_else(|e| e.into_inner()) =
                (level.points.to_vec(), level.ids.map(<[u32]>::to_vec));
        }
        Ok(())
    }
}

/// `cloud_frame:=camera` in a replay: the bag's `CameraInfo` (the node's `camera_info` topic,
/// else the bag's first) and depth (the node's `depth` topic after remaps) topics, fed in log
/// order, and the counts.
struct ReplayCamera {
    info: Option<usize>,
    depth: Option<usize>,
    inputs: CameraInputs,
    counts: PlacementStats,
    warned: bool,
    /// `--overlay`.
    overlay: Option<Overlay>,
}

impl ReplayCamera {
    fn find(bag: &Bag, launch: &Launch, image_topic: usize) -> Self {
        let named = |t: &str, k: Kind| bag.topic(t).filter(|&i| bag.topics[i].kind == Some(k));
        let info = named(&launch.topic("camera_info"), Kind::CameraInfo)
            .or_else(|| bag.topics.iter().position(|t| t.kind == Some(Kind::CameraInfo)));
        let depth = named(&launch.topic("depth"), Kind::Image).filter(|&i| i != image_topic);
        match info {
            Some(i) => {
                tracing::info!("cloud_frame:=camera: calibration from {}", bag.topics[i].name)
            }
            None => tracing::warn!(
                "cloud_frame:=camera: the bag has no CameraInfo topic; clouds stay in the object frame"
            ),
        }
        match depth {
            Some(i) => tracing::info!("cloud_frame:=camera: depth from {}", bag.topics[i].name),
            None => tracing::info!(
                "cloud_frame:=camera: no depth topic {} in the bag (remap `depth` to use one); \
                 distances from object_size",
                launch.topic("depth")
            ),
        }
        Self {
            info,
            depth,
            inputs: CameraInputs::default(),
            counts: PlacementStats::default(),
            warned: false,
            overlay: None,
        }
    }

    fn place(&mut self, frame: &mut Frame, launch: &Launch) {
        let p = &launch.params;
        let slop = (p.sync_slop_secs * 1e9).round() as u64;
        if let Err(e) = place_frame(frame, &self.inputs, &p.sizes, slop, &mut self.counts)
            && !self.warned
        {
            tracing::warn!("frame {}: clouds stay in the object frame: {e}", frame.sequence);
            self.warned = true;
        }
    }
}

pub fn run(args: ReplayArgs) -> anyhow::Result<ExitCode> {
    let report = replay(&args)?;
    let secs = report.total.as_secs_f64();
    let objects =
        if report.objects > 0 { format!(", {} objects", report.objects) } else { String::new() };
    println!(
        "replayed {} frames{objects} ({} skipped) into {} in {secs:.2} s: {:.2} frames/s, {:.0}% outside the model",
        report.frames,
        report.skipped,
        args.out.display(),
        report.frames as f64 / secs.max(1e-9),
        100.0 * (1.0 - report.model.as_secs_f64() / secs.max(1e-9))
    );
    if let Some(p) = &report.placement {
        let by = |m: &std::collections::BTreeMap<&str, u64>| {
            m.iter().map(|(k, n)| format!("{n} {k}")).collect::<Vec<_>>().join(", ")
        };
        println!(
            "camera frame: objects placed by {}; frames left in the object frame: {}",
            if p.placed.is_empty() { "nothing".into() } else { by(&p.placed) },
            if p.not_placed.is_empty() { "none".into() } else { by(&p.not_placed) }
        );
    }
    Ok(ExitCode::SUCCESS)
}

pub fn replay(args: &ReplayArgs) -> anyhow::Result<ReplayReport> {
    let start = Instant::now();
    let bag = super::bag::open_bag(&args.input, args.limits)?;
    for f in &bag.files {
        if let Some(stop) = &f.stop {
            tracing::warn!(
                "{}: damaged at byte {} ({}); replaying what is before it",
                f.name,
                stop.offset,
                stop.reason
            );
        }
    }
    let launch = Launch::from_ros_args(args.ros_args.as_deref().unwrap_or_default())?;
    let topic = image_topic(&bag, args, &launch)?;
    let topic_name = bag.topics[topic].name.clone();
    let input_qos = bag.topics[topic].qos.clone().unwrap_or_default();
    let (mut pipeline, settings) = launch.pipeline(args.checkpoint.clone())?;
    // Every level gets a topic, as the node's recorder gives it; only `levels` get clouds.
    let level_topics: Vec<String> =
        pipeline.level_sizes().iter().map(|&n| launch.cloud_topic(n)).collect();
    let options = WriterOptions { compression: args.compression, ..WriterOptions::default() };
    let recorder = McapRecorder::create(&args.out, options, &level_topics, Qos::reliable(5))?;
    pipeline.add_sink(recorder.sink());
    let overlay = match &args.overlay {
        Some(dir) => {
            if launch.params.cloud_frame != CloudFrameMode::Camera {
                bail!("--overlay draws placed clouds: it needs --ros-args -p cloud_frame:=camera");
            }
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            let last = launch.params.levels.iter().max().copied().unwrap_or(0);
            let o = Overlay { dir: dir.clone(), points: Default::default() };
            pipeline.add_sink(Box::new(Capture { level: last, points: o.points.clone() }));
            Some(o)
        }
        None => None,
    };
    let detections = match launch.params.input {
        InputMode::Detections => {
            recorder.set_boxes_topic(&launch.private_topic("detections_3d"));
            Some(detections_topic(&bag, args, &launch)?)
        }
        InputMode::Centre | InputMode::Roi => None,
    };
    let mut camera = (launch.params.cloud_frame == CloudFrameMode::Camera)
        .then(|| ReplayCamera::find(&bag, &launch, topic));
    if let Some(c) = &mut camera {
        c.overlay = overlay;
    }
    let camera_topics = camera.iter().flat_map(|c| c.info.into_iter().chain(c.depth));
    let topics: Vec<usize> =
        std::iter::once(topic).chain(detections).chain(camera_topics).collect();
    let mut r = Replayer {
        pipeline,
        settings,
        launch: &launch,
        report: ReplayReport::default(),
        camera,
        pairing: Synchronizer::new(SyncOptions {
            slop_ns: (launch.params.sync_slop_secs * 1e9).round() as u64,
            queue: launch.params.sync_queue,
        }),
    };
    for item in bag.payloads(Some(&topics)) {
        let (m, payload) = match item {
            Ok(x) => x,
            Err(e) => {
                tracing::warn!("skipping a frame: {e}");
                r.report.skipped += 1;
                continue;
            }
        };
        recorder.set_log_time(Some(m.log_time));
        let t = &bag.topics[m.topic];
        let qos = t.qos.clone().unwrap_or_default();
        if let Some(c) = &mut r.camera
            && (Some(m.topic) == c.info || Some(m.topic) == c.depth)
        {
            match payload {
                Payload::CameraInfo(info) => {
                    recorder.record_input(&t.name, &info, &qos)?;
                    c.inputs.set_info(info);
                }
                Payload::Image(img) => {
                    recorder.record_input(&t.name, &img, &qos)?;
                    match Depth::from_image(&img) {
                        Ok(d) => c.inputs.push_depth(d),
                        Err(e) => tracing::warn!("depth at log time {}: {e}", m.log_time),
                    }
                }
                _ => {}
            }
            continue;
        }
        let msg = match payload {
            Payload::Image(img) => {
                recorder.record_input(&topic_name, &img, &input_qos)?;
                InputImage::Raw(img)
            }
            Payload::CompressedImage(img) => {
                recorder.record_input(&topic_name, &img, &input_qos)?;
                InputImage::Compressed(img)
            }
            Payload::Detection2DArray(d) => {
                recorder.record_input(&t.name, &d, &qos)?;
                let pairs = r.pairing.push_b(d.header.stamp.as_nanos(), d);
                r.pairs(pairs, m.log_time)?;
                continue;
            }
            _ => continue,
        };
        if detections.is_some() {
            let pairs = r.pairing.push_a(msg.header().stamp.as_nanos(), msg);
            r.pairs(pairs, m.log_time)?;
        } else {
            r.single(&msg, m.log_time)?;
        }
    }
    let Replayer { pipeline, mut report, camera, pairing, .. } = r;
    if let Some(c) = &camera {
        report.placement = Some(c.counts.clone());
    }
    if detections.is_some() {
        let c = pairing.counts();
        let (a, b) = pairing.pending();
        report.unpaired =
            c.unpaired.iter().chain(&c.late).chain(&c.dropped).sum::<u64>() + (a + b) as u64;
    }
    if let Some((name, n)) = pipeline.sink_errors.iter().find(|(_, n)| *n > 0) {
        bail!("{n} levels could not be written to the {name} sink");
    }
    recorder.finish()?;
    report.total = start.elapsed();
    if report.skipped > 0 {
        eprintln!("densepcr replay: {} bad frames skipped (see warnings)", report.skipped);
    }
    if report.unpaired > 0 {
        eprintln!(
            "densepcr replay: {} images or detection arrays without a partner of the same stamp (sync_slop {} s)",
            report.unpaired, launch.params.sync_slop_secs
        );
    }
    Ok(report)
}

/// The bag topic of the images: `--topic`, else the node's input topic if the bag has it, else
/// (when no remap names one) the bag's first image topic that is not the depth topic.
fn image_topic(bag: &Bag, args: &ReplayArgs, launch: &Launch) -> anyhow::Result<usize> {
    let node_input = launch.topic("image");
    let node_compressed = launch.topic("image/compressed");
    let remapped = node_input != format!("{}/image", launch.namespace.trim_end_matches('/'));
    let wanted = args.topic.clone().or_else(|| {
        [&node_input, &node_compressed]
            .into_iter()
            .find(|t| bag.topic(t).is_some())
            .cloned()
            .or_else(|| remapped.then(|| node_input.clone()))
    });
    match &wanted {
        Some(t) => {
            let i = bag
                .topic(t)
                .with_context(|| format!("no topic {t} in {}", args.input.display()))?;
            if !bag.topics[i].kind.is_some_and(|k| k.is_image()) {
                bail!(
                    "topic {t} is {}, not sensor_msgs/msg/Image or CompressedImage",
                    bag.topics[i].type_name
                );
            }
            Ok(i)
        }
        None => bag
            .topics
            .iter()
            .position(|t| t.kind.is_some_and(|k| k.is_image()) && t.name != launch.topic("depth"))
            .with_context(|| {
                format!("no Image or CompressedImage topic in {}", args.input.display())
            }),
    }
}

/// The replay's state from frame to frame: the pipeline with its sinks, the input settings,
/// the detections pairing and the camera inputs.
struct Replayer<'a> {
    pipeline: Pipeline,
    settings: InputSettings,
    launch: &'a Launch,
    report: ReplayReport,
    camera: Option<ReplayCamera>,
    pairing: Synchronizer<InputImage, Detection2DArray>,
}

impl Replayer<'_> {
    /// A single-object frame (`input:=centre` or `roi`).
    fn single(&mut self, msg: &InputImage, log_time: u64) -> anyhow::Result<()> {
        match prepare(msg, self.report.frames, &self.settings) {
            Ok(p) => self.frame(p.frame, msg),
            Err(e) => {
                tracing::warn!("skipping frame at log time {log_time} ({}): {e}", e.reason());
                self.report.skipped += 1;
                Ok(())
            }
        }
    }

    /// Crops and reconstructs each image the pairing completed with its detections.
    fn pairs(
        &mut self,
        pairs: Vec<(InputImage, Detection2DArray)>,
        log_time: u64,
    ) -> anyhow::Result<()> {
        let choose = &self.launch.params.detections;
        for (image, dets) in pairs {
            match prepare_detections(&image, &dets, self.report.frames, &self.settings, choose) {
                Ok(p) => self.frame(p.frame, &image)?,
                Err(e) => {
                    tracing::warn!("skipping frame at log time {log_time} ({}): {e}", e.reason());
                    self.report.skipped += 1;
                }
            }
        }
        Ok(())
    }

    /// Places (with `cloud_frame:=camera`) and reconstructs one frame, and draws its overlay.
    fn frame(&mut self, mut frame: Frame, image: &InputImage) -> anyhow::Result<()> {
        if let Some(c) = &mut self.camera {
            c.place(&mut frame, self.launch);
        }
        let t = Instant::now();
        self.pipeline.process(&frame)?;
        self.report.model += t.elapsed();
        let overlay = self.camera.as_ref().and_then(|c| c.overlay.as_ref());
        if let (Some(o), Some(fp)) = (overlay, &frame.placement) {
            let mut rgb = image.decode(self.launch.params.max_pixels)?;
            let (points, ids) =
                std::mem::take(&mut *o.points.lock().unwrap_or_else(|e| e.into_inner()));
            let boxes: Vec<_> = frame.regions.iter().map(|r| r.0).collect();
            densepcr_node::overlay::draw(&mut rgb, &fp.camera, &points, ids.as_deref(), &boxes);
            let path = o.dir.join(format!("frame_{:06}.png", frame.sequence));
            rgb.save(&path).with_context(|| format!("writing {}", path.display()))?;
        }
        self.report.frames += 1;
        self.report.objects += frame.objects.as_ref().map_or(0, |o| o.ids.len() as u64);
        Ok(())
    }
}

/// The bag topic of the detections: `--detections-topic`, else the node's `detections` topic,
/// else the bag's first `Detection2DArray` topic.
fn detections_topic(bag: &Bag, args: &ReplayArgs, launch: &Launch) -> anyhow::Result<usize> {
    let is_detections = |i: usize| bag.topics[i].kind == Some(Kind::Detection2DArray);
    if let Some(t) = &args.detections_topic {
        let i =
            bag.topic(t).with_context(|| format!("no topic {t} in {}", args.input.display()))?;
        if !is_detections(i) {
            bail!("topic {t} is {}, not vision_msgs/msg/Detection2DArray", bag.topics[i].type_name);
        }
        return Ok(i);
    }
    if let Some(i) = bag.topic(&launch.topic("detections")).filter(|&i| is_detections(i)) {
        return Ok(i);
    }
    (0..bag.topics.len()).find(|&i| is_detections(i)).with_context(|| {
        format!(
            "input:=detections, but {} has no vision_msgs/msg/Detection2DArray topic",
            args.input.display()
        )
    })
}
