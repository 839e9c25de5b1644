//! `densepcr data sample-bag`: a small camera bag of rendered test-split objects, as a camera
//! driver would record it (raw `rgb8` on `/camera/image_raw`, JPEG on
//! `/camera/image_raw/compressed`, and `/camera/camera_info`), for the demo, replay and tests.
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
    /// Frames (one object each, from different categories where possible).
    #[arg(long, default_value_t = 8)]
    pub frames: usize,
    /// Frame rate of the recorded stamps.
    #[arg(long, default_value_t = 2.0)]
    pub rate: f64,
    /// Image width and height (the object is rendered into the centred square).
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
fn pick(source: &dyn MeshSource, n: usize) -> Vec<usize> {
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

pub fn run(args: &SampleBagArgs) -> Result<()> {
    if args.frames == 0 || !(args.rate > 0.0 && args.rate.is_finite()) {
        bail!("--frames must be positive and --rate a positive number");
    }
    let side = args.width.min(args.height);
    if side < 32 {
        bail!("images must be at least 32 pixels on each side");
    }
    let source: Box<dyn MeshSource> = match args.source.as_str() {
        "sh3d" => Box::new(Sh3dSource::open(args.sh3d_dir.as_deref()).context("opening the Sweet Home 3D libraries (apt-get install sweethome3d-furniture, or --source procedural)")?),
        "procedural" => Box::new(ProceduralSource::new(0, 40)),
        other => bail!("unknown --source {other:?} (sh3d, procedural)"),
    };
    let models = pick(source.as_ref(), args.frames);
    if models.is_empty() {
        bail!("the source has no test-split models");
    }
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
    let period_ns = (1e9 / args.rate) as i64;
    for frame in 0..args.frames {
        let index = models[frame % models.len()];
        let m = &source.models()[index];
        let loaded = source.load(index).with_context(|| format!("loading {}", m.id))?;
        let out = process_mesh(&m.id, loaded.mesh, &params)
            .with_context(|| format!("rendering {}", m.id))?;
        let (view, record) =
            out.views.first().zip(out.records.first()).context("no view rendered")?;
        // The render fills the centred square; the rest of the wider frame is white, as a
        // camera looking at an object on a white table would see it after cropping.
        let mut img =
            image::RgbImage::from_pixel(args.width, args.height, image::Rgb([255, 255, 255]));
        let (x0, y0) = ((args.width - side) / 2, (args.height - side) / 2);
        image::imageops::overlay(&mut img, view, i64::from(x0), i64::from(y0));
        let stamp = Time::from_nanos(START_NS + frame as i64 * period_ns);
        let header = Header { stamp, frame_id: "camera_optical_frame".into() };
        let k = record.camera.as_ref().context("rendered view without a camera")?.intrinsics;
        let (fx, fy, cx, cy) = (k[0][0], k[1][1], k[0][2] + f64::from(x0), k[1][2] + f64::from(y0));
        let cam_info = CameraInfo {
            header: header.clone(),
            height: args.height,
            width: args.width,
            distortion_model: "plumb_bob".into(),
            d: vec![0.0; 5],
            k: [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
            ..CameraInfo::default()
        };
        let image_msg = Image {
            header: header.clone(),
            height: args.height,
            width: args.width,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: args.width * 3,
            data: img.as_raw().clone(),
        };
        let mut jpeg_bytes = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg_bytes, args.jpeg_quality)
            .encode_image(&img)
            .context("JPEG encoding")?;
        let compressed = CompressedImage {
            header,
            format: "rgb8; jpeg compressed bgr8".into(),
            data: jpeg_bytes,
        };
        // Receive time = stamp + a nominal 5 ms driver latency.
        let log = u64::try_from(stamp.as_nanos() + 5_000_000).unwrap_or(0);
        w.write(info, &cam_info, log)?;
        w.write(raw, &image_msg, log)?;
        w.write(jpeg, &compressed, log)?;
        println!(
            "frame {frame}: {} ({}, {}) at {}.{:09}",
            m.name, m.category, m.id, stamp.sec, stamp.nanosec
        );
    }
    let summary = w.finish()?;
    println!("wrote {} ({} messages)", args.out.display(), summary.messages);
    Ok(())
}
