//! Pix3D: real photographs of IKEA furniture with the mesh of each object (docs/model.md §7), in its
//! published layout:
//! ```text
//! <pix3d-dir>/pix3d.json   one record per photograph: img, mask, category, model, bbox
//!                          [x0, y0, x1, y1], truncated, occluded, and the pose (rot_mat,
//!                          trans_mat, focal_length, cam_position, inplane_rotation, img_size)
//! <pix3d-dir>/img/<category>/0001.png|jpg
//! <pix3d-dir>/mask/<category>/0001.png
//! <pix3d-dir>/model/<category>/<name>/model.obj
//! ```
//! One model per mesh, its views the photographs of that mesh (at most `--views`, in `img`
//! order), each framed as 3D-LMNet's `fetch_batch_pix3d` does: masked, cropped to the bbox,
//! scaled so the longer side is 93/128 of the image, centred; outside the mask is the build's
//! background (3D-LMNet pads with black; this project's views are all over white). Photographs
//! marked truncated or occluded are left out unless asked for. The pose record is kept verbatim
//! with each view. Meshes are taken as y up, front +z unless `front` says otherwise. The id the
//! split rule hashes is `pix3d#<model path>`.

use std::collections::BTreeMap;
use std::path::{Component, Path, PathBuf};

use serde_json::{Value, json};

use super::error::DataError;
use super::frame::Front;
use super::obj::{DirReader, load_obj};
use super::published::{PublishedView, fit_centered, premultiply};
use super::source::{LoadedModel, MeshSource, ModelInfo};

/// The annotation file at the dataset's root.
pub const PIX3D_JSON: &str = "pix3d.json";

/// Of an image side, the longer side of the framed object (93 of 128, as 3D-LMNet frames it).
pub const PIX3D_FILL: f64 = 93.0 / 128.0;

#[derive(Debug, Clone)]
struct Photo {
    img: String,
    mask: String,
    bbox: [f64; 4],
    pose: Value,
}

/// The Pix3D dataset.
pub struct Pix3dSource {
    root: PathBuf,
    front: Front,
    infos: Vec<ModelInfo>,
    photos: Vec<Vec<Photo>>,
    warnings: Vec<String>,
}

/// A relative path that stays inside the dataset (no root, no `..`).
fn inside(p: &str) -> bool {
    !p.is_empty()
        && Path::new(p).components().all(|c| matches!(c, Component::Normal(_) | Component::CurDir))
}

fn text<'a>(r: &'a Value, key: &str) -> Option<&'a str> {
    r.get(key).and_then(Value::as_str)
}

impl Pix3dSource {
    /// Reads `<root>/pix3d.json`. `all_images` keeps the photographs marked truncated or
    /// occluded; `front` overrides the meshes' front axis (+z).
    pub fn open(root: &Path, all_images: bool, front: Option<Front>) -> Result<Self, DataError> {
        let path = root.join(PIX3D_JSON);
        let bytes = std::fs::read(&path).map_err(|e| DataError::io(&path, e))?;
        let records: Vec<Value> = serde_json::from_slice(&bytes)
            .map_err(|source| DataError::Json { path: path.clone(), source })?;
        let mut by_model: BTreeMap<String, (String, Vec<Photo>)> = BTreeMap::new();
        let (mut bad, mut hidden) = (Vec::new(), 0usize);
        for (i, r) in records.iter().enumerate() {
            let (Some(img), Some(mask), Some(model), Some(category)) =
                (text(r, "img"), text(r, "mask"), text(r, "model"), text(r, "category"))
            else {
                bad.push(format!("record {i}: no img, mask, model or category"));
                continue;
            };
            if ![img, mask, model].iter().all(|p| inside(p)) {
                bad.push(format!("record {i}: a path leaves the dataset folder"));
                continue;
            }
            let bbox: Option<[f64; 4]> = r
                .get("bbox")
                .and_then(Value::as_array)
                .and_then(|a| a.iter().map(Value::as_f64).collect::<Option<Vec<f64>>>())
                .and_then(|v| <[f64; 4]>::try_from(v).ok())
                .filter(|b| b.iter().all(|x| x.is_finite()) && b[2] > b[0] && b[3] > b[1]);
            let Some(bbox) = bbox else {
                bad.push(format!("record {i} ({img}): no valid bbox [x0, y0, x1, y1]"));
                continue;
            };
            let flag = |k: &str| r.get(k).and_then(Value::as_bool).unwrap_or(false);
            if !all_images && (flag("truncated") || flag("occluded")) {
                hidden += 1;
                continue;
            }
            let mut pose = serde_json::Map::new();
            pose.insert("format".into(), json!("Pix3D pix3d.json"));
            for k in [
                "img_size",
                "rot_mat",
                "trans_mat",
                "focal_length",
                "cam_position",
                "inplane_rotation",
                "truncated",
                "occluded",
                "slightly_occluded",
            ] {
                if let Some(v) = r.get(k) {
                    pose.insert(k.into(), v.clone());
                }
            }
            let slot = by_model
                .entry(model.to_owned())
                .or_insert_with(|| (category.to_owned(), Vec::new()));
            slot.1.push(Photo {
                img: img.to_owned(),
                mask: mask.to_owned(),
                bbox,
                pose: Value::Object(pose),
            });
        }
        let mut warnings = Vec::new();
        if hidden > 0 {
            warnings.push(format!(
                "{hidden} photographs marked truncated or occluded left out (--pix3d-all-images keeps them)"
            ));
        }
        if !bad.is_empty() {
            let head: Vec<&str> = bad.iter().take(5).map(String::as_str).collect();
            warnings.push(format!(
                "{} records of {PIX3D_JSON} skipped: {}",
                bad.len(),
                head.join("; ")
            ));
        }
        let mut infos = Vec::new();
        let mut photos = Vec::new();
        for (model, (category, mut list)) in by_model {
            list.sort_by(|a, b| a.img.cmp(&b.img));
            let name = Path::new(&model)
                .parent()
                .and_then(Path::file_name)
                .map_or_else(|| model.clone(), |n| n.to_string_lossy().into_owned());
            infos.push(ModelInfo {
                id: format!("pix3d#{model}"),
                name,
                category,
                creator: String::new(),
                license: String::new(),
                source: "pix3d".into(),
                origin: root.join(&model).display().to_string(),
                license_files: Vec::new(),
                size_cm: None,
            });
            photos.push(list);
        }
        Ok(Pix3dSource {
            root: root.into(),
            front: front.unwrap_or(Front::PosZ),
            infos,
            photos,
            warnings,
        })
    }

