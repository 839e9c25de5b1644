//! The Rerun sink: the input image with its camera, the three pyramid levels as point clouds and
//! the per-level latency, laid out by a blueprint that travels with the recording.
//!
//! Entity paths (stable, so saved recordings and blueprints stay comparable):
//!
//! | path | archetype |
//! |---|---|
//! | `/camera/image` | `Pinhole` + `Image` (RGB8) |
//! | `/world` | `ViewCoordinates` (static: which way is up) |
//! | `/world/cloud_1024`, `/world/cloud_4096`, `/world/cloud_16384` | `Points3D` |
//! | `/camera` | `ViewCoordinates` RDF (static), with `cloud_frame:=camera` |
//! | `/camera/cloud_<n>` (`/object_<id>` per detection) | `Points3D` placed in the camera frame, metres |
//! | `/latency/inference_ms/points_N` | `Scalars`: frame start to level N (`Level::elapsed`) |
//! | `/latency/since_stamp_ms/points_N` | `Scalars`: wall clock now − header stamp |
//! | `/drops` | `Scalars`: frames dropped so far |
//!
//! Timelines: `sensor_time` (the header stamp, a timestamp) and `frame` (the pipeline sequence).

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use densepcr_msgs::std_msgs::Header;
use rerun::blueprint::components::PanelState;
use rerun::blueprint::{
    Blueprint, Horizontal, SelectionPanel, Spatial2DView, Spatial3DView, TimePanel, TimeSeriesView,
    Vertical,
};
use rerun::{RecordingStream, RecordingStreamBuilder, RecordingStreamError, SpawnError};

use crate::pipeline::{Level, Sink};

/// The version of the Rerun SDK this sink is built against (the workspace pin); a viewer of the
/// same version is what `spawn` and `connect` are sure to talk to.
pub const RERUN_SDK_VERSION: &str = "0.36.3";

/// Where `connect` streams when no address is given (a viewer's default gRPC proxy).
pub const DEFAULT_CONNECT_URL: &str = rerun::DEFAULT_CONNECT_URL;

/// Application id under which recordings and the blueprint are stored.
pub const APPLICATION_ID: &str = "densepcr";

/// Timeline of the input image header stamp.
pub const SENSOR_TIME: &str = "sensor_time";
/// Timeline of the pipeline frame counter.
pub const FRAME: &str = "frame";

/// Image entity (the pinhole is logged on the same path so the image sits in its camera).
pub const IMAGE_PATH: &str = "/camera/image";
/// Drop counter entity.
pub const DROPS_PATH: &str = "/drops";

/// Entity of a level's cloud, named by point count like the ROS topics.
pub fn cloud_path(points: usize) -> String {
    format!("/world/cloud_{points}")
}

/// The camera's 3-D space (optical axes: x right, y down, z forward), parent of the image's
/// `Pinhole`: placed clouds logged here project onto the image in the 2-D view.
pub const CAMERA_PATH: &str = "/camera";

/// Entity of a level's cloud placed in the camera frame.
pub fn camera_cloud_path(points: usize) -> String {
    format!("{CAMERA_PATH}/cloud_{points}")
}

/// Entity of a level's inference latency series (frame start to this level).
pub fn inference_latency_path(points: usize) -> String {
    format!("/latency/inference_ms/points_{points}")
}

/// Entity of a level's end-to-end latency series (wall clock now − header stamp).
pub fn since_stamp_latency_path(points: usize) -> String {
    format!("/latency/since_stamp_ms/points_{points}")
}

/// Where the recording goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RerunTarget {
    /// Start a viewer (`rerun` on `PATH`) and stream to it.
    Spawn,
    /// Stream to a running viewer at this gRPC proxy URL.
    Connect(String),
    /// Write an `.rrd` file.
    Save(PathBuf),
}

/// A target string that is none of the accepted forms.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum RerunTargetError {
    #[error("empty Rerun target: use spawn, connect, connect=ADDR or save=PATH")]
    Empty,
    #[error("`save` needs a file: save=PATH (or save:PATH), e.g. save=out.rrd")]
    MissingPath,
    #[error("unknown Rerun target {0:?}: use spawn, connect, connect=ADDR or save=PATH")]
    Unknown(String),
    #[error(
        "bad Rerun viewer address {addr:?} ({reason}): give HOST:PORT or a proxy URL such as {DEFAULT_CONNECT_URL}"
    )]
    BadAddress { addr: String, reason: String },
}

