//! `densepcr data sample-bag`: a small camera bag of rendered test-split objects, as a camera
//! driver would record it (raw `rgb8` on `/camera/image_raw`, JPEG on
//! `/camera/image_raw/compressed`, and `/camera/camera_info`), for the demo, replay and tests.
//! With `--objects N` (N ≥ 2) each frame shows N test-split objects side by side, and
//! `/detections` (`vision_msgs/msg/Detection2DArray`) gives each object's tight pixel box and
//! category, as a 2-D detector would publish them.
//!
//! Deterministic: the same source and options give the same bag, byte for byte.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use densepcr_bags::qos::Qos;
use densepcr_bags::{BagWriter, Kind, WriterOptions};
use densepcr_model::data::cache::{BuildParams, process_mesh};
use densepcr_model::data::{MeshSource, ProceduralSource, Sh3dSource, Split};
use densepcr_msgs::builtin_interfaces::Time;
use densepcr_msgs::sensor_msgs::{CameraInfo, CompressedImage, Image};
use densepcr_msgs::std_msgs::Header;
use densepcr_msgs::vision_msgs::{
    BoundingBox2D, Detection2D, Detection2DArray, ObjectHypothesis, ObjectHypothesisWithPose,
    Point2D, Pose2D,
};

#[derive(Debug, Args)]
pub struct SampleBagArgs {
    /// Output `.mcap` file.
    #[arg(long, short)]
    pub out: PathBuf,
    /// Mesh source: `sh3d` (Sweet Home 3D test-split models) or `procedural` (no files needed).
    #[arg(long, default_value = "sh3d")]
    pub source: String,
    /// Folder of the Sweet Home 3D `.sh3f` libraries (default: the system package's).
    #[arg(long)]
    pub sh3d_dir: Option<PathBuf>,
    /// Frames (`--objects` objects each, from different categories where possible).
    #[arg(long, default_value_t = 8)]
    pub frames: usize,
    /// Objects per frame, side by side in equal cells across the image, each rendered into a
    /// square of side min(height, width / N) − 8 centred in its cell (so they never overlap).
    /// Frame f shows the picked models f·N … f·N + N − 1. N ≥ 2 also writes `/detections`,
    /// and camera_info is then nominal (each object has its own camera: the first one's focal
    /// length, the image centre). The default size stays 320×240; give N ≥ 2 a wider image,
    /// e.g. `--objects 3 --width 480 --height 200`.
    #[arg(long, default_value_t = 1)]
    pub objects: usize,
    /// Write `/detections` (vision_msgs/msg/Detection2DArray: each object's tight box of
    /// non-white pixels, id = its index in the frame, class_id = its category, score 1) also
    /// with one object per frame (always on with `--objects` ≥ 2).
    #[arg(long)]
    pub detections: bool,
    /// Frame rate of the recorded stamps.
    #[arg(long, default_value_t = 2.0)]
    pub rate: f64,
    /// Image width and height (one object is rendered into the centred square).
    #[arg(long, default_value_t = 320)]
    pub width: u32,
    #[arg(long, default_value_t = 240)]
    pub height: u32,
    /// JPEG quality of the compressed topic.
    #[arg(long, default_value_t = 90)]
    pub jpeg_quality: u8,
}

/// First stamp of the bag (fixed, so the bag is reproducible).
const START_NS: i64 = 1_765_000_000_000_000_000;

/// `n` test-split models, one per category round-robin, in a fixed order.
pub(crate) fn pick(source: &dyn MeshSource, n: usize) -> Vec<usize> {
    let mut by_cat: std::collections::BTreeMap<&str, Vec<usize>> = Default::default();
    for (i, m) in source.models().iter().enumerate() {
        if m.split() == Split::Test {
            by_cat.entry(m.category.as_str()).or_default().push(i);
        }
    }
    let mut out = Vec::new();
    let mut round = 0;
    while out.len() < n && by_cat.values().any(|v| v.len() > round) {
        for v in by_cat.values() {
            if let Some(&i) = v.get(round)
                && out.len() < n
            {
                out.push(i);
            }
        }
        round += 1;
    }
    out
}

/// Gap, in pixels, between the squares of side-by-side objects (split around each square).
const MARGIN: u32 = 8;

/// The side of each object's square and the squares' top-left corners. One object fills the
/// centred square (the layout of the shipped sample bag); N ≥ 2 get equal cells across the
/// image, each square centred in its cell and vertically in the image.
fn layout(width: u32, height: u32, n: u32) -> (u32, Vec<(u32, u32)>) {
    if n <= 1 {
        let side = width.min(height);
        return (side, vec![((width - side) / 2, (height - side) / 2)]);
    }
    let cell = width / n;
    let side = height.min(cell).saturating_sub(MARGIN);
    let left = (width - cell * n) / 2 + (cell - side) / 2;
    let top = (height - side) / 2;
    (side, (0..n).map(|k| (left + k * cell, top)).collect())
}

