//! ShapeNetCore meshes, with the 3D-R2N2 renderings as views when given (docs/model.md §7).
//!
//! Published layouts read:
//! ```text
//! <shapenet-dir>/<synset>/<model>/model.obj                   ShapeNetCore v1 (+ model.mtl, images/)
//! <shapenet-dir>/<synset>/<model>/models/model_normalized.obj ShapeNetCore v2
//! <renderings-dir>/<synset>/<model>/rendering/00.png … 23.png  3D-R2N2 (ShapeNetRendering.tgz), 137×137 RGBA
//!                                 rendering/renderings.txt     the view files, in order
//!                                 rendering/rendering_metadata.txt  per view: azimuth elevation
//!                                                              in-plane-rotation distance-ratio fov
//! ```
//!
//! Or, instead of the meshes ([`ShapeNetSource::open_point_clouds`]), the authors' published
//! point clouds (3D-LMNet's ShapeNet point clouds, the `--data_dir_pcl` of DensePCR's scripts),
//! with the renderings as views — the data the paper trained on, no mesh needed:
//! ```text
//! <pointclouds-dir>/<synset>/<model>/pointcloud_16k.npy        (16384, 3) float; pointcloud_1024/4096.npy beside it
//! ```
//! Only `pointcloud_16k.npy` is read: the cache keeps one cloud per model whose first 1024 /
//! 4096 points are its nested FPS levels, so the 16k cloud is put in exact FPS order and its
//! prefixes stand for the published 1024 and 4096 files (how the authors sampled those, and
//! whether they nest in the 16k one, is undocumented: docs/model.md §7).
//!
//! The category is the synset's name for the 13 categories 3D-R2N2 rendered (the taxonomy of
//! the released code's `shapenet_taxonomy.py`), else the synset id; the id the split rule
//! hashes is `shapenet#<synset>/<model>`, whether points come from the mesh or the published
//! cloud.
//!
//! Orientation: both versions are y up; v1 faces +x and v2 −z (their READMEs), turned to +z
//! unless `front` overrides it. The published clouds are taken to be in v1's frame (the
//! renderings were made from v1; not verified on the real files: `front` overrides it). With renderings, each view is R2N2's image cropped `[4:-5, 4:-5]`
//! (137 → 128, as the released loaders crop), its alpha the object mask; the camera line of
//! `rendering_metadata.txt` is kept verbatim with the view.

use std::path::{Path, PathBuf};

use serde_json::json;

use super::error::DataError;
use super::frame::Front;
use super::npy::read_npy_points;
use super::obj::{DirReader, load_obj};
use super::published::{PublishedView, premultiply};
use super::source::{LoadedModel, LoadedPoints, MeshSource, ModelInfo};

/// The 13 synsets 3D-R2N2 rendered and their names (`shapenet_taxonomy.py`).
pub const R2N2_SYNSETS: &[(&str, &str)] = &[
    ("02691156", "airplane"),
    ("02828884", "bench"),
    ("02933112", "cabinet"),
    ("02958343", "car"),
    ("03001627", "chair"),
    ("03211117", "monitor"),
    ("03636649", "lamp"),
    ("03691459", "speaker"),
    ("04090263", "rifle"),
    ("04256520", "sofa"),
    ("04379243", "table"),
    ("04401088", "telephone"),
    ("04530566", "vessel"),
];

/// The licence recorded for ShapeNet models (its terms of use; no per-model licence).
pub const SHAPENET_LICENSE: &str = "ShapeNet terms of use (non-commercial research and education)";

/// The category name of a synset (the synset id itself outside the 13).
pub fn synset_name(synset: &str) -> &str {
    R2N2_SYNSETS.iter().find(|(s, _)| *s == synset).map_or(synset, |(_, n)| n)
}

/// Which published layout a model's files are in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Version {
    V1,
    V2,
    /// The authors' point clouds, no mesh.
    PointCloud,
}

/// The published point cloud of a model folder that [`ShapeNetSource::open_point_clouds`] reads.
pub const POINT_CLOUD_FILE: &str = "pointcloud_16k.npy";

impl Version {
    const fn mesh_path(self) -> &'static str {
        match self {
            Version::V1 => "model.obj",
            Version::V2 => "models/model_normalized.obj",
            Version::PointCloud => POINT_CLOUD_FILE,
        }
    }
    const fn front(self) -> Front {
        match self {
            Version::V1 | Version::PointCloud => Front::PosX,
            Version::V2 => Front::NegZ,
        }
    }
}

struct Entry {
    model_dir: PathBuf,
    version: Version,
    rendering_dir: Option<PathBuf>,
}

/// ShapeNetCore (v1 or v2 layout), optionally with the 3D-R2N2 renderings.
pub struct ShapeNetSource {
    renderings: bool,
    point_clouds: bool,
    front: Option<Front>,
    infos: Vec<ModelInfo>,
    entries: Vec<Entry>,
    warnings: Vec<String>,
}

