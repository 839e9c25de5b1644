//! The live node: DDS image input → newest-frame mailbox → inference thread → every sink, plus
//! `/diagnostics` and runtime parameters.
//!
//! Three threads besides RustDDS's own: the receiver decodes and preprocesses each image (so a
//! bad image is rejected and counted even when a newer one would replace it), the inference
//! thread runs the pyramid on the newest frame, and the diagnostics thread publishes the status
//! once a period. Shutdown: set the stop flag; every loop looks at it at least every 100 ms.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result, bail};
use densepcr_model::net::checkpoint::Checkpoint;
use densepcr_msgs::builtin_interfaces::Time;
use densepcr_msgs::diagnostic_msgs::DiagnosticArray;
use densepcr_msgs::sensor_msgs::{CameraInfo, CompressedImage, Image};
use densepcr_msgs::vision_msgs::Detection2DArray;
use ros2_client::{ParameterValue, Publisher};

use crate::camera::{CameraInputs, CloudFrameMode, Depth, place_frame};
use crate::dds::{CloudPublishers, DdsContext, DdsOptions, InputSubscription};
use crate::diagnostics::Stats;
use crate::input::{
    ImagePayload, InputImage, InputSettings, Prepared, Reject, prepare, prepare_detections,
};
use crate::mailbox::{Mailbox, Taken};
use crate::mcap_sink::McapRecorder;
use crate::params::{InputMode, NodeParams, Transport};
use crate::pipeline::{Level, Pipeline, Sink};
use crate::sync::{SyncOptions, Synchronizer};
use densepcr_bags::WriterOptions;
use densepcr_bags::qos::Qos;

/// How often blocked loops look at the stop flag.
const TICK: Duration = Duration::from_millis(100);

/// Images waiting for their detections and detections waiting for their image.
type Pairing = Arc<Mutex<Synchronizer<InputImage, Detection2DArray>>>;

/// Maps a fully qualified topic name to the one to use (`--ros-args -r from:=to`).
pub type Remap = Arc<dyn Fn(&str) -> String + Send + Sync>;

/// Everything the node needs to start.
pub struct NodeConfig {
    pub dds: DdsOptions,
    pub params: NodeParams,
    pub remap: Remap,
    /// Extra sinks (tests, `demo`), run after the built-in ones.
    pub extra_sinks: Vec<Box<dyn Sink>>,
}

impl NodeConfig {
    pub fn new(dds: DdsOptions, params: NodeParams) -> Self {
        Self { dds, params, remap: Arc::new(str::to_owned), extra_sinks: Vec::new() }
    }
}

/// Where the shipped model lives in a checkout.
pub const SHIPPED_MODEL: &str = "models/densepcr-sh3d.safetensors";

/// The shipped model: under the working directory (a checkout), else in the checkout this
/// binary was built from.
pub fn shipped_model() -> Option<PathBuf> {
    let rel = Path::new(SHIPPED_MODEL);
    let built = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel);
    [rel.to_path_buf(), built].into_iter().find(|p| p.exists())
}