impl FromStr for RerunTarget {
    type Err = RerunTargetError;

    /// `spawn`, `connect`, `connect=ADDR`, `save=PATH`; `:` works in place of `=`, as in the ROS
    /// parameter form `-p rerun:=save:PATH`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let s = s.trim();
        if s.is_empty() {
            return Err(RerunTargetError::Empty);
        }
        let (verb, arg) = match s.find(['=', ':']) {
            Some(i) => (&s[..i], Some(&s[i + 1..])),
            None => (s, None),
        };
        match (verb, arg) {
            ("spawn", None) => Ok(Self::Spawn),
            ("connect", None) => Ok(Self::Connect(DEFAULT_CONNECT_URL.to_owned())),
            ("connect", Some(addr)) if addr.trim().is_empty() => {
                Ok(Self::Connect(DEFAULT_CONNECT_URL.to_owned()))
            }
            ("connect", Some(addr)) => proxy_url(addr.trim()).map(Self::Connect),
            ("save", None) => Err(RerunTargetError::MissingPath),
            ("save", Some(path)) if path.trim().is_empty() => Err(RerunTargetError::MissingPath),
            ("save", Some(path)) => Ok(Self::Save(PathBuf::from(path))),
            _ => Err(RerunTargetError::Unknown(s.to_owned())),
        }
    }
}

impl fmt::Display for RerunTarget {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Spawn => f.write_str("spawn"),
            Self::Connect(url) => write!(f, "connect={url}"),
            Self::Save(path) => write!(f, "save={}", path.display()),
        }
    }
}

/// A full proxy URL from what a user types: the URL itself or a bare `HOST:PORT`.
fn proxy_url(addr: &str) -> Result<String, RerunTargetError> {
    let url =
        if addr.contains("://") { addr.to_owned() } else { format!("rerun+http://{addr}/proxy") };
    let bad = |reason: String| RerunTargetError::BadAddress { addr: addr.to_owned(), reason };
    match url.parse::<rerun::external::re_uri::RedapUri>() {
        Ok(rerun::external::re_uri::RedapUri::Proxy(uri)) => Ok(uri.to_string()),
        Ok(_) => Err(bad("not a /proxy endpoint".to_owned())),
        Err(e) => Err(bad(e.to_string())),
    }
}

/// Camera intrinsics in pixels (from a CameraInfo `k` matrix: fx = k[0], fy = k[4], cx = k[2],
/// cy = k[5]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
}

impl Intrinsics {
    /// Horizontal field of view assumed when the camera is unknown: a common webcam's.
    pub const NOMINAL_HFOV_DEG: f32 = 60.0;

    /// A centred camera with [`Self::NOMINAL_HFOV_DEG`] horizontal field of view and square pixels.
    pub fn nominal(width: u32, height: u32) -> Self {
        let (w, h) = (width as f32, height as f32);
        let f = 0.5 * w / (0.5 * Self::NOMINAL_HFOV_DEG.to_radians()).tan();
        Self { fx: f, fy: f, cx: 0.5 * w, cy: 0.5 * h }
    }
}

/// How the clouds are coloured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Coloring {
    /// One distinct colour per level, so overlaid levels can be told apart.
    #[default]
    ByLevel,
    /// A colour ramp along the up axis, per cloud from its lowest to its highest point.
    ByHeight,
}

/// Which point axis is up (ShapeNet-style object frames are y-up; ROS body frames z-up).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum UpAxis {
    #[default]
    Y,
    Z,
}

impl UpAxis {
    fn index(self) -> usize {
        match self {
            Self::Y => 1,
            Self::Z => 2,
        }
    }
}