/// The tight box `(x_min, y_min, x_max, y_max)`, inclusive, of a view's non-white pixels (the
/// renderer's background is pure white), or `None` if every pixel is white.
fn tight_box(view: &image::RgbImage) -> Option<(u32, u32, u32, u32)> {
    let mut b: Option<(u32, u32, u32, u32)> = None;
    for (x, y, p) in view.enumerate_pixels() {
        if p.0 != [255, 255, 255] {
            b = Some(match b {
                None => (x, y, x, y),
                Some((x0, y0, x1, y1)) => (x0.min(x), y0.min(y), x1.max(x), y1.max(y)),
            });
        }
    }
    b
}

/// `frames × objects` test-split models ([`pick`]), or why there are too few.
pub(crate) fn pick_for(
    source: &dyn MeshSource,
    frames: usize,
    objects: usize,
) -> Result<Vec<usize>> {
    let models = pick(source, frames.saturating_mul(objects));
    if models.is_empty() {
        bail!("the source has no test-split models");
    }
    if models.len() < objects {
        bail!("the source has {} test-split models, fewer than --objects {objects}", models.len());
    }
    Ok(models)
}

/// The mesh source of `--source` (`sh3d`, with `--sh3d-dir`, or `procedural`).
pub(crate) fn open_source(
    name: &str,
    sh3d_dir: Option<&std::path::Path>,
) -> Result<Box<dyn MeshSource>> {
    Ok(match name {
        "sh3d" => Box::new(Sh3dSource::open(sh3d_dir).context("opening the Sweet Home 3D libraries (apt-get install sweethome3d-furniture, or --source procedural)")?),
        "procedural" => Box::new(ProceduralSource::new(0, 40)),
        other => bail!("unknown --source {other:?} (sh3d, procedural)"),
    })
}

/// A distortion-free pinhole `CameraInfo` (plumb_bob, zero D, identity R, P = [K | 0]).
pub fn pinhole_info(
    header: &Header,
    width: u32,
    height: u32,
    [fx, fy, cx, cy]: [f64; 4],
) -> CameraInfo {
    CameraInfo {
        header: header.clone(),
        height,
        width,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        ..CameraInfo::default()
    }
}

/// An `rgb8` `Image` of `img`.
pub(crate) fn rgb8(header: &Header, img: &image::RgbImage) -> Image {
    Image {
        header: header.clone(),
        height: img.height(),
        width: img.width(),
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: img.width() * 3,
        data: img.as_raw().clone(),
    }
}

/// A detection of `class` (score 1) with the box of top-left `(x0, y0)` and size `w × h`.
pub fn detection(
    header: &Header,
    id: String,
    class: &str,
    [x0, y0, w, h]: [f64; 4],
) -> Detection2D {
    Detection2D {
        header: header.clone(),
        results: vec![ObjectHypothesisWithPose {
            hypothesis: ObjectHypothesis { class_id: class.to_owned(), score: 1.0 },
            ..ObjectHypothesisWithPose::default()
        }],
        bbox: BoundingBox2D {
            center: Pose2D { position: Point2D { x: x0 + w / 2.0, y: y0 + h / 2.0 }, theta: 0.0 },
            size_x: w,
            size_y: h,
        },
        id,
    }
}