    fn check(&self, index: usize) -> Result<(&ModelInfo, &[Photo]), DataError> {
        match (self.infos.get(index), self.photos.get(index)) {
            (Some(i), Some(p)) => Ok((i, p)),
            _ => {
                Err(DataError::InvalidOption { name: "index", reason: format!("no model {index}") })
            }
        }
    }

    fn frame(&self, photo: &Photo, image_size: u32) -> Result<image::Rgba32FImage, DataError> {
        let open = |rel: &str| {
            let p = self.root.join(rel);
            image::open(&p)
                .map_err(|source| DataError::Image { path: p.display().to_string(), source })
        };
        let img = open(&photo.img)?.to_rgb8();
        let mask = open(&photo.mask)?.to_luma8();
        if img.dimensions() != mask.dimensions() {
            return Err(DataError::Cache {
                path: self.root.join(&photo.mask),
                reason: format!(
                    "mask is {:?}, its image {:?}",
                    mask.dimensions(),
                    img.dimensions()
                ),
            });
        }
        let (w, h) = img.dimensions();
        // bbox [x0, y0, x1, y1] in pixels, end exclusive as 3D-LMNet slices it.
        let clamp = |v: f64, hi: u32| (v.round().max(0.0) as u32).min(hi);
        let (x0, y0) = (clamp(photo.bbox[0], w), clamp(photo.bbox[1], h));
        let (x1, y1) = (clamp(photo.bbox[2], w), clamp(photo.bbox[3], h));
        if x1 <= x0 || y1 <= y0 {
            return Err(DataError::Cache {
                path: self.root.join(&photo.img),
                reason: format!("bbox {:?} is outside the {w}×{h} image", photo.bbox),
            });
        }
        let rgba = image::RgbaImage::from_fn(x1 - x0, y1 - y0, |x, y| {
            let c = img.get_pixel(x0 + x, y0 + y).0;
            image::Rgba([c[0], c[1], c[2], mask.get_pixel(x0 + x, y0 + y).0[0]])
        });
        let longest = (f64::from(image_size) * PIX3D_FILL).round() as u32;
        Ok(fit_centered(&premultiply(&rgba), image_size, longest))
    }
}

impl MeshSource for Pix3dSource {
    fn cache_name(&self) -> String {
        "pix3d".into()
    }

    fn models(&self) -> &[ModelInfo] {
        &self.infos
    }

    fn load(&self, index: usize) -> Result<LoadedModel, DataError> {
        let (info, _) = self.check(index)?;
        let model = info.id.trim_start_matches("pix3d#");
        let mut reader = DirReader::new(&self.root);
        let mut warnings = Vec::new();
        let mut mesh = load_obj(&mut reader, model, &mut warnings)?;
        self.front.apply(&mut mesh);
        Ok(LoadedModel { mesh, warnings })
    }

    fn listing_warnings(&self) -> Vec<String> {
        self.warnings.clone()
    }

    fn publishes_views(&self) -> bool {
        true
    }

    fn published_views(
        &self,
        index: usize,
        max_views: usize,
        image_size: u32,
    ) -> Result<Vec<PublishedView>, DataError> {
        let (_, photos) = self.check(index)?;
        photos
            .iter()
            .take(max_views)
            .map(|p| {
                Ok(PublishedView {
                    image: self.frame(p, image_size)?,
                    origin: p.img.clone(),
                    source_camera: p.pose.clone(),
                })
            })
            .collect()
    }
}