/// The checkpoint to load: the given one, else the shipped model.
pub fn resolve_checkpoint(given: Option<PathBuf>) -> Result<PathBuf> {
    match (given, shipped_model()) {
        (Some(p), _) => Ok(p),
        (None, Some(p)) => Ok(p),
        (None, None) => bail!(
            "no shipped model ({SHIPPED_MODEL}) here or in the checkout this binary was built from; pass --checkpoint FILE (the node: -p checkpoint:=FILE)"
        ),
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Counts each level into the diagnostics after the transports have sent it.
struct StatsSink(Arc<Mutex<Stats>>);

impl Sink for StatsSink {
    fn name(&self) -> &str {
        "stats"
    }
    fn active(&self) -> bool {
        false
    }
    fn level(&mut self, level: &Level<'_>) -> Result<()> {
        lock(&self.0).level(level.index, level.header, level.elapsed, &Time::now());
        Ok(())
    }
}

#[cfg(feature = "rerun")]
type SharedRerunSink = Arc<Mutex<crate::rerun_sink::RerunSink>>;
#[cfg(not(feature = "rerun"))]
type SharedRerunSink = ();

/// The Rerun sink is shared with the inference loop, which logs each input image.
#[cfg(feature = "rerun")]
struct SharedRerun(SharedRerunSink);

#[cfg(feature = "rerun")]
impl Sink for SharedRerun {
    fn name(&self) -> &str {
        "rerun"
    }
    fn level(&mut self, level: &Level<'_>) -> Result<()> {
        lock(&self.0).level(level)
    }
}

/// One warning line per reason per interval, with how many were not printed.
struct RateLimited {
    every: Duration,
    last: std::collections::HashMap<&'static str, (Instant, u64)>,
}

impl RateLimited {
    fn new(every: Duration) -> Self {
        Self { every, last: std::collections::HashMap::new() }
    }

    fn warn(&mut self, reason: &'static str, msg: &str) {
        self.say("rejected input", reason, msg);
    }

    fn say(&mut self, what: &str, reason: &'static str, msg: &str) {
        let now = Instant::now();
        match self.last.get_mut(reason) {
            Some((t, suppressed)) if now.duration_since(*t) < self.every => *suppressed += 1,
            Some((t, suppressed)) => {
                tracing::warn!("{what} ({reason}): {msg} [{} more like it not shown]", *suppressed);
                *t = now;
                *suppressed = 0;
            }
            None => {
                tracing::warn!("{what} ({reason}): {msg}");
                self.last.insert(reason, (now, 0));
            }
        }
    }
}

/// A named node thread (an input receiver, inference, diagnostics).
fn spawn_receiver(name: &str, f: impl FnOnce() + Send + 'static) -> Result<JoinHandle<()>> {
    thread::Builder::new()
        .name(name.into())
        .spawn(f)
        .with_context(|| format!("spawning the {name} thread"))
}

/// A running node. Dropping it stops it.
pub struct RunningNode {
    stop: Arc<AtomicBool>,
    mailbox: Arc<Mailbox<Prepared>>,
    threads: Vec<JoinHandle<()>>,
    pub stats: Arc<Mutex<Stats>>,
    pub params: Arc<Mutex<NodeParams>>,
    /// Fully qualified names: input, the cloud topics (coarse to fine), diagnostics.
    pub input_topic: String,
    pub cloud_topics: Vec<String>,
    ctx: Option<Arc<DdsContext>>,
    recorder: Option<McapRecorder>,
}

/// The node's fully qualified topic names, remaps applied.
struct Topics {
    input: String,
    /// (points, name) of each published level, coarse to fine.
    clouds: Vec<(usize, String)>,
    /// Every level's name (the recorder indexes by pyramid level).
    all_levels: Vec<String>,
    diagnostics: String,
    boxes: String,
    detections: String,
    camera_info: String,
    depth: String,
}

impl Topics {
    fn new(ctx: &DdsContext, params: &NodeParams, remap: &Remap, sizes: &[usize]) -> Result<Self> {
        let private = ctx.private_namespace();
        let ns = ctx.options().namespace.trim_end_matches('/').to_owned();
        let fq = |rel: &str| remap(&format!("{ns}/{rel}"));
        let level = |n: usize| remap(&format!("{private}/points_{n}"));
        let publish = params.level_indices(sizes)?;
        Ok(Self {
            input: match params.image_transport {
                Transport::Raw => fq("image"),
                Transport::Compressed => fq("image/compressed"),
            },
            clouds: publish.iter().map(|&i| (sizes[i], level(sizes[i]))).collect(),
            all_levels: sizes.iter().map(|&n| level(n)).collect(),
            diagnostics: remap("/diagnostics"),
            boxes: remap(&format!("{private}/detections_3d")),
            detections: fq("detections"),
            camera_info: fq("camera_info"),
            depth: fq("depth"),
        })
    }
}

/// The node's model: the pipeline (levels and transform set from `params`), the name the
/// diagnostics show, and the side of its input image.
fn load_pipeline(params: &NodeParams) -> Result<(Pipeline, String, u32)> {
    let ck_path = resolve_checkpoint(params.checkpoint_path())?;
    let ck = Checkpoint::load(&ck_path, None)
        .with_context(|| format!("loading the model {}", ck_path.display()))?;
    let model = ck.model().context("building the model")?;
    let name = format!(
        "{} ({})",
        ck.config.name,
        ck_path.file_name().map_or_else(String::new, |f| f.to_string_lossy().into_owned())
    );
    let mut pipeline = Pipeline::new(model);
    params.configure(&mut pipeline)?;
    Ok((pipeline, name, u32::try_from(ck.config.image_side).unwrap_or(u32::MAX)))
}

/// The sinks other than the DDS clouds that hold state the node keeps: the bag and Rerun.
struct Recording {
    recorder: Option<McapRecorder>,
    rerun: Option<SharedRerunSink>,
}

/// Adds the output sinks to `pipeline` in their order (DDS clouds and boxes, iceoryx2, the bag,
/// Rerun, then `extra`).
fn add_sinks(
    pipeline: &mut Pipeline,
    ctx: &DdsContext,
    params: &NodeParams,
    topics: &Topics,
    extra: Vec<Box<dyn Sink>>,
) -> Result<Recording> {
    let detections_mode = params.input == InputMode::Detections;
    let mut clouds = CloudPublishers::with_names(ctx, &topics.clouds, 2)?;
    if detections_mode {
        clouds = clouds.with_boxes(ctx, &topics.boxes, 2)?;
    }
    pipeline.add_sink(Box::new(clouds));
    if params.iceoryx2 {
        // Queues sized for `max_detections` at start; a raise above it is refused
        // (`NodeParams::check_against_start`).
        let objects = if detections_mode { params.detections.max_detections } else { 1 };
        let published: Vec<usize> = topics.clouds.iter().map(|c| c.0).collect();
        let shm =
            crate::iox2::Iox2Clouds::with_objects(&params.iceoryx2_prefix, &published, objects)
                .with_context(|| {
                    format!("opening the iceoryx2 services under {:?}", params.iceoryx2_prefix)
                })?;
        tracing::info!("iceoryx2: publishing {}", shm.service_names().join(", "));
        pipeline.add_sink(Box::new(shm));
    }
    let recorder = open_recorder(params, &topics.all_levels)?;
    if let Some(r) = &recorder {
        if detections_mode {
            r.set_boxes_topic(&topics.boxes);
        }
        pipeline.add_sink(r.sink());
    }
    #[cfg(feature = "rerun")]
    let rerun = open_rerun(params, &ctx.private_namespace(), &pipeline.level_sizes())?;
    #[cfg(feature = "rerun")]
    if let Some(r) = &rerun {
        pipeline.add_sink(Box::new(SharedRerun(r.clone())));
    }
    #[cfg(not(feature = "rerun"))]
    let rerun = None;
    #[cfg(not(feature = "rerun"))]
    if !params.rerun.is_empty() {
        bail!("rerun: this densepcr was built without the `rerun` feature");
    }
    for s in extra {
        pipeline.add_sink(s);
    }
    Ok(Recording { recorder, rerun })
}

/// Subscribes the inputs and starts a receiver thread for each: the image (raw or compressed),
/// the detections with `input:=detections`, and with `cloud_frame:=camera` the calibration and
/// the depth images, kept in `camera`.
fn spawn_inputs(
    ctx: &DdsContext,
    params: &NodeParams,
    topics: &Topics,
    env: &ReceiverEnv,
    camera: Option<&Arc<Mutex<CameraInputs>>>,
) -> Result<Vec<JoinHandle<()>>> {
    let reliable = params.image_reliability == crate::params::ImageReliability::Reliable;
    let on = |topic: &str| ReceiverEnv {
        record: env.record.as_ref().map(|(r, _, qos)| (r.clone(), topic.to_owned(), *qos)),
        ..env.clone()
    };
    let mut threads = Vec::new();
    let receiver: Box<dyn FnOnce() + Send> = match params.image_transport {
        Transport::Raw => {
            let sub = InputSubscription::<Image>::new(ctx, &topics.input, reliable)?;
            let env = on(&topics.input);
            Box::new(move || env.run(&sub, InputImage::Raw, "sensor_msgs/msg/Image"))
        }
        Transport::Compressed => {
            let sub = InputSubscription::<CompressedImage>::new(ctx, &topics.input, reliable)?;
            let env = on(&topics.input);
            Box::new(move || {
                env.run(&sub, InputImage::Compressed, "sensor_msgs/msg/CompressedImage")
            })
        }
    };
    threads.push(spawn_receiver("receiver", receiver)?);
    if params.input == InputMode::Detections {
        let sub = InputSubscription::<Detection2DArray>::new(ctx, &topics.detections, reliable)?;
        let env = on(&topics.detections);
        threads.push(spawn_receiver("detections", move || env.run_detections(&sub))?);
    }
    if let Some(cam) = camera {
        let sub = InputSubscription::<CameraInfo>::new(ctx, &topics.camera_info, reliable)?;
        let (env, c) = (on(&topics.camera_info), cam.clone());
        threads.push(spawn_receiver("camera_info", move || env.run_camera_info(&sub, &c))?);
        let sub = InputSubscription::<Image>::new(ctx, &topics.depth, reliable)?;
        let (env, c) = (on(&topics.depth), cam.clone());
        threads.push(spawn_receiver("depth", move || env.run_depth(&sub, &c))?);
    }
    Ok(threads)
}

impl RunningNode {
    /// Loads the model, joins DDS, starts the threads; returns once the node is up.
    pub fn start(cfg: NodeConfig) -> Result<Self> {
        let NodeConfig { dds, params, remap, extra_sinks } = cfg;
        let (mut pipeline, model_name, side) = load_pipeline(&params)?;
        let sizes = pipeline.level_sizes();
        let shared = Arc::new(Mutex::new(params.clone()));
        let ctx = Arc::new(node_context(dds, &params, &shared)?);
        crate::rosout_log::install(ctx.logging_handle());
        let topics = Topics::new(&ctx, &params, &remap, &sizes)?;
        let Recording { recorder, rerun } =
            add_sinks(&mut pipeline, &ctx, &params, &topics, extra_sinks)?;

        let detections_mode = params.input == InputMode::Detections;
        let camera = (params.cloud_frame == CloudFrameMode::Camera)
            .then(|| Arc::new(Mutex::new(CameraInputs::default())));
        let mut stats = Stats::new(&model_name, &topics.input, &sizes);
        if detections_mode {
            stats.detections = Some(Default::default());
        }
        if camera.is_some() {
            stats.placement = Some(Default::default());
        }
        let stats = Arc::new(Mutex::new(stats));
        pipeline.add_sink(Box::new(StatsSink(stats.clone())));
        let diagnostics: Publisher<DiagnosticArray> =
            ctx.publisher(&topics.diagnostics, &crate::dds::cloud_qos(1))?;

        let stop = Arc::new(AtomicBool::new(false));
        let mailbox = Arc::new(Mailbox::new());
        let wanted = Arc::new(AtomicBool::new(true));
        let reliable = params.image_reliability == crate::params::ImageReliability::Reliable;
        let input_qos = if reliable { Qos::reliable(5) } else { Qos::sensor_data() };
        let env = ReceiverEnv {
            stop: stop.clone(),
            mailbox: mailbox.clone(),
            stats: stats.clone(),
            params: shared.clone(),
            wanted: wanted.clone(),
            side,
            record: recorder.clone().map(|r| (r, topics.input.clone(), input_qos)),
            pairing: detections_mode.then(|| {
                Arc::new(Mutex::new(Synchronizer::new(SyncOptions {
                    slop_ns: (params.sync_slop_secs * 1e9).round() as u64,
                    queue: params.sync_queue,
                })))
            }),
            pair_sequence: Arc::new(std::sync::atomic::AtomicU64::new(0)),
        };
        let mut threads = spawn_inputs(&ctx, &params, &topics, &env, camera.as_ref())?;
        let inference = Inference {
            pipeline,
            sizes,
            stop: stop.clone(),
            mailbox: mailbox.clone(),
            stats: stats.clone(),
            params: shared.clone(),
            wanted,
            rerun,
            camera: camera.clone(),
        };
        threads.push(spawn_receiver("inference", move || inference.run())?);
        let reporter = Reporter {
            stop: stop.clone(),
            stats: stats.clone(),
            params: shared.clone(),
            mailbox: mailbox.clone(),
            ctx: ctx.clone(),
            input: topics.input.clone(),
            clouds: topics.clouds.clone(),
            recording: recorder.clone().map(|r| (r, params.record.clone())),
            publisher: diagnostics,
        };
        threads.push(spawn_receiver("diagnostics", move || reporter.run())?);
        log_up(&ctx, &params, &topics, &model_name);
        Ok(Self {
            stop,
            mailbox,
            threads,
            stats,
            params: shared,
            input_topic: topics.input,
            cloud_topics: topics.clouds.into_iter().map(|c| c.1).collect(),
            ctx: Some(ctx),
            recorder,
        })
    }

    pub fn stop_flag(&self) -> Arc<AtomicBool> {
        self.stop.clone()
    }

    pub fn context(&self) -> Option<&DdsContext> {
        self.ctx.as_deref()
    }

    /// Stops the threads and leaves DDS (peers are told).
    pub fn shutdown(mut self) -> Stats {
        self.stop_now();
        lock(&self.stats).dropped = self.mailbox.dropped();
        lock(&self.stats).clone()
    }

    fn stop_now(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        self.mailbox.close();
        for t in self.threads.drain(..) {
            if t.join().is_err() {
                tracing::error!("a node thread panicked");
            }
        }
        crate::rosout_log::uninstall();
        if let Some(r) = self.recorder.take() {
            match r.finish() {
                Ok(w) => tracing::info!("recorded {} messages", w.messages),
                Err(e) => tracing::error!("record: closing the bag failed: {e:#}"),
            }
        }
        self.ctx = None;
    }
}

/// The line that says the node is up: what it reads, what it publishes, with which model.
fn log_up(ctx: &DdsContext, params: &NodeParams, topics: &Topics, model_name: &str) {
    let detections_mode = params.input == InputMode::Detections;
    let mut inputs = topics.input.clone();
    if detections_mode {
        inputs += &format!(" + {}", topics.detections);
    }
    if params.cloud_frame == CloudFrameMode::Camera {
        inputs +=
            &format!(" + {} (+ {}), clouds in the camera frame", topics.camera_info, topics.depth);
    }
    let mut outputs: Vec<&str> = topics.clouds.iter().map(|c| c.1.as_str()).collect();
    if detections_mode {
        outputs.push(&topics.boxes);
    }
    tracing::info!(
        "densepcr node {} up: {inputs} → {} (model {model_name})",
        ctx.private_namespace(),
        outputs.join(", ")
    );
}

/// The node's DDS context, its parameters declared and `ros2 param set` wired to `shared`
/// (validated on a copy first, so a rejected change leaves nothing half-applied).
fn node_context(
    dds: DdsOptions,
    params: &NodeParams,
    shared: &Arc<Mutex<NodeParams>>,
) -> Result<DdsContext> {
    let (validate, apply) = (shared.clone(), shared.clone());
    let declared = params.declarations();
    let start = params.clone();
    DdsContext::with_node_options(dds, move |mut o| {
        for (name, value) in declared {
            o = o.declare_parameter(name, value);
        }
        o.parameter_validator(Box::new(move |name: &str, value: &ParameterValue| {
            if name == "use_sim_time" {
                return Ok(());
            }
            let mut next = lock(&validate).clone();
            next.apply_runtime(name, value)
                .and_then(|()| next.check_against_start(&start))
                .map_err(|e| e.to_string())
        }))
        .parameter_set_action(Box::new(move |name: &str, value: &ParameterValue| {
            if name == "use_sim_time" {
                return Ok(());
            }
            lock(&apply).apply_runtime(name, value).map_err(|e| e.to_string())
        }))
    })
}

/// The `record` bag, if asked for. Every level gets a topic (the sink indexes by pyramid level),
/// so a `levels` change at runtime still records into the right one.
fn open_recorder(params: &NodeParams, level_topics: &[String]) -> Result<Option<McapRecorder>> {
    if params.record.is_empty() {
        return Ok(None);
    }
    let path = PathBuf::from(&params.record);
    let options =
        WriterOptions { chunk_size: params.record_chunk_bytes, ..WriterOptions::default() };
    let r = McapRecorder::create(&path, options, level_topics, Qos::reliable(2))
        .with_context(|| format!("record: opening {}", path.display()))?;
    tracing::info!("recording inputs and clouds into {}", path.display());
    Ok(Some(r))
}

/// The `rerun` sink, if asked for.
#[cfg(feature = "rerun")]
fn open_rerun(
    params: &NodeParams,
    private: &str,
    levels: &[usize],
) -> Result<Option<SharedRerunSink>> {
    if params.rerun.is_empty() {
        return Ok(None);
    }
    let target: crate::rerun_sink::RerunTarget =
        params.rerun.parse().map_err(|e| anyhow::anyhow!("rerun: {e}"))?;
    let options = crate::rerun_sink::RerunOptions {
        recording_name: Some(format!("densepcr {private}")),
        levels: levels.to_vec(),
        camera_frame: params.cloud_frame == CloudFrameMode::Camera,
        ..Default::default()
    };
    let sink = crate::rerun_sink::RerunSink::new(&target, options).context("rerun")?;
    tracing::info!("rerun: logging to {target}");
    Ok(Some(Arc::new(Mutex::new(sink))))
}

/// The diagnostics thread: every `diagnostics_period`, who is matched now (peers come and go:
/// a camera restarts, a viewer closes), what changed (logged), and the report on `/diagnostics`.
struct Reporter {
    stop: Arc<AtomicBool>,
    stats: Arc<Mutex<Stats>>,
    params: Arc<Mutex<NodeParams>>,
    mailbox: Arc<Mailbox<Prepared>>,
    ctx: Arc<DdsContext>,
    input: String,
    clouds: Vec<(usize, String)>,
    recording: Option<(McapRecorder, String)>,
    publisher: Publisher<DiagnosticArray>,
}

impl Reporter {
    fn run(self) {
        let node_name = self.ctx.options().node_name.clone();
        let mut next = Instant::now();
        while !self.stop.load(Ordering::Relaxed) {
            next += Duration::from_secs_f64(lock(&self.params).diagnostics_period_secs);
            while Instant::now() < next && !self.stop.load(Ordering::Relaxed) {
                thread::sleep(TICK.min(next.saturating_duration_since(Instant::now())));
            }
            if self.stop.load(Ordering::Relaxed) {
                break;
            }
            let (publishers, subscribers) = {
                let node = self.ctx.node();
                let subs: Vec<(usize, usize)> =
                    self.clouds.iter().map(|(n, t)| (*n, node.subscription_count(t))).collect();
                (node.publisher_count(&self.input), subs)
            };
            let msg = {
                let mut s = lock(&self.stats);
                if let Some(change) = s.set_graph(publishers, &subscribers) {
                    tracing::info!("{change}");
                }
                s.recording = self
                    .recording
                    .as_ref()
                    .map(|(r, path)| r.stopped().map_or_else(|| Ok(path.clone()), Err));
                s.dropped = self.mailbox.dropped();
                s.report(&node_name, Time::now())
            };
            if let Err(e) = self.publisher.publish(msg) {
                tracing::debug!("diagnostics not sent: {e}");
            }
        }
    }
}

impl Drop for RunningNode {
    fn drop(&mut self) {
        self.stop_now();
    }
}

#[derive(Clone)]
struct ReceiverEnv {
    stop: Arc<AtomicBool>,
    mailbox: Arc<Mailbox<Prepared>>,
    stats: Arc<Mutex<Stats>>,
    params: Arc<Mutex<NodeParams>>,
    wanted: Arc<AtomicBool>,
    /// Side of the model's input image.
    side: u32,
    /// Recorder, the input topic and the QoS the input is subscribed with.
    record: Option<(McapRecorder, String, Qos)>,
    /// The detections mode's pairing of images with their detections.
    pairing: Option<Pairing>,
    /// Sequence numbers of paired frames, shared by the image and detections receivers.
    pair_sequence: Arc<std::sync::atomic::AtomicU64>,
}

impl ReceiverEnv {
    /// The input parameters as they are now, for this node's model.
    fn settings(&self) -> InputSettings {
        InputSettings { side: self.side, ..InputSettings::from_params(&lock(&self.params)) }
    }

    fn run<M>(&self, sub: &InputSubscription<M>, wrap: fn(M) -> InputImage, type_name: &'static str)
    where
        M: densepcr_msgs::message::RosMessage
            + densepcr_bags::BagMessage
            + ImagePayload
            + serde::de::DeserializeOwned
            + 'static,
    {
        let mut warn = RateLimited::new(Duration::from_secs(5));
        let mut sequence = 0u64;
        while let Some(next) = sub.next(&self.stop, TICK) {
            let msg = match next {
                Ok((m, _info)) => {
                    // Before recording or decoding: an oversized payload goes no further.
                    let settings = self.settings();
                    if let Err(r) = settings.check_size(&m) {
                        lock(&self.stats).reject(r.reason(), &r.to_string());
                        warn.warn(r.reason(), &r.to_string());
                        continue;
                    }
                    self.record(&m, &mut warn);
                    wrap(m)
                }
                Err(e) => {
                    let r = Reject::Malformed { type_name, reason: e.to_string() };
                    lock(&self.stats).reject(r.reason(), &r.to_string());
                    warn.warn(r.reason(), &r.to_string());
                    continue;
                }
            };
            let (settings, lazy) = {
                let p = lock(&self.params);
                (InputSettings { side: self.side, ..InputSettings::from_params(&p) }, p.lazy)
            };
            if lazy && !self.wanted.load(Ordering::Relaxed) {
                let mut s = lock(&self.stats);
                s.frame_in();
                s.skipped_lazy += 1;
                continue;
            }
            if let Some(pairing) = &self.pairing {
                let stamp = msg.header().stamp.as_nanos();
                let pairs = lock(pairing).push_a(stamp, msg);
                self.prepare_pairs(pairs, &mut warn);
                continue;
            }
            match prepare(&msg, sequence, &settings) {
                Ok(p) => {
                    sequence += 1;
                    lock(&self.stats).frame_in();
                    self.mailbox.put(p);
                }
                Err(r) => {
                    lock(&self.stats).reject(r.reason(), &r.to_string());
                    warn.warn(r.reason(), &r.to_string());
                }
            }
        }
    }

    /// The `detections` input: each array goes to the pairing, and every image it completes
    /// is cropped per detection into the mailbox.
    fn run_detections(&self, sub: &InputSubscription<Detection2DArray>) {
        let mut warn = RateLimited::new(Duration::from_secs(5));
        let Some(pairing) = &self.pairing else { return };
        while let Some(next) = sub.next(&self.stop, TICK) {
            let msg = match next {
                Ok((m, _info)) => m,
                Err(e) => {
                    let r = Reject::Malformed {
                        type_name: "vision_msgs/msg/Detection2DArray",
                        reason: e.to_string(),
                    };
                    lock(&self.stats).reject(r.reason(), &r.to_string());
                    warn.warn(r.reason(), &r.to_string());
                    continue;
                }
            };
            self.record(&msg, &mut warn);
            if lock(&self.params).lazy && !self.wanted.load(Ordering::Relaxed) {
                continue;
            }
            let stamp = msg.header.stamp.as_nanos();
            let pairs = lock(pairing).push_b(stamp, msg);
            self.prepare_pairs(pairs, &mut warn);
        }
    }

    /// `camera_info`: the newest calibration replaces the last.
    fn run_camera_info(&self, sub: &InputSubscription<CameraInfo>, camera: &Mutex<CameraInputs>) {
        let mut warn = RateLimited::new(Duration::from_secs(5));
        while let Some(next) = sub.next(&self.stop, TICK) {
            match next {
                Ok((m, _info)) => {
                    self.record(&m, &mut warn);
                    lock(camera).set_info(m);
                }
                Err(e) => {
                    let r = Reject::Malformed {
                        type_name: "sensor_msgs/msg/CameraInfo",
                        reason: e.to_string(),
                    };
                    lock(&self.stats).reject(r.reason(), &r.to_string());
                    warn.warn(r.reason(), &r.to_string());
                }
            }
        }
    }

    /// `depth`: aligned depth images (16UC1 mm, 32FC1 m), kept for pairing by stamp.
    fn run_depth(&self, sub: &InputSubscription<Image>, camera: &Mutex<CameraInputs>) {
        let mut warn = RateLimited::new(Duration::from_secs(5));
        while let Some(next) = sub.next(&self.stop, TICK) {
            match next.map_err(|e| e.to_string()).and_then(|(m, _)| {
                self.record(&m, &mut warn);
                Depth::from_image(&m).map_err(|e| e.to_string())
            }) {
                Ok(d) => lock(camera).push_depth(d),
                Err(e) => {
                    lock(&self.stats).reject("bad_depth", &e);
                    warn.warn("bad_depth", &e);
                }
            }
        }
    }

    fn record<M: densepcr_bags::BagMessage>(&self, m: &M, warn: &mut RateLimited) {
        if let Some((rec, topic, qos)) = &self.record
            && let Err(e) = rec.record_input(topic, m, &[*qos])
        {
            *lock(&self.stats).sink_errors.entry("mcap_input".to_owned()).or_default() += 1;
            warn.warn("record_failed", &format!("{e:#}"));
        }
    }

    /// Crops the detections of each completed pair into a frame for the mailbox, and brings
    /// the pairing's counts into the diagnostics.
    fn prepare_pairs(&self, pairs: Vec<(InputImage, Detection2DArray)>, warn: &mut RateLimited) {
        let (settings, choose) = (self.settings(), lock(&self.params).detections.clone());
        for (image, detections) in pairs {
            // Taken before preparing: the two receivers never give two frames one number.
            let sequence = self.pair_sequence.fetch_add(1, Ordering::Relaxed);
            match prepare_detections(&image, &detections, sequence, &settings, &choose) {
                Ok(p) => {
                    let mut s = lock(&self.stats);
                    s.frame_in();
                    if let Some(d) = &mut s.detections {
                        d.frames += 1;
                        d.objects += p.frame.objects.as_ref().map_or(0, |o| o.ids.len() as u64);
                        for (_, skip) in &p.skipped {
                            *d.skipped.entry(skip.label()).or_default() += 1;
                        }
                    }
                    drop(s);
                    self.mailbox.put(p);
                }
                Err(r) => {
                    lock(&self.stats).reject(r.reason(), &r.to_string());
                    warn.warn(r.reason(), &r.to_string());
                }
            }
        }
        if let Some(pairing) = &self.pairing {
            let counts = lock(pairing).counts();
            if let Some(d) = &mut lock(&self.stats).detections {
                d.sync = counts;
            }
        }
    }
}

/// The inference thread's whole state, each piece shared with the node under its own lock.
struct Inference {
    pipeline: Pipeline,
    /// Point counts of every level of the model.
    sizes: Vec<usize>,
    stop: Arc<AtomicBool>,
    mailbox: Arc<Mailbox<Prepared>>,
    stats: Arc<Mutex<Stats>>,
    params: Arc<Mutex<NodeParams>>,
    /// Whether anything consumes the output now (read by the receiver for `lazy`).
    wanted: Arc<AtomicBool>,
    rerun: Option<SharedRerunSink>,
    /// `cloud_frame:=camera`: the camera inputs each frame is placed with.
    camera: Option<Arc<Mutex<CameraInputs>>>,
}

impl Inference {
    /// Takes frames from the mailbox until it closes or `stop` is set, applying runtime
    /// parameter changes (`levels`, `transform`, `lazy`) between frames.
    fn run(self) {
        let Self { mut pipeline, sizes, stop, mailbox, stats, params, wanted, rerun, camera } =
            self;
        let (sizes, stop, mailbox, stats, params, wanted, rerun) =
            (&sizes, &*stop, &*mailbox, &*stats, &*params, &*wanted, rerun.as_ref());
        let mut warn = RateLimited::new(Duration::from_secs(5));
        let mut last_levels = Vec::new();
        let mut last_transform = None;
        loop {
            let (levels, transform, lazy) = {
                let p = lock(params);
                (p.levels.clone(), p.transform, p.lazy)
            };
            if levels != last_levels {
                let idx: Vec<usize> =
                    levels.iter().filter_map(|n| sizes.iter().position(|m| m == n)).collect();
                pipeline.set_levels(&idx);
                last_levels = levels;
            }
            if transform != last_transform {
                pipeline.set_transform(transform);
                last_transform = transform;
            }
            let want = !lazy || pipeline.wanted();
            wanted.store(want, Ordering::Relaxed);
            match mailbox.take(TICK) {
                Taken::Closed => break,
                Taken::Timeout => {}
                Taken::Item(mut p) => {
                    if !want {
                        lock(stats).skipped_lazy += 1;
                        continue;
                    }
                    if let Some(cam) = &camera {
                        // Placed here, just before inference, so that a depth image arriving
                        // after its colour image is still found.
                        let (sizes, slop) = {
                            let q = lock(params);
                            (q.sizes.clone(), (q.sync_slop_secs * 1e9).round() as u64)
                        };
                        let mut s = lock(stats);
                        let counts = s.placement.get_or_insert_with(Default::default);
                        if let Err(e) = place_frame(&mut p.frame, &lock(cam), &sizes, slop, counts)
                        {
                            drop(s);
                            warn.say("clouds stay in the object frame", e.reason(), &e.to_string());
                        }
                    }
                    #[cfg(feature = "rerun")]
                    if let Some(r) = rerun {
                        let mut r = lock(r);
                        // A placed frame shows the whole image under its real camera, so the
                        // clouds in the camera's space project onto it; else what the network saw.
                        let image = match (&p.frame.placement, &p.image) {
                            (Some(fp), full) => {
                                let c = &fp.camera;
                                let k = crate::rerun_sink::Intrinsics {
                                    fx: c.fx as f32,
                                    fy: c.fy as f32,
                                    cx: c.cx as f32,
                                    cy: c.cy as f32,
                                };
                                r.set_camera(k, c.width, c.height);
                                full.as_ref().unwrap_or(&p.crop)
                            }
                            (None, _) => &p.crop,
                        };
                        let (w, h) = image.dimensions();
                        if let Err(e) =
                            r.image(image.as_raw(), w, h, &p.frame.header, p.frame.sequence)
                        {
                            tracing::debug!("rerun image: {e}");
                        }
                        if let Some(o) = &p.frame.objects
                            && let Err(e) = r.detections(o, &p.frame.header, p.frame.sequence)
                        {
                            tracing::debug!("rerun boxes: {e}");
                        }
                    }
                    #[cfg(not(feature = "rerun"))]
                    let _ = rerun;
                    let result = pipeline.process(&p.frame);
                    let mut s = lock(stats);
                    match result {
                        Ok(()) => s.processed += 1,
                        Err(e) => {
                            s.inference_errors += 1;
                            s.last_problem = Some(format!("inference failed: {e}"));
                            tracing::error!("inference failed on frame {}: {e}", p.frame.sequence);
                        }
                    }
                    for (sink, n) in &pipeline.sink_errors {
                        if *n > 0 {
                            s.sink_errors.insert(sink.clone(), *n);
                        }
                    }
                }
            }
            if stop.load(Ordering::Relaxed) {
                break;
            }
        }
    }
}

/// Runs the node until `stop` is set (Ctrl-C), then shuts it down.
pub fn run_until(cfg: NodeConfig, stop: &AtomicBool) -> Result<Stats> {
    let node = RunningNode::start(cfg)?;
    while !stop.load(Ordering::Relaxed) {
        thread::sleep(Duration::from_millis(50));
    }
    tracing::info!("shutting down");
    Ok(node.shutdown())
}