pub fn run(args: &SampleBagArgs) -> Result<()> {
    if args.frames == 0 || !(args.rate > 0.0 && args.rate.is_finite()) {
        bail!("--frames must be positive and --rate a positive number");
    }
    let n = u32::try_from(args.objects)
        .ok()
        .filter(|&n| n >= 1)
        .context("--objects must be positive")?;
    let min_width = n.saturating_mul(32 + MARGIN);
    if n > 1 && args.width < min_width {
        bail!("--width {} is too narrow for {n} objects (at least {min_width})", args.width);
    }
    let (side, corners) = layout(args.width, args.height, n);
    if side < 32 {
        bail!("images must be at least 32 pixels on each side (each object's square too)");
    }
    let with_detections = n > 1 || args.detections;
    let source = open_source(&args.source, args.sh3d_dir.as_deref())?;
    let models = pick_for(source.as_ref(), args.frames, args.objects)?;
    let params = BuildParams {
        views: 1,
        points: 256,
        surface_samples: 1024,
        image_size: side,
        supersample: 3,
        ..BuildParams::default()
    };
    let mut w = BagWriter::create(&args.out, WriterOptions::default())
        .with_context(|| format!("creating {}", args.out.display()))?;
    let raw = w.add_topic("/camera/image_raw", Kind::Image, &[Qos::sensor_data()])?;
    let jpeg =
        w.add_topic("/camera/image_raw/compressed", Kind::CompressedImage, &[Qos::sensor_data()])?;
    let info = w.add_topic("/camera/camera_info", Kind::CameraInfo, &[Qos::sensor_data()])?;
    let dets = if with_detections {
        Some(w.add_topic("/detections", Kind::Detection2DArray, &[Qos::reliable(10)])?)
    } else {
        None
    };
    let period_ns = (1e9 / args.rate) as i64;
    for frame in 0..args.frames {
        let stamp = Time::from_nanos(START_NS + frame as i64 * period_ns);
        let header = Header { stamp, frame_id: "camera_optical_frame".into() };
        // The renders fill their squares; the rest of the wider frame is white, as a camera
        // looking at objects on a white table would see it after cropping.
        let mut img =
            image::RgbImage::from_pixel(args.width, args.height, image::Rgb([255, 255, 255]));
        let mut intrinsics = None;
        let mut detections = Vec::with_capacity(corners.len());
        let mut placed = Vec::with_capacity(corners.len());
        for (k, &(x0, y0)) in corners.iter().enumerate() {
            let index = models[(frame * args.objects + k) % models.len()];
            let m = &source.models()[index];
            let loaded = source.load(index).with_context(|| format!("loading {}", m.id))?;
            let out = process_mesh(&m.id, loaded.mesh, &params)
                .with_context(|| format!("rendering {}", m.id))?;
            let (view, record) =
                out.views.first().zip(out.records.first()).context("no view rendered")?;
            image::imageops::overlay(&mut img, view, i64::from(x0), i64::from(y0));
            if intrinsics.is_none() {
                let k =
                    record.camera.as_ref().context("rendered view without a camera")?.intrinsics;
                intrinsics = Some((k, x0, y0));
            }
            let bbox = if with_detections {
                let (bx0, by0, bx1, by1) = tight_box(view)
                    .with_context(|| format!("{} rendered as white on white", m.id))?;
                Some((x0 + bx0, y0 + by0, x0 + bx1, y0 + by1))
            } else {
                None
            };
            if let Some((bx0, by0, bx1, by1)) = bbox {
                // Pixel (x, y) covers [x, x + 1) × [y, y + 1).
                let (bw, bh) = (f64::from(bx1 - bx0 + 1), f64::from(by1 - by0 + 1));
                detections.push(detection(
                    &header,
                    k.to_string(),
                    &m.category,
                    [f64::from(bx0), f64::from(by0), bw, bh],
                ));
            }
            placed.push((m, bbox));
        }
        let (k, x0, y0) = intrinsics.context("no object rendered")?;
        let (fx, fy) = (k[0][0], k[1][1]);
        // One object: its render's camera, shifted to the centred square. Side by side, each
        // object has its own camera; camera_info is nominal: the first object's focal length
        // and the image centre.
        let (cx, cy) = if n == 1 {
            (k[0][2] + f64::from(x0), k[1][2] + f64::from(y0))
        } else {
            (f64::from(args.width) / 2.0, f64::from(args.height) / 2.0)
        };
        let cam_info = pinhole_info(&header, args.width, args.height, [fx, fy, cx, cy]);
        let image_msg = rgb8(&header, &img);
        let mut jpeg_bytes = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg_bytes, args.jpeg_quality)
            .encode_image(&img)
            .context("JPEG encoding")?;
        let compressed = CompressedImage {
            header: header.clone(),
            format: "rgb8; jpeg compressed bgr8".into(),
            data: jpeg_bytes,
        };
        // Receive time = stamp + a nominal 5 ms driver latency.
        let log = u64::try_from(stamp.as_nanos() + 5_000_000).unwrap_or(0);
        w.write(info, &cam_info, log)?;
        w.write(raw, &image_msg, log)?;
        w.write(jpeg, &compressed, log)?;
        if let Some(dets) = dets {
            w.write(dets, &Detection2DArray { header, detections }, log)?;
        }
        match placed.as_slice() {
            [(m, None)] => println!(
                "frame {frame}: {} ({}, {}) at {}.{:09}",
                m.name, m.category, m.id, stamp.sec, stamp.nanosec
            ),
            _ => {
                println!("frame {frame} at {}.{:09}:", stamp.sec, stamp.nanosec);
                for (k, (m, b)) in placed.iter().enumerate() {
                    let (x0, y0, x1, y1) = b.unwrap_or_default();
                    println!(
                        "  {k}: {} ({}, {}) box x {x0}..={x1}, y {y0}..={y1} ({}×{} px)",
                        m.name,
                        m.category,
                        m.id,
                        x1 - x0 + 1,
                        y1 - y0 + 1
                    );
                }
            }
        }
    }
    let summary = w.finish()?;
    println!("wrote {} ({} messages)", args.out.display(), summary.messages);
    Ok(())
}
