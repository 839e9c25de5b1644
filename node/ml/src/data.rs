//! `densepcr data build`: the point and image cache from meshes (Sweet Home 3D, a mesh folder,
//! ShapeNetCore with or without the 3D-R2N2 renderings, Pix3D, or the procedural set), with a
//! progress bar, and counts per split and category at the end.

use crate::progress;
use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use densepcr_model::data::cache::{
    self, BuildEvent, BuildOptions, BuildParams, ModelOutcome, default_cache_root,
};
use densepcr_model::data::sh3d;
use densepcr_model::data::{
    Axis, FolderSource, Front, MeshSource, Orientation, Pix3dSource, ProceduralSource, Sh3dSource,
    ShapeNetSource, ViewSampling,
};
use indicatif::{ProgressBar, ProgressStyle};

/// Which meshes to build from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SourceKind {
    /// Sweet Home 3D furniture libraries (`*.sh3f`, Debian's `sweethome3d-furniture`).
    Sh3d,
    /// Every OBJ, STL, PLY, OFF and glTF mesh under `--mesh-dir`, the category being the first sub-folder.
    Folder,
    /// ShapeNetCore (v1 `model.obj` or v2 `models/model_normalized.obj`) under `--shapenet-dir`;
    /// with `--renderings-dir`, the 3D-R2N2 renderings are the views instead of rendering. Or the
    /// authors' published point clouds under `--pointclouds-dir`, with the renderings.
    Shapenet,
    /// Pix3D under `--pix3d-dir` (`pix3d.json`, img/, mask/, model/): the photographs of each mesh
    /// are its views.
    Pix3d,
    /// The procedural set of `--seed` (`--limit` models, default 100).
    Procedural,
}

#[derive(Debug, Args)]
pub struct DataBuildArgs {
    /// Mesh source.
    #[arg(long, value_enum, default_value_t = SourceKind::Sh3d)]
    pub source: SourceKind,
    /// Folder of the `.sh3f` libraries (default: /usr/share/sweethome3d/furniture, then
    /// ~/.cache/densepcr/sh3d/root/usr/share/sweethome3d/furniture).
    #[arg(long, value_name = "DIR")]
    pub sh3d_dir: Option<PathBuf>,
    /// Also read the default furniture catalog inside Sweet Home 3D's own jar (93 eTeks models,
    /// "GNU GPL / CC-BY 3.0" per the catalog; Debian package `sweethome3d`), after the libraries,
    /// with the jar's fallback materials; an id a library has already is skipped. The cache is then ~/.cache/densepcr/data/sh3d-default, never `sh3d`'s.
    /// Without a value: /usr/share/sweethome3d/sweethome3d.jar, then
    /// ~/.cache/densepcr/sh3d/root/usr/share/sweethome3d/sweethome3d.jar (a `dpkg -x` there).
    #[arg(long, value_name = "JAR", num_args = 0..=1)]
    pub sh3d_default_catalog: Option<Option<PathBuf>>,
    /// Folder of OBJ, STL, PLY, OFF and glTF meshes (for `--source folder`).
    #[arg(long, value_name = "DIR")]
    pub mesh_dir: Option<PathBuf>,
    /// ShapeNetCore root holding the synset folders (for `--source shapenet`).
    #[arg(long, value_name = "DIR")]
    pub shapenet_dir: Option<PathBuf>,
    /// The published ShapeNet point clouds of DensePCR / 3D-LMNet
    /// (synset/model/pointcloud_16k.npy), instead of `--shapenet-dir`: their points instead of
    /// sampling meshes (needs `--renderings-dir`).
    #[arg(long, value_name = "DIR")]
    pub pointclouds_dir: Option<PathBuf>,
    /// 3D-R2N2's `ShapeNetRendering` folder (synset/model/rendering/00.png …): use its 24 views
    /// per model, cropped 137 → 128 as the released code does, instead of rendering.
    #[arg(long, value_name = "DIR")]
    pub renderings_dir: Option<PathBuf>,
    /// Pix3D root holding `pix3d.json` (for `--source pix3d`).
    #[arg(long, value_name = "DIR")]
    pub pix3d_dir: Option<PathBuf>,
    /// Keep Pix3D photographs marked truncated or occluded (left out by default).
    #[arg(long)]
    pub pix3d_all_images: bool,
    /// The axis the meshes' fronts face in their files: +x, -x, +z or -z for y-up meshes (with
    /// `--up`, any axis across it); turned to +z. Default: folder +z (or, with `--up`, the axis
    /// the up turn takes to +z: -y for z up); ShapeNetCore v1 +x, v2 -z; Pix3D +z.
    #[arg(long, value_name = "AXIS", allow_hyphen_values = true)]
    pub front: Option<Axis>,
    /// The axis that is up in the mesh files of `--source folder`: +y (default; OBJ, glTF) or
    /// +z (CAD, STL, ROS, Blender, ModelNet), or any other; turned to +y.
    #[arg(long, value_name = "AXIS", allow_hyphen_values = true)]
    pub up: Option<Axis>,
    /// Cache folder (default: ~/.cache/densepcr/data/<source-name>).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Rendered views per model (for 3D-R2N2 and Pix3D: at most this many of the published views).
    #[arg(long, default_value_t = 24)]
    pub views: usize,
    /// Points stored per model (FPS order; 1024 and 4096 are its prefixes).
    #[arg(long, default_value_t = 16384)]
    pub points: usize,
    /// Area-weighted surface samples per model that FPS reduces.
    #[arg(long, default_value_t = 100_000)]
    pub surface_samples: usize,
    /// Only the first N models (the procedural set's size, default 100).
    #[arg(long, value_name = "N")]
    pub limit: Option<usize>,
    /// Seed of sampling, cameras and lights (and of the procedural shapes).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Random solid or gradient backgrounds instead of white.
    #[arg(long)]
    pub random_background: bool,
    /// Image side in pixels.
    #[arg(long, default_value_t = 128)]
    pub image_size: u32,
    /// Supersampling per axis (4 = 4×4 samples per pixel).
    #[arg(long, default_value_t = 4)]
    pub supersample: u32,
    /// Keep each model's catalog-size stretch off (Sweet Home 3D only; default: stretch to the
    /// catalog width/height/depth as Sweet Home 3D shows the model).
    #[arg(long)]
    pub no_catalog_size: bool,
}