fn sorted_dirs(dir: &Path) -> Result<Vec<PathBuf>, DataError> {
    let rd = std::fs::read_dir(dir).map_err(|e| DataError::io(dir, e))?;
    let mut v: Vec<PathBuf> =
        rd.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.is_dir()).collect();
    v.sort();
    Ok(v)
}

fn file_name(p: &Path) -> String {
    p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
}

impl ShapeNetSource {
    /// Lists the models under `shapenet_dir` (synset folders of model folders). With
    /// `renderings_dir`, only models that have R2N2 renderings are listed (the rest are named in
    /// a listing warning) and their views are those renderings. `front` overrides the layout's
    /// front axis.
    pub fn open(
        shapenet_dir: &Path,
        renderings_dir: Option<&Path>,
        front: Option<Front>,
    ) -> Result<Self, DataError> {
        Self::list(shapenet_dir, renderings_dir, front, false)
    }

    /// Lists the authors' published point clouds under `pointclouds_dir` (synset folders of
    /// model folders holding `pointcloud_16k.npy`), with the 3D-R2N2 renderings under
    /// `renderings_dir` as their views (there is no mesh to render). Models without both are
    /// named in a listing warning. `front` overrides the clouds' front axis (+x, v1's).
    pub fn open_point_clouds(
        pointclouds_dir: &Path,
        renderings_dir: &Path,
        front: Option<Front>,
    ) -> Result<Self, DataError> {
        Self::list(pointclouds_dir, Some(renderings_dir), front, true)
    }

    fn list(
        shapenet_dir: &Path,
        renderings_dir: Option<&Path>,
        front: Option<Front>,
        point_clouds: bool,
    ) -> Result<Self, DataError> {
        let not_dir = |p: &Path| {
            DataError::io(p, std::io::Error::new(std::io::ErrorKind::NotFound, "not a folder"))
        };
        if !shapenet_dir.is_dir() {
            return Err(not_dir(shapenet_dir));
        }
        if let Some(r) = renderings_dir
            && !r.is_dir()
        {
            return Err(not_dir(r));
        }
        let mut infos = Vec::new();
        let mut entries = Vec::new();
        let mut warnings = Vec::new();
        let (mut no_mesh, mut no_render) = (Vec::new(), Vec::new());
        for synset_dir in sorted_dirs(shapenet_dir)? {
            let synset = file_name(&synset_dir);
            for model_dir in sorted_dirs(&synset_dir)? {
                let model = file_name(&model_dir);
                let key = format!("{synset}/{model}");
                let version = if point_clouds {
                    if !model_dir.join(POINT_CLOUD_FILE).is_file() {
                        no_mesh.push(key);
                        continue;
                    }
                    Version::PointCloud
                } else if model_dir.join(Version::V1.mesh_path()).is_file() {
                    Version::V1
                } else if model_dir.join(Version::V2.mesh_path()).is_file() {
                    Version::V2
                } else {
                    no_mesh.push(key);
                    continue;
                };
                let rendering_dir = match renderings_dir {
                    Some(r) => {
                        let d = r.join(&synset).join(&model).join("rendering");
                        if !d.is_dir() {
                            no_render.push(key);
                            continue;
                        }
                        Some(d)
                    }
                    None => None,
                };
                infos.push(ModelInfo {
                    id: format!("shapenet#{key}"),
                    name: model.clone(),
                    category: synset_name(&synset).to_owned(),
                    creator: String::new(),
                    license: SHAPENET_LICENSE.into(),
                    source: "shapenet".into(),
                    origin: model_dir.join(version.mesh_path()).display().to_string(),
                    license_files: Vec::new(),
                    size_cm: None,
                });
                entries.push(Entry { model_dir, version, rendering_dir });
            }
        }
        let list = |v: &[String]| {
            let head: Vec<&str> = v.iter().take(5).map(String::as_str).collect();
            format!(
                "{}{}",
                head.join(", "),
                if v.len() > 5 { format!(" and {} more", v.len() - 5) } else { String::new() }
            )
        };
        if !no_mesh.is_empty() {
            let what = if point_clouds {
                format!("no {POINT_CLOUD_FILE}")
            } else {
                "neither model.obj (v1) nor models/model_normalized.obj (v2)".to_owned()
            };
            warnings.push(format!(
                "{} model folders have {what}; skipped: {}",
                no_mesh.len(),
                list(&no_mesh)
            ));
        }
        if !no_render.is_empty() {
            warnings.push(format!(
                "{} models have no 3D-R2N2 renderings (<synset>/<model>/rendering/); skipped: {}",
                no_render.len(),
                list(&no_render)
            ));
        }
        Ok(ShapeNetSource {
            renderings: renderings_dir.is_some(),
            point_clouds,
            front,
            infos,
            entries,
            warnings,
        })
    }

    fn entry(&self, index: usize) -> Result<&Entry, DataError> {
        self.entries
            .get(index)
            .ok_or(DataError::InvalidOption { name: "index", reason: format!("no model {index}") })
    }
}