/// Options of [`RerunSink`]; `Default` gives the nominal camera, colours by level, y up.
#[derive(Debug, Clone, Default)]
pub struct RerunOptions {
    /// The camera of the input images; `None`: [`Intrinsics::nominal`] from each image's size.
    pub intrinsics: Option<Intrinsics>,
    pub coloring: Coloring,
    pub up: UpAxis,
    /// Recording name shown in the viewer.
    pub recording_name: Option<String>,
    /// `spawn`: the viewer to start instead of `rerun` on `PATH`: a path (has a `/`) or a name
    /// looked up on `PATH`.
    pub viewer_executable: Option<String>,
    /// `spawn`: the port the viewer listens on (default 9876).
    pub viewer_port: Option<u16>,
    /// Point counts of the levels, one 3-D view each; empty: the paper's 1024, 4096, 16384.
    pub levels: Vec<usize>,
    /// `cloud_frame:=camera`: placed clouds go under the camera (`/camera/cloud_<n>`, optical
    /// axes) beside its `Pinhole`, and the 3-D views look out of the camera.
    pub camera_frame: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum RerunError {
    #[error(
        "no Rerun viewer `{executable}` found on PATH. Install the viewer with \
         `pip install rerun-sdk=={RERUN_SDK_VERSION}` (or `cargo binstall rerun-cli@{RERUN_SDK_VERSION}`), \
         or write a recording with save=PATH and open it later with `rerun PATH`"
    )]
    ViewerNotInstalled { executable: String },
    #[error(
        "Rerun viewer {executable:?} does not exist. Point it at an installed `rerun` \
         (`pip install rerun-sdk=={RERUN_SDK_VERSION}`), or use save=PATH"
    )]
    ViewerMissing { executable: String },
    #[error("cannot create the folder {path} for the recording: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("could not start the Rerun viewer: {0}")]
    Spawn(#[source] SpawnError),
    #[error("Rerun: {0}")]
    Stream(#[from] RecordingStreamError),
    #[error("Rerun flush: {0}")]
    Flush(#[from] rerun::sink::SinkFlushError),
    #[error("image of {width}×{height} RGB8 needs {} bytes, got {got}", *width as usize * *height as usize * 3)]
    BadImage { width: u32, height: u32, got: usize },
}

impl From<SpawnError> for RerunError {
    fn from(e: SpawnError) -> Self {
        match e {
            SpawnError::ExecutableNotFoundInPath { executable_name, .. } => {
                Self::ViewerNotInstalled { executable: executable_name }
            }
            SpawnError::ExecutableNotFound { executable_path } => {
                Self::ViewerMissing { executable: executable_path }
            }
            other => Self::Spawn(other),
        }
    }
}

fn stream_error(e: RecordingStreamError) -> RerunError {
    match e {
        RecordingStreamError::SpawnViewer(s) => s.into(),
        other => RerunError::Stream(other),
    }
}

/// Colours of the levels, coarse to fine (Okabe–Ito: distinct also for colour-blind viewers).
const LEVEL_COLORS: [[u8; 3]; 4] = [[230, 159, 0], [0, 158, 115], [86, 180, 233], [204, 121, 167]];

/// Turbo-like ramp stops for [`Coloring::ByHeight`], low to high.
const RAMP: [[u8; 3]; 5] =
    [[48, 18, 59], [40, 150, 230], [100, 240, 90], [250, 180, 40], [122, 4, 3]];

/// The pipeline's Rerun sink. Logging is non-blocking: the SDK batches on its own thread.
pub struct RerunSink {
    rec: RecordingStream,
    options: RerunOptions,
    /// Size and camera of the last pinhole logged (re-logged only when they change).
    pinhole_for: Option<(u32, u32, Intrinsics)>,
    /// The calibration `set_camera` gave, with the image size it is for.
    camera: Option<(Intrinsics, u32, u32)>,
    /// Time of the newest frame seen, for data that arrives without one (drops).
    last_time: Option<(u64, i64)>,
    /// Level sizes whose series styles are logged.
    styled: Vec<usize>,
}

impl RerunSink {
    /// Opens the target and sends the blueprint.
    pub fn new(target: &RerunTarget, options: RerunOptions) -> Result<Self, RerunError> {
        let mut builder = RecordingStreamBuilder::new(APPLICATION_ID);
        if let Some(name) = &options.recording_name {
            builder = builder.recording_name(name.clone());
        }
        if let RerunTarget::Save(path) = target
            && let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty())
        {
            std::fs::create_dir_all(dir)
                .map_err(|source| RerunError::Io { path: dir.to_path_buf(), source })?;
        }
        let rec = match target {
            RerunTarget::Save(path) => builder.save(path.clone()),
            RerunTarget::Connect(url) => builder.connect_grpc_opts(url.clone()),
            RerunTarget::Spawn => {
                let mut opts = rerun::SpawnOptions::default();
                match &options.viewer_executable {
                    Some(exe) if exe.contains(std::path::MAIN_SEPARATOR) => {
                        opts.executable_path = Some(exe.clone())
                    }
                    Some(name) => opts.executable_name = name.clone(),
                    None => {}
                }
                if let Some(port) = options.viewer_port {
                    opts.port = port;
                }
                builder.spawn_opts(&opts)
            }
        }
        .map_err(stream_error)?;
        Self::from_stream(rec, options)
    }

    /// A sink over a stream the caller made (e.g. `RecordingStreamBuilder::memory` in tests);
    /// the blueprint is sent here too.
    pub fn from_stream(rec: RecordingStream, options: RerunOptions) -> Result<Self, RerunError> {
        send_layout(&rec, blueprint(&options.levels, options.camera_frame), eye(&options))?;
        Self::init(rec, options)
    }

    fn init(rec: RecordingStream, options: RerunOptions) -> Result<Self, RerunError> {
        let up = match options.up {
            UpAxis::Y => rerun::ViewCoordinates::RIGHT_HAND_Y_UP(),
            UpAxis::Z => rerun::ViewCoordinates::RIGHT_HAND_Z_UP(),
        };
        rec.log_static("/world", &up)?;
        if options.camera_frame {
            rec.log_static(CAMERA_PATH, &rerun::ViewCoordinates::RDF())?;
        }
        rec.log_static(DROPS_PATH, &rerun::SeriesLines::new().with_names(["frames dropped"]))?;
        Ok(Self {
            rec,
            options,
            pinhole_for: None,
            camera: None,
            last_time: None,
            styled: Vec::new(),
        })
    }

    /// The underlying stream (to log more, or to flush).
    pub fn stream(&self) -> &RecordingStream {
        &self.rec
    }

    /// Waits up to `timeout` until everything logged so far reached the target (file written,
    /// viewer sent); a viewer that went away would otherwise block a shutdown forever.
    pub fn flush(&self, timeout: Duration) -> Result<(), RerunError> {
        Ok(self.rec.flush_with_timeout(timeout)?)
    }

    fn set_time(&mut self, sequence: u64, header: &Header) {
        let stamp = header.stamp.as_nanos();
        self.rec.set_time_sequence(FRAME, i64::try_from(sequence).unwrap_or(i64::MAX));
        self.rec.set_time(SENSOR_TIME, rerun::TimeCell::from_timestamp_nanos_since_epoch(stamp));
        self.last_time = Some((sequence, stamp));
    }

    /// Logs the input image (RGB8, row-major, `width × height × 3` bytes) and its camera.
    pub fn image(
        &mut self,
        rgb: &[u8],
        width: u32,
        height: u32,
        header: &Header,
        sequence: u64,
    ) -> Result<(), RerunError> {
        if rgb.len() != width as usize * height as usize * 3 {
            return Err(RerunError::BadImage { width, height, got: rgb.len() });
        }
        self.set_time(sequence, header);
        // The calibration given for images of this size, else the options', else nominal.
        let k = match self.camera {
            Some((k, w, h)) if (w, h) == (width, height) => k,
            _ => self.options.intrinsics.unwrap_or_else(|| Intrinsics::nominal(width, height)),
        };
        if self.pinhole_for != Some((width, height, k)) {
            // Column-major: the third column holds the principal point.
            let pinhole =
                rerun::Pinhole::new([[k.fx, 0.0, 0.0], [0.0, k.fy, 0.0], [k.cx, k.cy, 1.0]])
                    .with_resolution([width as f32, height as f32]);
            self.rec.log(IMAGE_PATH, &pinhole)?;
            self.pinhole_for = Some((width, height, k));
        }
        self.rec.log(IMAGE_PATH, &rerun::Image::from_rgb24(rgb.to_vec(), [width, height]))?;
        Ok(())
    }

    /// The camera of the next images of `width × height` (from `CameraInfo`), for the `Pinhole`
    /// that placed clouds project through.
    pub fn set_camera(&mut self, k: Intrinsics, width: u32, height: u32) {
        self.camera = Some((k, width, height));
    }

    /// Logs the total number of frames dropped so far, at the newest frame's time.
    pub fn drops(&mut self, n: u64) -> Result<(), RerunError> {
        if let Some((sequence, stamp)) = self.last_time {
            self.rec.set_time_sequence(FRAME, i64::try_from(sequence).unwrap_or(i64::MAX));
            self.rec
                .set_time(SENSOR_TIME, rerun::TimeCell::from_timestamp_nanos_since_epoch(stamp));
        }
        self.rec.log(DROPS_PATH, &rerun::Scalars::single(n as f64))?;
        Ok(())
    }

    fn style_series(&mut self, points: usize) -> Result<(), RerunError> {
        if self.styled.contains(&points) {
            return Ok(());
        }
        let index = self.styled.len();
        let [r, g, b] = LEVEL_COLORS[index % LEVEL_COLORS.len()];
        let style = |what: &str| {
            rerun::SeriesLines::new()
                .with_names([format!("{points} pts, {what}")])
                .with_colors([rerun::Color::from_rgb(r, g, b)])
        };
        self.rec.log_static(inference_latency_path(points), &style("inference"))?;
        self.rec.log_static(since_stamp_latency_path(points), &style("since stamp"))?;
        self.styled.push(points);
        Ok(())
    }

    /// Logs the detections mode's 2-D boxes on the input image, labelled with the detector's
    /// id (or the box's index) and best class.
    pub fn detections(
        &mut self,
        objects: &crate::pipeline::Objects,
        header: &Header,
        sequence: u64,
    ) -> Result<(), RerunError> {
        self.set_time(sequence, header);
        let (mut centers, mut sizes, mut labels) = (Vec::new(), Vec::new(), Vec::new());
        for (id, d) in objects.ids.iter().zip(&objects.detections) {
            let b = &d.bbox;
            centers.push([b.center.position.x as f32, b.center.position.y as f32]);
            sizes.push([b.size_x as f32, b.size_y as f32]);
            let class = d.results.first().map(|r| r.hypothesis.class_id.as_str()).unwrap_or("");
            let name = if d.id.is_empty() { id.to_string() } else { d.id.clone() };
            labels.push(if class.is_empty() { name } else { format!("{name} {class}") });
        }
        let boxes = rerun::Boxes2D::from_centers_and_sizes(centers, sizes)
            .with_labels(labels)
            .with_class_ids(objects.ids.iter().map(|&i| i as u16));
        self.rec.log(format!("{IMAGE_PATH}/detections"), &boxes)?;
        Ok(())
    }

    fn log_level(&mut self, level: &Level<'_>) -> Result<(), RerunError> {
        // By the level's size per object: a detections frame holds several objects.
        let n = level.size;
        self.style_series(n)?;
        self.set_time(level.sequence, level.header);
        let colors = |points: &[[f32; 3]], index: usize| -> Vec<rerun::Color> {
            match self.options.coloring {
                Coloring::ByLevel => {
                    let [r, g, b] = LEVEL_COLORS[index % LEVEL_COLORS.len()];
                    vec![rerun::Color::from_rgb(r, g, b)]
                }
                Coloring::ByHeight => height_colors(points, self.options.up.index()),
            }
        };
        let path = if level.placed { camera_cloud_path(n) } else { cloud_path(n) };
        match level.objects {
            None => {
                let points = rerun::Points3D::new(level.points.iter().copied())
                    .with_radii([point_radius(level.points)])
                    .with_colors(colors(level.points, level.index));
                self.rec.log(path, &points)?;
            }
            Some(objects) => {
                // The objects of the frame before must not linger beside this frame's.
                self.rec.log(path.clone(), &rerun::Clear::recursive())?;
                for (id, pts) in objects.ids.iter().zip(level.points.chunks(n.max(1))) {
                    let points = rerun::Points3D::new(pts.iter().copied())
                        .with_radii([point_radius(pts)])
                        .with_colors(colors(pts, *id as usize));
                    self.rec.log(format!("{path}/object_{id}"), &points)?;
                }
            }
        }

        self.rec.log(inference_latency_path(n), &rerun::Scalars::single(millis(level.elapsed)))?;
        let stamp = level.header.stamp.as_nanos();
        // A zero stamp means the source had none: there is no latency to speak of.
        if stamp != 0 {
            let now =
                SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0);
            let since = i64::try_from(now).unwrap_or(i64::MAX).saturating_sub(stamp);
            self.rec
                .log(since_stamp_latency_path(n), &rerun::Scalars::single(since as f64 / 1e6))?;
        }
        Ok(())
    }
}

