//! `densepcr infer`: reconstruct the clouds of image files, one folder per image.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use anyhow::{Context, Result};
use clap::Args;
use densepcr_msgs::std_msgs::Header;
use densepcr_node::input::{InputImage, prepare};
use densepcr_node::launch::Launch;
use densepcr_node::pipeline::{Level, Sink};
use densepcr_node::pointfile::{self, Format};

#[derive(Debug, Args)]
pub struct InferArgs {
    /// Image files (PNG or JPEG, any size: cropped and resized as the node does, by its `roi`).
    #[arg(required = true)]
    pub images: Vec<PathBuf>,
    /// Output directory: one folder per image holding every level (`points_1024.ply`, …).
    #[arg(long)]
    pub out: PathBuf,
    /// Point file format.
    #[arg(long, value_enum, default_value_t = Format::Ply)]
    pub format: Format,
    /// Model checkpoint.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Also write `OUT/grid.png`: one row per image, the input beside every level seen from the
    /// front left (the first row of each preview.png), for a model card or a quick look.
    #[arg(long)]
    pub grid: bool,
    /// Also log every image and level to Rerun: `spawn`, `connect[=HOST:PORT]` or `save=PATH`.
    #[cfg(feature = "rerun")]
    #[arg(long, value_name = "TARGET")]
    pub rerun: Option<densepcr_node::rerun_sink::RerunTarget>,
    /// The node's ROS arguments, last on the line: `--ros-args -p roi:=[x,y,w,h] -p
    /// levels:=[…] -p transform:=[…] -p frame_id:=… --params-file F`. Each image is processed as
    /// `densepcr node` with these arguments would process it (files per published level).
    #[arg(long = "ros-args", num_args = 0.., allow_hyphen_values = true, value_name = "ARGS")]
    pub ros_args: Option<Vec<String>>,
}

/// The Rerun sink shared between the pipeline (levels) and the loop (images).
#[cfg(feature = "rerun")]
struct SharedRerun(Arc<Mutex<densepcr_node::rerun_sink::RerunSink>>);

#[cfg(feature = "rerun")]
impl Sink for SharedRerun {
    fn name(&self) -> &str {
        "rerun"
    }
    fn level(&mut self, level: &Level<'_>) -> Result<()> {
        match self.0.lock() {
            Ok(mut r) => r.level(level),
            Err(_) => anyhow::bail!("rerun sink poisoned"),
        }
    }
}

/// Collects the levels of one frame.
struct Collect(Arc<Mutex<Vec<Vec<[f32; 3]>>>>);

impl Sink for Collect {
    fn name(&self) -> &str {
        "files"
    }
    fn level(&mut self, level: &Level<'_>) -> Result<()> {
        if let Ok(mut v) = self.0.lock() {
            v.push(level.points.to_vec());
        }
        Ok(())
    }
}

/// Side of one tile of the preview.
const TILE: u32 = 256;

/// The input beside every level, each seen from two viewpoints (front-left and back-right),
/// drawn by the project's own point renderer.
pub fn preview(input: &image::RgbImage, levels: &[Vec<[f32; 3]>]) -> image::RgbImage {
    use densepcr_model::data::Camera;
    use densepcr_model::data::render::{Background, RenderOptions, render_points_preview};
    let cols = 1 + levels.len() as u32;
    let mut canvas =
        image::RgbImage::from_pixel(cols * TILE, 2 * TILE, image::Rgb([255, 255, 255]));
    let big = image::imageops::resize(input, TILE, TILE, image::imageops::FilterType::Nearest);
    image::imageops::overlay(&mut canvas, &big, 0, 0);
    for (row, azimuth) in [30.0, 210.0].into_iter().enumerate() {
        let cam = Camera::look_at_origin(azimuth, 20.0, 2.4, 35.0, TILE, TILE);
        for (i, pts) in levels.iter().enumerate() {
            // Smaller discs for denser levels, so each level reads as a surface.
            let radius = 2.0 / (1.0 + i as f32 * 0.6);
            let tile = render_points_preview(
                pts,
                &cam,
                radius,
                &Background::White,
                &RenderOptions { supersample: 2 },
            );
            image::imageops::overlay(
                &mut canvas,
                &tile,
                i64::from((1 + i as u32) * TILE),
                i64::from(row as u32 * TILE),
            );
        }
    }
    canvas
}

