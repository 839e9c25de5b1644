//! `densepcr data scene-bag`: a camera bag of rendered scenes with everything a placement test
//! needs: several test-split objects standing on a floor at their catalogue sizes, seen by one
//! calibrated camera, with the true `CameraInfo`, an aligned depth image (`16UC1`, mm, as
//! RealSense-style drivers publish it), each object's 2-D detection, and each object's true
//! surface points in the camera's optical frame (`/ground_truth/points`, `PointCloud2` with an
//! `id` field per object, metres).
//!
//! Topics: `/camera/image_raw` (rgb8), `/camera/camera_info`, `/camera/depth/image_raw`,
//! `/detections`, `/ground_truth/points`. Deterministic: the same options give the same bag.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use densepcr_bags::qos::Qos;
use densepcr_bags::{BagWriter, Kind, WriterOptions};
use densepcr_model::data::TriMesh;
use densepcr_model::data::cache::{BuildParams, process_mesh};
use densepcr_model::data::camera::Camera;
use densepcr_model::data::render::{Background, Light, RenderOptions, render_mesh_with_depth};
use densepcr_model::data::rng::Rng;
use densepcr_msgs::builtin_interfaces::Time;
use densepcr_msgs::cloud::to_point_cloud2_with_ids;
use densepcr_msgs::sensor_msgs::Image;
use densepcr_msgs::std_msgs::Header;
use densepcr_msgs::vision_msgs::Detection2DArray;

use crate::sample_bag::{detection, open_source, pinhole_info, rgb8};

