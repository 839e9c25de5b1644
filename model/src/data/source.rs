//! What every mesh source provides: a listing of models with attribution, and meshes on demand.

use serde::{Deserialize, Serialize};

use super::error::DataError;
use super::mesh::TriMesh;
use super::published::PublishedView;
use super::split::{Split, split_of};

/// One model of a source, with everything attribution needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelInfo {
    /// The catalog id the split rule hashes (`Blend Swap CC-0#armchair`, a relative path,
    /// `procedural#<seed>#<i>`).
    pub id: String,
    /// Human-readable name.
    pub name: String,
    /// Category (Sweet Home 3D category, sub-folder name, or procedural shape kind).
    pub category: String,
    /// Author, as the catalog gives it (`""` when unknown).
    pub creator: String,
    /// Licence text of the model (per entry where given, else the library's).
    pub license: String,
    /// Source name (`sh3d`, `folder`, `procedural`).
    pub source: String,
    /// Where the mesh comes from (library file and path inside it, a file path, a generator).
    pub origin: String,
    /// Licence files shipped beside the mesh (paths inside the library), for attribution.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub license_files: Vec<String>,
    /// The catalog size in cm as (width x, height y, depth z), when the catalog gives one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub size_cm: Option<[f32; 3]>,
}

impl ModelInfo {
    /// The fixed split of this model (from its id).
    pub fn split(&self) -> Split {
        split_of(&self.id)
    }
}

/// A mesh in the canonical orientation (y up, front towards +z), any position and scale, with
/// the non-fatal problems met while loading it.
#[derive(Debug, Clone)]
pub struct LoadedModel {
    /// The mesh.
    pub mesh: TriMesh,
    /// Non-fatal problems (missing texture, unknown material…).
    pub warnings: Vec<String>,
}

/// A source's published ground-truth points (3D-LMNet's `pointcloud_16k.npy`) in the canonical
/// orientation, any position and scale, with the non-fatal problems met while reading them.
#[derive(Debug, Clone)]
pub struct LoadedPoints {
    /// The points, in the file's order.
    pub points: Vec<crate::Point>,
    /// Non-fatal problems.
    pub warnings: Vec<String>,
}

/// A set of meshes (or of published point clouds). `load` may be called from several threads at once.
pub trait MeshSource: Sync {
    /// Short name used for the default cache folder and in `meta.json` (`sh3d`, `folder-chairs`,
    /// `procedural-0`).
    fn cache_name(&self) -> String;
    /// The models, in a fixed order.
    fn models(&self) -> &[ModelInfo];
    /// Loads model `index` (of [`MeshSource::models`]) in the canonical orientation. Not called
    /// for a source that [`MeshSource::publishes_points`].
    fn load(&self, index: usize) -> Result<LoadedModel, DataError>;
    /// Problems met while listing (entries skipped, unsupported files); empty by default.
    fn listing_warnings(&self) -> Vec<String> {
        Vec::new()
    }
    /// Whether the source publishes its own views ([`MeshSource::published_views`]) rather
    /// than having the renderer make them; false by default.
    fn publishes_views(&self) -> bool {
        false
    }
    /// Whether the source publishes each model's points ([`MeshSource::published_points`])
    /// instead of a mesh to sample them from; such a source publishes its views too. False by
    /// default.
    fn publishes_points(&self) -> bool {
        false
    }
    /// The published points of model `index` in the canonical orientation. Only called when
    /// [`MeshSource::publishes_points`].
    fn published_points(&self, index: usize) -> Result<LoadedPoints, DataError> {
        Err(DataError::InvalidOption {
            name: "index",
            reason: format!("model {index}: this source publishes no points"),
        })
    }
    /// The first `max_views` published views of model `index`, framed for `image_size`-pixel
    /// images (3D-R2N2 renderings, Pix3D photographs). Only called when
    /// [`MeshSource::publishes_views`]; a model must have at least one.
    fn published_views(
        &self,
        index: usize,
        max_views: usize,
        image_size: u32,
    ) -> Result<Vec<PublishedView>, DataError> {
        let _ = (max_views, image_size);
        Err(DataError::InvalidOption {
            name: "index",
            reason: format!("model {index}: this source publishes no views"),
        })
    }
}