pub fn run(args: &InferArgs) -> Result<()> {
    let launch = Launch::from_ros_args(args.ros_args.as_deref().unwrap_or_default())?;
    let (mut pipeline, settings) = launch.pipeline(args.checkpoint.clone())?;
    let levels = Arc::new(Mutex::new(Vec::new()));
    pipeline.add_sink(Box::new(Collect(levels.clone())));
    #[cfg(feature = "rerun")]
    let rerun = match &args.rerun {
        Some(target) => {
            let sink = densepcr_node::rerun_sink::RerunSink::new(target, Default::default())
                .context("rerun")?;
            let shared = Arc::new(Mutex::new(sink));
            pipeline.add_sink(Box::new(SharedRerun(shared.clone())));
            Some(shared)
        }
        None => None,
    };
    let sizes: Vec<usize> = {
        let all = pipeline.level_sizes();
        launch.params.level_indices(&all)?.into_iter().map(|i| all[i]).collect()
    };
    let mut grid: Vec<image::RgbImage> = Vec::new();
    for (seq, image) in args.images.iter().enumerate() {
        let stem = image
            .file_stem()
            .map_or_else(|| format!("image{seq}"), |s| s.to_string_lossy().into_owned());
        let msg =
            InputImage::from_file(image, Header { frame_id: stem.clone(), ..Header::default() })
                .with_context(|| format!("reading {}", image.display()))?;
        let prepared =
            prepare(&msg, seq as u64, &settings).with_context(|| format!("{}", image.display()))?;
        let dir = args.out.join(&stem);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        if let Ok(mut v) = levels.lock() {
            v.clear();
        }
        let frame = prepared.frame;
        #[cfg(feature = "rerun")]
        if let Some(r) = &rerun
            && let Ok(mut r) = r.lock()
        {
            let crop = &prepared.crop;
            r.image(crop.as_raw(), crop.width(), crop.height(), &frame.header, frame.sequence)
                .context("rerun")?;
        }
        pipeline.process(&frame)?;
        let got = levels.lock().map(|v| v.clone()).unwrap_or_default();
        for (pts, n) in got.iter().zip(&sizes) {
            let file = dir.join(format!("points_{n}.{}", args.format.extension()));
            pointfile::write(&file, pts, args.format)
                .with_context(|| format!("writing {}", file.display()))?;
        }
        let png = dir.join("preview.png");
        let view = preview(&prepared.crop, &got);
        view.save(&png).with_context(|| format!("writing {}", png.display()))?;
        if args.grid {
            grid.push(image::imageops::crop_imm(&view, 0, 0, view.width(), TILE).to_image());
        }
        println!("{} → {} ({} levels, preview.png)", image.display(), dir.display(), got.len());
    }
    if let Some(first) = grid.first() {
        let mut canvas = image::RgbImage::from_pixel(
            first.width(),
            TILE * grid.len() as u32,
            image::Rgb([255, 255, 255]),
        );
        for (i, row) in grid.iter().enumerate() {
            image::imageops::overlay(&mut canvas, row, 0, i64::from(i as u32 * TILE));
        }
        let png = args.out.join("grid.png");
        canvas.save(&png).with_context(|| format!("writing {}", png.display()))?;
        println!("grid of {} image(s) → {}", grid.len(), png.display());
    }
    #[cfg(feature = "rerun")]
    if let Some(r) = rerun {
        drop(pipeline);
        if let Ok(r) = r.lock() {
            r.flush(std::time::Duration::from_secs(10)).context("rerun")?;
        }
    }
    Ok(())
}