/// The view files of an R2N2 `rendering/` folder: `renderings.txt` in order, else the sorted PNGs.
fn rendering_files(dir: &Path) -> Result<Vec<String>, DataError> {
    let list = dir.join("renderings.txt");
    let mut files: Vec<String> = if list.is_file() {
        let text = std::fs::read_to_string(&list).map_err(|e| DataError::io(&list, e))?;
        text.lines().map(str::trim).filter(|l| !l.is_empty()).map(str::to_owned).collect()
    } else {
        let rd = std::fs::read_dir(dir).map_err(|e| DataError::io(dir, e))?;
        let mut v: Vec<String> = rd
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.to_ascii_lowercase().ends_with(".png"))
            .collect();
        v.sort();
        v
    };
    // A listed name is a file in this folder, never a path out of it.
    files.retain(|f| !f.contains('/') && !f.contains('\\') && f != "..");
    Ok(files)
}

/// The `[4:-5, 4:-5]` crop of the released loaders (137 → 128), alpha kept.
fn r2n2_crop(img: &image::RgbaImage, what: &str) -> Result<image::RgbaImage, DataError> {
    let (w, h) = img.dimensions();
    if w <= 9 || h <= 9 {
        return Err(DataError::Cache {
            path: what.into(),
            reason: format!("a {w}×{h} rendering is too small to crop"),
        });
    }
    Ok(image::imageops::crop_imm(img, 4, 4, w - 9, h - 9).to_image())
}

impl MeshSource for ShapeNetSource {
    fn cache_name(&self) -> String {
        match (self.point_clouds, self.renderings) {
            (true, _) => "shapenet-pcl-r2n2".into(),
            (false, true) => "shapenet-r2n2".into(),
            (false, false) => "shapenet".into(),
        }
    }

    fn models(&self) -> &[ModelInfo] {
        &self.infos
    }

    fn load(&self, index: usize) -> Result<LoadedModel, DataError> {
        let e = self.entry(index)?;
        if e.version == Version::PointCloud {
            return Err(DataError::InvalidOption {
                name: "index",
                reason: format!("model {index}: a published point cloud has no mesh"),
            });
        }
        let mut reader = DirReader::new(&e.model_dir);
        let mut warnings = Vec::new();
        let mut mesh = load_obj(&mut reader, e.version.mesh_path(), &mut warnings)?;
        self.front.unwrap_or(e.version.front()).apply(&mut mesh);
        Ok(LoadedModel { mesh, warnings })
    }

    fn listing_warnings(&self) -> Vec<String> {
        self.warnings.clone()
    }

    fn publishes_views(&self) -> bool {
        self.renderings
    }

    fn publishes_points(&self) -> bool {
        self.point_clouds
    }

    fn published_points(&self, index: usize) -> Result<LoadedPoints, DataError> {
        let e = self.entry(index)?;
        let mut points = read_npy_points(&e.model_dir.join(POINT_CLOUD_FILE))?;
        self.front.unwrap_or(e.version.front()).apply_points(&mut points);
        Ok(LoadedPoints { points, warnings: Vec::new() })
    }

    fn published_views(
        &self,
        index: usize,
        max_views: usize,
        _image_size: u32,
    ) -> Result<Vec<PublishedView>, DataError> {
        let e = self.entry(index)?;
        let dir = e.rendering_dir.as_ref().ok_or(DataError::InvalidOption {
            name: "renderings",
            reason: "no renderings folder given".into(),
        })?;
        let files = rendering_files(dir)?;
        let meta_path = dir.join("rendering_metadata.txt");
        let meta: Vec<String> = if meta_path.is_file() {
            let text =
                std::fs::read_to_string(&meta_path).map_err(|e| DataError::io(&meta_path, e))?;
            text.lines().map(str::trim).filter(|l| !l.is_empty()).map(str::to_owned).collect()
        } else {
            Vec::new()
        };
        let rel = |f: &str| {
            let synset = e.model_dir.parent().map(file_name).unwrap_or_default();
            format!("{synset}/{}/rendering/{f}", file_name(&e.model_dir))
        };
        let mut out = Vec::new();
        for (i, f) in files.iter().take(max_views).enumerate() {
            let path = dir.join(f);
            let img = image::open(&path)
                .map_err(|source| DataError::Image { path: path.display().to_string(), source })?
                .to_rgba8();
            let cropped = r2n2_crop(&img, &path.display().to_string())?;
            let source_camera = match meta.get(i) {
                Some(line) => {
                    let v: Vec<f64> =
                        line.split_whitespace().filter_map(|t| t.parse().ok()).collect();
                    if v.len() >= 5 {
                        json!({
                            "format": "3D-R2N2 rendering_metadata.txt",
                            "azimuth_deg": v[0], "elevation_deg": v[1], "in_plane_rotation_deg": v[2],
                            "distance_ratio": v[3], "fov_deg": v[4],
                        })
                    } else {
                        json!({ "format": "3D-R2N2 rendering_metadata.txt", "line": line })
                    }
                }
                None => serde_json::Value::Null,
            };
            out.push(PublishedView { image: premultiply(&cropped), origin: rel(f), source_camera });
        }
        if out.is_empty() {
            return Err(DataError::Cache {
                path: dir.clone(),
                reason: "no rendering listed".into(),
            });
        }
        Ok(out)
    }
}