#[derive(Debug, Args)]
pub struct SceneBagArgs {
    /// Output `.mcap` file.
    #[arg(long, short)]
    pub out: PathBuf,
    /// Mesh source: `sh3d` (Sweet Home 3D test-split models) or `procedural`.
    #[arg(long, default_value = "sh3d")]
    pub source: String,
    /// Folder of the Sweet Home 3D `.sh3f` libraries (default: the system package's).
    #[arg(long)]
    pub sh3d_dir: Option<PathBuf>,
    /// Frames (each a new scene of `--objects` objects).
    #[arg(long, default_value_t = 4)]
    pub frames: usize,
    /// Objects per scene, side by side on the floor.
    #[arg(long, default_value_t = 3)]
    pub objects: usize,
    #[arg(long, default_value_t = 640)]
    pub width: u32,
    #[arg(long, default_value_t = 400)]
    pub height: u32,
    /// Frame rate of the recorded stamps.
    #[arg(long, default_value_t = 2.0)]
    pub rate: f64,
    /// Seed of the objects' turns and places.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// First stamp of the bag (fixed, so the bag is reproducible).
const START_NS: i64 = 1_766_000_000_000_000_000;
/// The camera's vertical field of view, degrees.
const FOV_DEG: f64 = 50.0;
/// The camera's elevation above the floor's plane, degrees.
const ELEVATION_DEG: f64 = 15.0;

/// One object of a scene: the model, its pose (size in metres, yaw, position of its centre in
/// the scene's frame) and its unit cloud.
struct Placed {
    name: String,
    category: String,
    mesh: TriMesh,
    points: Vec<[f32; 3]>,
}

/// `size · R_y(yaw) · p + t`.
fn pose(p: [f32; 3], size: f32, yaw: f32, t: [f32; 3]) -> [f32; 3] {
    let (s, c) = yaw.sin_cos();
    let (x, z) = (c * p[0] + s * p[2], -s * p[0] + c * p[2]);
    [size * x + t[0], size * p[1] + t[1], size * z + t[2]]
}

pub fn run(args: &SceneBagArgs) -> Result<()> {
    if args.frames == 0 || args.objects == 0 || !(args.rate > 0.0 && args.rate.is_finite()) {
        bail!("--frames and --objects must be positive and --rate a positive number");
    }
    if args.width < 64 || args.height < 64 {
        bail!("images must be at least 64 pixels on each side");
    }
    let source = open_source(&args.source, args.sh3d_dir.as_deref())?;
    let models = crate::sample_bag::pick_for(source.as_ref(), args.frames, args.objects)?;
    let params = BuildParams {
        views: 1,
        points: 1024,
        surface_samples: 8000,
        image_size: 64,
        supersample: 1,
        ..BuildParams::default()
    };
    let mut w = BagWriter::create(&args.out, WriterOptions::default())
        .with_context(|| format!("creating {}", args.out.display()))?;
    let raw = w.add_topic("/camera/image_raw", Kind::Image, &[Qos::sensor_data()])?;
    let info = w.add_topic("/camera/camera_info", Kind::CameraInfo, &[Qos::sensor_data()])?;
    let depth_t = w.add_topic("/camera/depth/image_raw", Kind::Image, &[Qos::sensor_data()])?;
    let dets = w.add_topic("/detections", Kind::Detection2DArray, &[Qos::reliable(10)])?;
    let truth = w.add_topic("/ground_truth/points", Kind::PointCloud2, &[Qos::reliable(5)])?;
    let period_ns = (1e9 / args.rate) as i64;
    let mut rng = Rng::new(args.seed ^ 0x5CE7_E0B5);
    for frame in 0..args.frames {
        let stamp = Time::from_nanos(START_NS + frame as i64 * period_ns);
        let header = Header { stamp, frame_id: "camera_optical_frame".into() };
        let mut objects = Vec::with_capacity(args.objects);
        for k in 0..args.objects {
            let index = models[(frame * args.objects + k) % models.len()];
            let m = &source.models()[index];
            let loaded = source.load(index).with_context(|| format!("loading {}", m.id))?;
            let out = process_mesh(&m.id, loaded.mesh, &params)
                .with_context(|| format!("preparing {}", m.id))?;
            objects.push((m.clone(), out));
        }
        // Catalogue sizes (longest side, metres), side by side on the floor (y = 0) with gaps.
        let sizes: Vec<f32> = objects
            .iter()
            .map(|(m, _)| {
                m.size_cm
                    .map_or(0.6, |s| s.iter().copied().fold(0.0, f32::max) / 100.0)
                    .clamp(0.2, 1.6)
            })
            .collect();
        let gap = 0.25f32;
        let total: f32 = sizes.iter().sum::<f32>() + gap * (sizes.len() - 1) as f32;
        let mut x = -total / 2.0;
        let mut world = TriMesh::default();
        let mut placed = Vec::with_capacity(objects.len());
        for ((m, out), &size) in objects.iter().zip(&sizes) {
            let yaw = rng.range(-45.0, 45.0).to_radians() as f32;
            let (lo, _) = out.mesh.bbox().context("an empty mesh")?;
            let z = rng.range(-0.3, 0.3) as f32;
            // Centre of the unit box over the floor; the object's bottom on it.
            let t = [x + size / 2.0, -size * lo[1], z];
            x += size + gap;
            let mut mesh = out.mesh.clone();
            for p in &mut mesh.positions {
                *p = pose(*p, size, yaw, t);
            }
            world.append(&mesh);
            let points = out.points.iter().map(|&p| pose(p, size, yaw, t)).collect();
            placed.push(Placed {
                name: m.name.clone(),
                category: m.category.clone(),
                mesh,
                points,
            });
        }
        // The camera looks at the middle of the row from the front, far enough to see it all.
        let (wb, hb) = (f64::from(args.width), f64::from(args.height));
        let hfov = 2.0 * ((FOV_DEG.to_radians() / 2.0).tan() * wb / hb).atan();
        let tallest = sizes.iter().copied().fold(0.0, f32::max);
        let centre = [0.0f32, tallest / 2.0, 0.0];
        for p in &mut world.positions {
            for i in 0..3 {
                p[i] -= centre[i];
            }
        }
        for o in &mut placed {
            for p in o.mesh.positions.iter_mut().chain(o.points.iter_mut()) {
                for i in 0..3 {
                    p[i] -= centre[i];
                }
            }
        }
        let half = f64::from(total / 2.0) + 0.4;
        let distance = (half / (hfov / 2.0).tan()).max(2.0) + 0.5;
        let az = rng.range(-10.0, 10.0);
        let cam =
            Camera::look_at_origin(az, ELEVATION_DEG, distance, FOV_DEG, args.width, args.height);
        let light = Light { direction: [0.3, 0.85, 0.43], intensity: 0.7, ambient: 0.3 };
        let (img, depth) = render_mesh_with_depth(
            &world,
            &cam,
            &light,
            &Background::White,
            &RenderOptions { supersample: 2 },
        );
        let k = cam.intrinsics;
        let cam_info =
            pinhole_info(&header, args.width, args.height, [k[0][0], k[1][1], k[0][2], k[1][2]]);
        let mut detections = Vec::with_capacity(placed.len());
        let mut gt_points = Vec::new();
        let mut gt_ids = Vec::new();
        println!("frame {frame} at {}.{:09}:", stamp.sec, stamp.nanosec);
        for (id, o) in placed.iter().enumerate() {
            let b = cam.projected_bbox(&o.mesh.positions).context("an object behind the camera")?;
            let b = [b[0].max(0.0), b[1].max(0.0), b[2].min(wb), b[3].min(hb)];
            let (bw, bh) = (b[2] - b[0], b[3] - b[1]);
            detections.push(detection(&header, id.to_string(), &o.category, [b[0], b[1], bw, bh]));
            for p in &o.points {
                let c = cam.to_camera(p.map(f64::from));
                gt_points.push(c.map(|v| v as f32));
                gt_ids.push(id as u32);
            }
            println!(
                "  {id}: {} ({}) {:.2} m, box {:.0}..{:.0} × {:.0}..{:.0}",
                o.name, o.category, sizes[id], b[0], b[2], b[1], b[3]
            );
        }
        let image_msg = rgb8(&header, &img);
        let depth_msg = Image {
            header: header.clone(),
            height: args.height,
            width: args.width,
            encoding: "16UC1".into(),
            is_bigendian: 0,
            step: args.width * 2,
            data: depth
                .iter()
                .flat_map(|d| ((d * 1000.0).round().clamp(0.0, 65535.0) as u16).to_le_bytes())
                .collect(),
        };
        let cloud = to_point_cloud2_with_ids(&gt_points, &gt_ids, header.clone())
            .context("the ground-truth cloud")?;
        // Receive time = stamp + a nominal 5 ms driver latency; calibration and depth first.
        let log = u64::try_from(stamp.as_nanos() + 5_000_000).unwrap_or(0);
        w.write(info, &cam_info, log)?;
        w.write(depth_t, &depth_msg, log)?;
        w.write(raw, &image_msg, log)?;
        w.write(dets, &Detection2DArray { header, detections }, log)?;
        w.write(truth, &cloud, log)?;
    }
    let summary = w.finish()?;
    println!("wrote {} ({} messages)", args.out.display(), summary.messages);
    Ok(())
}
