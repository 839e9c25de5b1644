//! Any folder of meshes: every OBJ, STL, PLY, OFF and glTF file below it, the category being the first
//! sub-folder (`chairs/ikea/a.obj` → `chairs`; files at the top → `uncategorized`), the id the
//! path relative to the folder with `/` separators. Meshes are taken as y up, front towards +z
//! unless [`FolderSource::orientation`] says otherwise.
//!
//! The formats of [`UNSUPPORTED_MESH_EXTENSIONS`] are listed as skipped.

use std::path::{Path, PathBuf};

use super::error::DataError;
use super::frame::Orientation;
use super::meshfile::{load_gltf, load_off, load_ply, load_stl};
use super::obj::{DirReader, FileReader, load_obj};
use super::source::{LoadedModel, MeshSource, ModelInfo};

/// Mesh file extensions this version reads (lower case).
pub const MESH_EXTENSIONS: &[&str] = &["obj", "stl", "ply", "off", "gltf", "glb"];

/// Extensions recognised as meshes that this version cannot read yet.
pub const UNSUPPORTED_MESH_EXTENSIONS: &[&str] = &["fbx", "dae", "3ds"];

/// A folder of OBJ, STL, PLY, OFF and glTF meshes.
pub struct FolderSource {
    /// Which file axes are up and front; turned to y up, front +z on load.
    pub orientation: Orientation,
    root: PathBuf,
    infos: Vec<ModelInfo>,
    warnings: Vec<String>,
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> Result<(), DataError> {
    let rd = std::fs::read_dir(dir).map_err(|e| DataError::io(dir, e))?;
    let mut entries: Vec<PathBuf> = rd.filter_map(|e| e.ok().map(|e| e.path())).collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            walk(&p, out)?;
        } else {
            out.push(p);
        }
    }
    Ok(())
}

impl FolderSource {
    /// Lists the meshes under `root`.
    pub fn open(root: &Path) -> Result<Self, DataError> {
        if !root.is_dir() {
            return Err(DataError::io(
                root,
                std::io::Error::new(std::io::ErrorKind::NotFound, "not a folder"),
            ));
        }
        let mut files = Vec::new();
        walk(root, &mut files)?;
        let mut infos = Vec::new();
        let mut warnings = Vec::new();
        for f in files {
            let Ok(rel) = f.strip_prefix(root) else { continue };
            let parts: Vec<String> =
                rel.components().map(|c| c.as_os_str().to_string_lossy().into_owned()).collect();
            let id = parts.join("/");
            let ext = f.extension().map(|e| e.to_string_lossy().to_lowercase()).unwrap_or_default();
            if !MESH_EXTENSIONS.contains(&ext.as_str()) {
                if UNSUPPORTED_MESH_EXTENSIONS.contains(&ext.as_str()) {
                    let read = MESH_EXTENSIONS.join(", ");
                    warnings.push(format!(
                        "{id}: .{ext} meshes are not read in this version (only {read}); skipped"
                    ));
                }
                continue;
            }
            let category = if parts.len() > 1 { parts[0].clone() } else { "uncategorized".into() };
            let name =
                f.file_stem().map_or_else(|| id.clone(), |s| s.to_string_lossy().into_owned());
            infos.push(ModelInfo {
                id,
                name,
                category,
                creator: String::new(),
                license: String::new(),
                source: "folder".into(),
                origin: f.display().to_string(),
                license_files: Vec::new(),
                size_cm: None,
            });
        }
        Ok(FolderSource { orientation: Orientation::default(), root: root.into(), infos, warnings })
    }
}

impl MeshSource for FolderSource {
    fn cache_name(&self) -> String {
        let base = self
            .root
            .file_name()
            .map_or_else(|| "root".into(), |n| n.to_string_lossy().into_owned());
        let clean: String = base
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' })
            .collect();
        format!("folder-{clean}")
    }

    fn models(&self) -> &[ModelInfo] {
        &self.infos
    }

    fn load(&self, index: usize) -> Result<LoadedModel, DataError> {
        let info = self.infos.get(index).ok_or(DataError::InvalidOption {
            name: "index",
            reason: format!("no model {index}"),
        })?;
        let mut reader = DirReader::new(&self.root);
        let mut warnings = Vec::new();
        let ext = info.id.rsplit('.').next().unwrap_or_default().to_lowercase();
        let mut mesh = match ext.as_str() {
            "stl" => load_stl(&reader.read(&info.id)?, &info.id)?,
            "ply" => load_ply(&reader.read(&info.id)?, &info.id)?,
            "off" => load_off(&reader.read(&info.id)?, &info.id)?,
            "gltf" | "glb" => load_gltf(&self.root.join(&info.id), &info.id, &mut warnings)?,
            _ => load_obj(&mut reader, &info.id, &mut warnings)?,
        };
        self.orientation.apply(&mut mesh);
        Ok(LoadedModel { mesh, warnings })
    }

    fn listing_warnings(&self) -> Vec<String> {
        self.warnings.clone()
    }
}