impl Sink for RerunSink {
    fn name(&self) -> &str {
        "rerun"
    }

    fn level(&mut self, level: &Level<'_>) -> anyhow::Result<()> {
        Ok(self.log_level(level)?)
    }
}

fn millis(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// A scene-unit radius that makes a cloud of this many points read as a surface, whatever its
/// scale: about half the mean spacing of `n` points on a surface the size of the bounding box,
/// so neighbouring discs touch and denser levels get smaller points.
fn point_radius(points: &[[f32; 3]]) -> rerun::Radius {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in points.iter().filter(|p| p.iter().all(|c| c.is_finite())) {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let diag = (0..3).map(|a| (hi[a] - lo[a]).powi(2)).sum::<f32>().sqrt();
    let radius = 0.5 * diag / (points.len().max(1) as f32).sqrt();
    if radius.is_finite() && radius > 0.0 {
        rerun::Radius::new_scene_units(radius)
    } else {
        // Degenerate cloud (one point, all equal, all NaN): keep it visible on screen.
        rerun::Radius::new_ui_points(2.0)
    }
}

/// Per-point colours along `axis`, from the cloud's lowest to its highest point.
fn height_colors(points: &[[f32; 3]], axis: usize) -> Vec<rerun::Color> {
    let (lo, hi) = points
        .iter()
        .map(|p| p[axis])
        .filter(|h| h.is_finite())
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), h| (lo.min(h), hi.max(h)));
    let span = if hi > lo { hi - lo } else { 1.0 };
    points
        .iter()
        .map(|p| {
            let t = if p[axis].is_finite() { ((p[axis] - lo) / span).clamp(0.0, 1.0) } else { 0.0 };
            let [r, g, b] = ramp(t);
            rerun::Color::from_rgb(r, g, b)
        })
        .collect()
}