fn fmt_s(s: f64) -> String {
    if s < 1.0 { format!("{:.0} ms", s * 1e3) } else { format!("{s:.2} s") }
}

pub fn run(args: &DataBuildArgs) -> Result<()> {
    if args.up.is_some() && args.source != SourceKind::Folder {
        bail!("--up applies to --source folder (the other sources' layouts are y up)");
    }
    if args.front.is_some() && matches!(args.source, SourceKind::Sh3d | SourceKind::Procedural) {
        bail!(
            "--front applies to --source folder, shapenet and pix3d (Sweet Home 3D has its catalog's modelRotation)"
        );
    }
    // For the y-up layouts, the front is one of the four horizontal axes; a folder's may be any
    // axis across its `--up`.
    let front = match args.front {
        Some(a) if args.source != SourceKind::Folder => {
            Some(a.to_string().parse::<Front>().map_err(anyhow::Error::msg)?)
        }
        _ => None,
    };
    let orientation =
        Orientation::new(args.up.unwrap_or(Axis::PosY), args.front).map_err(anyhow::Error::msg)?;
    if args.sh3d_default_catalog.is_some() && args.source != SourceKind::Sh3d {
        bail!("--sh3d-default-catalog is for --source sh3d");
    }
    if args.renderings_dir.is_some() && args.source != SourceKind::Shapenet {
        bail!("--renderings-dir is for --source shapenet");
    }
    if args.pointclouds_dir.is_some() && args.source != SourceKind::Shapenet {
        bail!("--pointclouds-dir is for --source shapenet");
    }
    let source: Box<dyn MeshSource> = match args.source {
        SourceKind::Sh3d => {
            let mut s = match &args.sh3d_default_catalog {
                None => Sh3dSource::open(args.sh3d_dir.as_deref())
                    .context("opening the Sweet Home 3D libraries")?,
                Some(jar) => {
                    let jar = sh3d::find_jar(jar.as_deref())?;
                    Sh3dSource::open_with_jar(args.sh3d_dir.as_deref(), &jar).with_context(
                        || format!("opening the Sweet Home 3D libraries and {}", jar.display()),
                    )?
                }
            };
            s.apply_catalog_size = !args.no_catalog_size;
            eprintln!(
                "Sweet Home 3D: {} models in {} libraries",
                s.models().len(),
                s.libraries().len()
            );
            Box::new(s)
        }
        SourceKind::Folder => {
            let dir = args.mesh_dir.as_deref().context("--source folder needs --mesh-dir DIR")?;
            let mut s = FolderSource::open(dir)
                .with_context(|| format!("listing meshes in {}", dir.display()))?;
            s.orientation = orientation;
            eprintln!("{}: {} meshes", dir.display(), s.models().len());
            Box::new(s)
        }
        SourceKind::Shapenet => match (&args.shapenet_dir, &args.pointclouds_dir) {
            (Some(_), Some(_)) => {
                bail!(
                    "give --shapenet-dir (meshes to sample) or --pointclouds-dir (the published clouds), not both"
                )
            }
            (None, Some(pcl)) => {
                let rend = args.renderings_dir.as_deref().context(
                    "--pointclouds-dir needs --renderings-dir DIR (3D-R2N2's ShapeNetRendering): a published cloud has no mesh to render views of",
                )?;
                let s = ShapeNetSource::open_point_clouds(pcl, rend, front).with_context(|| {
                    format!("listing ShapeNet point clouds in {}", pcl.display())
                })?;
                eprintln!(
                    "{}: {} point clouds (3D-R2N2 renderings)",
                    pcl.display(),
                    s.models().len()
                );
                Box::new(s)
            }
            (Some(dir), None) => {
                let s = ShapeNetSource::open(dir, args.renderings_dir.as_deref(), front)
                    .with_context(|| format!("listing ShapeNet models in {}", dir.display()))?;
                let views = if args.renderings_dir.is_some() {
                    "3D-R2N2 renderings"
                } else {
                    "rendered views"
                };
                eprintln!("{}: {} models ({views})", dir.display(), s.models().len());
                Box::new(s)
            }
            (None, None) => bail!(
                "--source shapenet needs --shapenet-dir DIR (ShapeNetCore meshes) or --pointclouds-dir DIR (the published point clouds, with --renderings-dir)"
            ),
        },
        SourceKind::Pix3d => {
            let dir = args.pix3d_dir.as_deref().context("--source pix3d needs --pix3d-dir DIR")?;
            let s = Pix3dSource::open(dir, args.pix3d_all_images, front)
                .with_context(|| format!("reading Pix3D in {}", dir.display()))?;
            eprintln!("{}: {} models", dir.display(), s.models().len());
            Box::new(s)
        }
        SourceKind::Procedural => {
            Box::new(ProceduralSource::new(args.seed, args.limit.unwrap_or(100)))
        }
    };
    let out_dir = match &args.out {
        Some(d) => d.clone(),
        None => default_cache_root()?.join(source.cache_name()),
    };
    let opts = BuildOptions {
        out_dir: out_dir.clone(),
        params: BuildParams {
            views: args.views,
            points: args.points,
            surface_samples: args.surface_samples,
            seed: args.seed,
            image_size: args.image_size,
            supersample: args.supersample,
            random_background: args.random_background,
            view_sampling: ViewSampling::default(),
            ..BuildParams::default()
        },
        limit: args.limit,
    };
    opts.params.validate()?;
    eprintln!("cache: {}  ({} threads)", out_dir.display(), cache::worker_threads());

    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {wide_bar} {pos}/{len} models  {per_sec}  ETA {eta}  {msg}",
        )
        .context("progress bar template")?,
    );
    bar.enable_steady_tick(Duration::from_millis(200));
    let warned = Mutex::new(0usize);
    let progress = |ev: &BuildEvent<'_>| match ev {
        BuildEvent::Started { total, listing_warnings } => {
            bar.set_length(*total as u64);
            for w in listing_warnings.iter() {
                progress::say(&bar, format!("warning: {w}"));
            }
        }
        BuildEvent::Finished { id, outcome, .. } => {
            match outcome {
                ModelOutcome::Failed { error } => {
                    progress::say(&bar, format!("warning: skipped `{id}`: {error}"))
                }
                ModelOutcome::Built { warnings, .. } if !warnings.is_empty() => {
                    if let Ok(mut n) = warned.lock() {
                        *n += 1;
                    }
                    for w in warnings {
                        progress::say(&bar, format!("note: `{id}`: {w}"));
                    }
                }
                _ => {}
            }
            bar.set_message(id.to_string());
            bar.inc(1);
        }
    };
    let report =
        cache::build_cache(source.as_ref(), &opts, &progress).context("building the cache")?;
    bar.finish_and_clear();

    println!(
        "{}: {} models: {} built, {} already complete, {} failed, in {}",
        report.source,
        report.total,
        report.built.len(),
        report.skipped,
        report.failed.len(),
        fmt_s(report.elapsed_s)
    );
    if !report.built.is_empty() {
        let n = report.built.len() as f64;
        let sum =
            |f: fn(&cache::Timings) -> f64| report.built.iter().map(|(_, t)| f(t)).sum::<f64>() / n;
        println!(
            "per model (mean, one thread each): load {}, points {}, views {}, write {}, total {}",
            fmt_s(sum(|t| t.load_s)),
            fmt_s(sum(|t| t.points_s)),
            fmt_s(sum(|t| t.views_s)),
            fmt_s(sum(|t| t.write_s)),
            fmt_s(sum(cache::Timings::total))
        );
        println!("throughput: {:.2} models/s", n / report.elapsed_s.max(1e-9));
    }
    for f in &report.failed {
        println!("failed: {}: {}", f.id, f.error);
    }
    print!("{}", cache::format_counts(&report.manifest.models));
    println!("manifest: {}", out_dir.join(cache::MANIFEST_FILE).display());
    Ok(())
}