fn ramp(t: f32) -> [u8; 3] {
    let x = t * (RAMP.len() - 1) as f32;
    let i = (x.floor() as usize).min(RAMP.len() - 2);
    let f = x - i as f32;
    let (a, b) = (RAMP[i], RAMP[i + 1]);
    [0, 1, 2].map(|c| (f32::from(a[c]) + f * (f32::from(b[c]) - f32::from(a[c]))).round() as u8)
}

/// Camera image and one 3-D view per level side by side on top (each level alone, so none hides
/// another and each view frames its own cloud), the latency plots and the drop counter below. No
/// views of its own beyond these: what else is logged stays out until the user adds it.
pub fn blueprint(levels: &[usize], camera_frame: bool) -> Layout {
    const PAPER: [usize; 3] = [1024, 4096, 16384];
    let levels = if levels.is_empty() { &PAPER[..] } else { levels };
    let camera = Spatial2DView::new("camera").with_origin(IMAGE_PATH);
    let mut top: Vec<rerun::blueprint::ContainerLike> = vec![camera.into()];
    let mut views_3d = Vec::new();
    for &n in levels {
        // Placed clouds: out of the camera, with its frustum and image; else the object's frame.
        let view = if camera_frame {
            Spatial3DView::new(format!("{n} points, camera frame"))
                .with_origin(CAMERA_PATH)
                .with_contents([format!("{}/**", camera_cloud_path(n)), IMAGE_PATH.to_owned()])
        } else {
            Spatial3DView::new(format!("{n} points"))
                .with_origin("/world")
                .with_contents([cloud_path(n)])
        };
        let view: rerun::blueprint::ContainerLike = view.into();
        if let rerun::blueprint::ContainerLike::View(v) = &view {
            views_3d.push(v.blueprint_path().to_string());
        }
        top.push(view);
    }
    let inference = TimeSeriesView::new("inference latency per level (ms)")
        .with_origin("/latency/inference_ms")
        .with_contents(["/latency/inference_ms/**"]);
    let since_stamp = TimeSeriesView::new("latency since header stamp (ms)")
        .with_origin("/latency/since_stamp_ms")
        .with_contents(["/latency/since_stamp_ms/**"]);
    let drops =
        TimeSeriesView::new("frames dropped").with_origin(DROPS_PATH).with_contents([DROPS_PATH]);
    let top = Horizontal::new(top);
    let bottom = Horizontal::new([inference.into(), since_stamp.into(), drops.into()]);
    let blueprint =
        Blueprint::new(Vertical::new([top.into(), bottom.into()]).with_row_shares([3.0, 1.0]))
            .with_auto_views(false)
            // The views get the room; both panels open with one click.
            .with_time_panel(
                TimePanel::new().with_timeline(FRAME).with_state(PanelState::Collapsed),
            )
            .with_selection_panel(SelectionPanel::new().with_state(PanelState::Collapsed));
    Layout { blueprint, views_3d }
}

/// The blueprint and the ids of its 3-D views, which get an eye of their own.
pub struct Layout {
    pub blueprint: Blueprint,
    /// The blueprint-store path of each 3-D view (`/view/<id>`).
    pub views_3d: Vec<String>,
}

/// The eye each 3-D view opens with: in front, to the right and above, looking at the object's
/// centre from about three of its (unit) sizes away.
/// In the camera frame: just behind and above the camera, looking out along its axis.
fn eye(
    options: &RerunOptions,
) -> rerun::external::re_sdk_types::blueprint::archetypes::EyeControls3D {
    let (position, target, eye_up) = match (options.camera_frame, options.up) {
        (true, _) => ([0.0, -0.5, -1.5], [0.0, 0.0, 3.0], [0.0, -1.0, 0.0]),
        (false, UpAxis::Y) => ([1.2, 0.9, 1.6], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
        (false, UpAxis::Z) => ([1.6, -1.2, 0.9], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
    };
    rerun::external::re_sdk_types::blueprint::archetypes::EyeControls3D::new()
        .with_position(position)
        .with_look_target(target)
        .with_eye_up(eye_up)
}

/// Sends the layout with an explicit eye for each 3-D view. The viewer's automatic eye lands
/// inside flat clouds (a table top), and the Rust SDK (0.36) has no `EyeControls3D` setter on
/// `Spatial3DView` (the Python SDK's `eye_controls=`): so the blueprint is caught in a memory
/// stream, the eyes are logged where the Python SDK puts them (`view/<id>/EyeControls3D`) into
/// the same blueprint store, and all of it goes to the recording with the activation last.
fn send_layout(
    rec: &RecordingStream,
    layout: Layout,
    eye: rerun::external::re_sdk_types::blueprint::archetypes::EyeControls3D,
) -> Result<(), RerunError> {
    use rerun::blueprint::BlueprintActivation;
    use rerun::log::LogMsg;
    let activation = BlueprintActivation { make_active: true, make_default: true };
    let (catch, caught) = RecordingStreamBuilder::new(APPLICATION_ID).memory()?;
    layout.blueprint.send(&catch, activation)?;
    catch.flush_blocking()?;
    let (mut msgs, mut command) = (Vec::new(), None);
    for m in caught.take() {
        match m {
            LogMsg::BlueprintActivationCommand(c) => command = Some(c),
            m if m.store_id().is_blueprint() => msgs.push(m),
            _ => {} // the catching stream's own recording
        }
    }
    let Some(command) = command else {
        return Ok(layout.blueprint.send(rec, activation)?);
    };
    let (eyes, logged) = RecordingStreamBuilder::new(APPLICATION_ID).blueprint().memory()?;
    eyes.set_time_sequence("blueprint", 0);
    for id in &layout.views_3d {
        eyes.log(format!("{id}/EyeControls3D"), &eye)?;
    }
    eyes.flush_blocking()?;
    for mut m in logged.take() {
        if let LogMsg::ArrowMsg(..) = m {
            m.set_store_id(command.blueprint_id.clone());
            msgs.push(m);
        }
    }
    rec.send_blueprint(msgs, command);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn targets_parse_in_both_spellings() {
        assert_eq!("spawn".parse(), Ok(RerunTarget::Spawn));
        assert_eq!("connect".parse(), Ok(RerunTarget::Connect(DEFAULT_CONNECT_URL.to_owned())));
        assert_eq!(
            "connect=127.0.0.1:9000".parse(),
            Ok(RerunTarget::Connect("rerun+http://127.0.0.1:9000/proxy".to_owned()))
        );
        assert_eq!(
            "connect:rerun+http://127.0.0.1:9877/proxy".parse(),
            Ok(RerunTarget::Connect("rerun+http://127.0.0.1:9877/proxy".to_owned()))
        );
        assert_eq!("save=out.rrd".parse(), Ok(RerunTarget::Save("out.rrd".into())));
        assert_eq!("save:/tmp/a b.rrd".parse(), Ok(RerunTarget::Save("/tmp/a b.rrd".into())));
        // Only the first separator splits: the rest belongs to the path.
        assert_eq!("save=C:/x.rrd".parse(), Ok(RerunTarget::Save("C:/x.rrd".into())));
    }

    #[test]
    fn bad_targets_say_what_is_accepted() {
        assert_eq!("".parse::<RerunTarget>(), Err(RerunTargetError::Empty));
        assert_eq!("save".parse::<RerunTarget>(), Err(RerunTargetError::MissingPath));
        assert_eq!("save=".parse::<RerunTarget>(), Err(RerunTargetError::MissingPath));
        let e = "serve".parse::<RerunTarget>().unwrap_err().to_string();
        assert!(e.contains("spawn, connect, connect=ADDR or save=PATH"), "{e}");
        let e = "connect=rerun+http://127.0.0.1:9876/catalog".parse::<RerunTarget>().unwrap_err();
        assert!(matches!(e, RerunTargetError::BadAddress { .. }), "{e}");
    }

    #[test]
    fn targets_round_trip_through_display() {
        for t in [
            RerunTarget::Spawn,
            RerunTarget::Connect(DEFAULT_CONNECT_URL.into()),
            RerunTarget::Save("a.rrd".into()),
        ] {
            assert_eq!(t.to_string().parse(), Ok(t));
        }
    }

    #[test]
    fn nominal_camera_has_sixty_degrees_across() {
        let k = Intrinsics::nominal(640, 480);
        let hfov = 2.0 * (320.0 / k.fx).atan();
        assert!((hfov.to_degrees() - 60.0).abs() < 1e-3);
        assert_eq!((k.cx, k.cy), (320.0, 240.0));
    }

    #[test]
    fn every_3d_view_gets_an_eye() {
        for camera_frame in [false, true] {
            let layout = blueprint(&[], camera_frame);
            assert_eq!(layout.views_3d.len(), 3);
            let paths = &layout.views_3d;
            assert!(
                paths.iter().all(|p| p.trim_start_matches('/').starts_with("view/")),
                "{paths:?}"
            );
        }
    }

    #[test]
    fn denser_levels_get_smaller_points() {
        let cloud = |n: usize| -> Vec<[f32; 3]> {
            (0..n).map(|i| [(i % 7) as f32 / 6.0, (i % 5) as f32 / 4.0, 0.0]).collect()
        };
        let r: Vec<f32> = [1024, 4096, 16384]
            .map(|n| point_radius(&cloud(n)).scene_units().unwrap_or(0.0))
            .to_vec();
        assert!(r[0] > r[1] && r[1] > r[2] && r[2] > 0.0, "{r:?}");
    }

    #[test]
    fn height_ramp_runs_low_to_high() {
        let c = height_colors(&[[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, f32::NAN, 0.0]], 1);
        assert_eq!(c[0].to_array()[..3], RAMP[0]);
        assert_eq!(c[1].to_array()[..3], RAMP[RAMP.len() - 1]);
        assert_eq!(c[2].to_array()[..3], RAMP[0]);
    }
}
