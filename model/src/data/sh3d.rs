//! Sweet Home 3D furniture libraries (`.sh3f`: zip files holding `PluginFurnitureCatalog.properties`
//! and OBJ/MTL models with their textures), read directly; and, opt-in, the default catalog inside
//! Sweet Home 3D's own jar (Debian `sweethome3d`: `DefaultFurnitureCatalog.properties`, 100 eTeks
//! entries, `license=GNU GPL / CC-BY 3.0`), which has the same keys, with the jar's fallback
//! materials (see [`jar_materials`]).
//!
//! The canonical frame is Sweet Home 3D's after `modelRotation`: y up, the front towards +z.
//! `modelRotation#N` is 9 numbers, a row-major 3×3 matrix applied as `p' = M p`
//! (`1 0 0 0 0 1 0 -1 0` turns a z-up model y-up). As Sweet Home 3D does, the rotated model is then
//! stretched per axis to the catalog size (`width` x, `height` y, `depth` z, cm) unless disabled.

use std::collections::{BTreeSet, HashMap, HashSet};
use std::path::{Path, PathBuf};

use super::error::DataError;
use super::javaclass::utf8_constants;
use super::obj::{FileReader, ZipReader, load_obj_with_fallback, parent_path, resolve_path};
use super::properties::Properties;
use super::source::{LoadedModel, MeshSource, ModelInfo};

/// The catalog file inside every library.
pub const CATALOG_FILE: &str = "PluginFurnitureCatalog.properties";

/// Where Debian puts the libraries.
pub const SYSTEM_DIR: &str = "/usr/share/sweethome3d/furniture";

/// The default catalog inside Sweet Home 3D's jar.
pub const DEFAULT_CATALOG_FILE: &str =
    "com/eteks/sweethome3d/io/DefaultFurnitureCatalog.properties";

/// Where Debian's `sweethome3d` puts the jar holding [`DEFAULT_CATALOG_FILE`].
pub const SYSTEM_JAR: &str = "/usr/share/sweethome3d/sweethome3d.jar";

/// The class of Sweet Home 3D's OBJ loader in its jar: its constants hold the material library
/// that `usemtl` names fall back on (`flwhite`, `dkdkgrey`…, Java 3D's default materials), which
/// the default catalog's OBJ files use without any `mtllib`.
pub const OBJ_LOADER_CLASS: &str = "com/eteks/sweethome3d/j3d/OBJLoader.class";

/// The licence of the default catalog's models should its file name none (7.0's names
/// `GNU GPL / CC-BY 3.0`): the jar's (Debian's copyright file for `sweethome3d`: `Files: *`,
/// © eTeks, GPL-2+).
pub const DEFAULT_CATALOG_LICENSE: &str = "GPL-2+ (Sweet Home 3D default catalog, © eTeks)";

/// One furniture entry of a catalog.
#[derive(Debug, Clone, PartialEq)]
pub struct CatalogEntry {
    /// `N` in `id#N`.
    pub index: u32,
    /// Attribution and identity.
    pub info: ModelInfo,
    /// Path of the OBJ inside the library (without the leading `/`).
    pub model_path: String,
    /// `modelRotation#N`, row-major, when present.
    pub rotation: Option<[[f32; 3]; 3]>,
}

/// A parsed catalog: its entries and the entries that had to be skipped (with why).
#[derive(Debug, Clone, Default)]
pub struct Catalog {
    /// Library-level `name=`.
    pub library_name: String,
    /// Library-level `license=`.
    pub license: String,
    /// The usable entries, by `N`.
    pub entries: Vec<CatalogEntry>,
    /// Entries skipped, as messages.
    pub skipped: Vec<String>,
    /// Read from Sweet Home 3D's jar ([`DEFAULT_CATALOG_FILE`]), not from a `.sh3f`.
    pub default_catalog: bool,
}

fn parse_floats<const N: usize>(s: &str) -> Option<[f32; N]> {
    let v: Vec<f32> = s
        .split([' ', ',', '\t'])
        .filter(|t| !t.is_empty())
        .map(str::parse)
        .collect::<Result<_, _>>()
        .ok()?;
    let arr: [f32; N] = v.try_into().ok()?;
    arr.iter().all(|x| x.is_finite()).then_some(arr)
}

/// Parses `modelRotation` text (9 numbers, row-major).
pub fn parse_rotation(s: &str) -> Option<[[f32; 3]; 3]> {
    let m: [f32; 9] = parse_floats(s)?;
    Some([[m[0], m[1], m[2]], [m[3], m[4], m[5]], [m[6], m[7], m[8]]])
}

/// Reads the entries of a catalog. `library` names the library in messages and `origin`.
pub fn parse_catalog(props: &Properties, library: &str) -> Catalog {
    let mut indices = BTreeSet::new();
    for (k, _) in props.iter() {
        if let Some((_, n)) = k.rsplit_once('#')
            && let Ok(n) = n.parse::<u32>()
        {
            indices.insert(n);
        }
    }
    let library_license = props.get("license").unwrap_or("").to_owned();
    let mut cat = Catalog {
        library_name: props.get("name").unwrap_or(library).to_owned(),
        license: library_license.clone(),
        ..Default::default()
    };
    for n in indices {
        let get = |k: &str| props.get(&format!("{k}#{n}")).map(str::trim);
        let (Some(id), Some(model)) = (get("id"), get("model")) else {
            if get("id").is_some() || get("model").is_some() || get("name").is_some() {
                cat.skipped.push(format!("{library}: entry #{n} has no id or no model"));
            }
            continue;
        };
        let rotation = match get("modelRotation") {
            None => None,
            Some(r) => match parse_rotation(r) {
                Some(m) => Some(m),
                None => {
                    cat.skipped
                        .push(format!("{library}: entry #{n} ({id}): bad modelRotation `{r}`"));
                    continue;
                }
            },
        };
        let dims = [get("width"), get("height"), get("depth")];
        let size_cm = match dims {
            [Some(w), Some(h), Some(d)] => {
                match (w.parse::<f32>(), h.parse::<f32>(), d.parse::<f32>()) {
                    (Ok(w), Ok(h), Ok(d)) if w > 0.0 && h > 0.0 && d > 0.0 => Some([w, h, d]),
                    _ => None,
                }
            }
            _ => None,
        };
        let model_path = resolve_path("", model);
        cat.entries.push(CatalogEntry {
            index: n,
            info: ModelInfo {
                id: id.to_owned(),
                name: get("name").unwrap_or(id).to_owned(),
                category: get("category").unwrap_or("").to_owned(),
                creator: get("creator").unwrap_or("").to_owned(),
                license: get("license").map_or_else(|| library_license.clone(), str::to_owned),
                source: "sh3d".into(),
                origin: format!("{library}:/{model_path}"),
                license_files: Vec::new(),
                size_cm,
            },
            model_path,
            rotation,
        });
    }
    cat
}

/// Reads the catalog of one `.sh3f` library (or of Sweet Home 3D's jar, whose
/// [`DEFAULT_CATALOG_FILE`] is read when there is no [`CATALOG_FILE`]), with the licence files
/// beside each model.
pub fn read_library(path: &Path) -> Result<Catalog, DataError> {
    let mut zip = ZipReader::open(path)?;
    let names = zip.names();
    let is_jar =
        !names.iter().any(|n| n == CATALOG_FILE) && names.iter().any(|n| n == DEFAULT_CATALOG_FILE);
    let bytes = zip.read(if is_jar { DEFAULT_CATALOG_FILE } else { CATALOG_FILE })?;
    let props = Properties::parse_bytes(&bytes)?;
    let lib = path
        .file_name()
        .map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned());
    let mut cat = parse_catalog(&props, &lib);
    cat.default_catalog = is_jar;
    // Should the jar's catalog name no licence, its models have the jar's.
    if is_jar && cat.license.is_empty() {
        cat.license = DEFAULT_CATALOG_LICENSE.into();
        for e in cat.entries.iter_mut().filter(|e| e.info.license.is_empty()) {
            e.info.license = DEFAULT_CATALOG_LICENSE.into();
        }
    }
    for e in &mut cat.entries {
        let dir = parent_path(&e.model_path);
        if dir.is_empty() {
            continue;
        }
        let prefix = format!("{dir}/");
        e.info.license_files = names
            .iter()
            .filter(|n| {
                n.starts_with(&prefix) && !n.ends_with('/') && n.to_lowercase().contains("licen")
            })
            .cloned()
            .collect();
        e.info.license_files.sort();
    }
    Ok(cat)
}

/// The default places of Sweet Home 3D's jar: [`SYSTEM_JAR`], then
/// `~/.cache/densepcr/sh3d/root/usr/share/sweethome3d/sweethome3d.jar` (a `dpkg -x` there).
pub fn default_jars() -> Vec<PathBuf> {
    let mut v = vec![PathBuf::from(SYSTEM_JAR)];
    if let Some(home) = std::env::var_os("HOME") {
        v.push(
            PathBuf::from(home)
                .join(".cache/densepcr/sh3d/root/usr/share/sweethome3d/sweethome3d.jar"),
        );
    }
    v
}

/// The built-in material library of Sweet Home 3D's OBJ loader, as MTL text, read from
/// [`OBJ_LOADER_CLASS`] in `jar` (the longest string constant that is a run of `newmtl` blocks).
pub fn jar_materials(jar: &Path) -> Result<String, DataError> {
    let bad = |reason: String| DataError::NotSh3dJar { path: jar.to_path_buf(), reason };
    let class = ZipReader::open(jar)?.read(OBJ_LOADER_CLASS)?;
    let strings = utf8_constants(&class).map_err(|e| bad(format!("{OBJ_LOADER_CLASS}: {e}")))?;
    strings
        .into_iter()
        .filter(|s| s.starts_with("newmtl ") && s.contains("\nKd "))
        .max_by_key(String::len)
        .ok_or_else(|| bad(format!("{OBJ_LOADER_CLASS} holds no material library")))
}

/// `jar`, or the first of [`default_jars`] that exists when `None`. Errors: none found, with how
/// to install it.
pub fn find_jar(jar: Option<&Path>) -> Result<PathBuf, DataError> {
    let candidates = match jar {
        Some(j) => vec![j.to_path_buf()],
        None => default_jars(),
    };
    candidates.iter().find(|p| p.is_file()).cloned().ok_or_else(|| DataError::Sh3dJarMissing {
        searched: candidates.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(", "),
    })
}

/// The default folders searched for libraries: `/usr/share/sweethome3d/furniture`, then
/// `~/.cache/densepcr/sh3d/root/usr/share/sweethome3d/furniture` (a `dpkg -x` there).
pub fn default_dirs() -> Vec<PathBuf> {
    let mut v = vec![PathBuf::from(SYSTEM_DIR)];
    if let Some(home) = std::env::var_os("HOME") {
        v.push(
            PathBuf::from(home).join(".cache/densepcr/sh3d/root/usr/share/sweethome3d/furniture"),
        );
    }
    v
}

fn sh3f_files(dir: &Path) -> Vec<PathBuf> {
    let Ok(rd) = std::fs::read_dir(dir) else { return Vec::new() };
    let mut v: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x.eq_ignore_ascii_case("sh3f")))
        .collect();
    v.sort();
    v
}

/// All Sweet Home 3D libraries of a folder, as one source.
pub struct Sh3dSource {
    libraries: Vec<PathBuf>,
    entries: Vec<(usize, CatalogEntry)>,
    infos: Vec<ModelInfo>,
    warnings: Vec<String>,
    default_catalog: bool,
    /// Per library: the material library its OBJ files fall back on (the jar's).
    fallback_mtl: Vec<Option<String>>,
    /// Stretch each model to its catalog size as Sweet Home 3D shows it (default true).
    pub apply_catalog_size: bool,
}

impl Sh3dSource {
    /// Opens `dir`, or the first of [`default_dirs`] holding libraries when `None`. Without any
    /// `.sh3f` the error says how to install them.
    pub fn open(dir: Option<&Path>) -> Result<Self, DataError> {
        let candidates: Vec<PathBuf> = match dir {
            Some(d) => vec![d.to_path_buf()],
            None => default_dirs(),
        };
        let Some(libs) = candidates.iter().map(|d| sh3f_files(d)).find(|l| !l.is_empty()) else {
            let searched =
                candidates.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(", ");
            return Err(DataError::Sh3dMissing { searched });
        };
        Self::from_libraries(&libs)
    }

    /// [`Sh3dSource::open`] with Sweet Home 3D's jar after the libraries, for its default
    /// catalog's models too (an id a library already has is skipped, with a warning). Without
    /// libraries in `dir` (or in [`default_dirs`] when `None`), the jar's models alone.
    pub fn open_with_jar(dir: Option<&Path>, jar: &Path) -> Result<Self, DataError> {
        let candidates: Vec<PathBuf> = match dir {
            Some(d) => vec![d.to_path_buf()],
            None => default_dirs(),
        };
        let mut libs =
            candidates.iter().map(|d| sh3f_files(d)).find(|l| !l.is_empty()).unwrap_or_default();
        let no_libraries = libs.is_empty();
        libs.push(jar.to_path_buf());
        let not_jar = |reason: String| DataError::NotSh3dJar { path: jar.to_path_buf(), reason };
        if !read_library(jar).map_err(|e| not_jar(e.to_string()))?.default_catalog {
            return Err(not_jar(format!(
                "it has a {CATALOG_FILE}: pass its folder as the libraries' instead"
            )));
        }
        let mut src = Self::from_libraries(&libs)?;
        if no_libraries {
            let searched =
                candidates.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(", ");
            src.warnings.insert(
                0,
                format!("no .sh3f libraries in {searched}: only the jar's default catalog"),
            );
        }
        Ok(src)
    }

    /// A source over given library files.
    pub fn from_libraries(libs: &[PathBuf]) -> Result<Self, DataError> {
        let mut src = Sh3dSource {
            libraries: libs.to_vec(),
            entries: Vec::new(),
            infos: Vec::new(),
            warnings: Vec::new(),
            default_catalog: false,
            fallback_mtl: vec![None; libs.len()],
            apply_catalog_size: true,
        };
        let mut seen = HashSet::new();
        // The same file at the same size and turn under two ids is one shape: listed twice, it
        // could land in both splits (the jar's eight light sources share one ball).
        let mut shapes: HashMap<(usize, String, String), String> = HashMap::new();
        for (li, lib) in libs.iter().enumerate() {
            let cat = match read_library(lib) {
                Ok(c) => c,
                Err(e) => {
                    src.warnings.push(format!("library skipped: {e}"));
                    continue;
                }
            };
            src.warnings.extend(cat.skipped);
            src.default_catalog |= cat.default_catalog;
            if cat.default_catalog {
                match jar_materials(lib) {
                    Ok(m) => src.fallback_mtl[li] = Some(m),
                    Err(e) => src
                        .warnings
                        .push(format!("{e}: the default catalog's `usemtl` names render grey")),
                }
            }
            for e in cat.entries {
                if !seen.insert(e.info.id.clone()) {
                    src.warnings.push(format!(
                        "{}: duplicate id `{}` skipped",
                        lib.display(),
                        e.info.id
                    ));
                    continue;
                }
                let shape = (
                    li,
                    e.model_path.to_lowercase(),
                    format!("{:?} {:?}", e.info.size_cm, e.rotation),
                );
                if let Some(first) = shapes.get(&shape) {
                    src.warnings.push(format!(
                        "{}: `{}` skipped: the same model, size and turn as `{first}`",
                        lib.display(),
                        e.info.id
                    ));
                    continue;
                }
                shapes.insert(shape, e.info.id.clone());
                src.infos.push(e.info.clone());
                src.entries.push((li, e));
            }
        }
        if src.infos.is_empty() && !src.warnings.is_empty() {
            return Err(DataError::Catalog {
                library: libs
                    .iter()
                    .map(|l| l.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", "),
                index: 0,
                reason: format!("no usable entries: {}", src.warnings.join("; ")),
            });
        }
        Ok(src)
    }

    /// The library files.
    pub fn libraries(&self) -> &[PathBuf] {
        &self.libraries
    }

    /// The catalog entry of model `index`.
    pub fn entry(&self, index: usize) -> Option<&CatalogEntry> {
        self.entries.get(index).map(|(_, e)| e)
    }
}

impl MeshSource for Sh3dSource {
    /// `sh3d`; `sh3d-default` with the jar's default catalog, so that the two sets never share
    /// a cache.
    fn cache_name(&self) -> String {
        if self.default_catalog { "sh3d-default".into() } else { "sh3d".into() }
    }

    fn models(&self) -> &[ModelInfo] {
        &self.infos
    }

    fn load(&self, index: usize) -> Result<LoadedModel, DataError> {
        let (li, e) = self.entries.get(index).ok_or(DataError::InvalidOption {
            name: "index",
            reason: format!("no model {index}"),
        })?;
        let lib = &self.libraries[*li];
        let mut zip = ZipReader::open(lib)?;
        let mut warnings = Vec::new();
        let mut mesh = load_obj_with_fallback(
            &mut zip,
            &e.model_path,
            self.fallback_mtl[*li].as_deref(),
            &mut warnings,
        )?;
        if let Some(r) = &e.rotation {
            mesh.transform_linear(r);
        }
        if self.apply_catalog_size
            && let (Some(size), Some((lo, hi))) = (e.info.size_cm, mesh.bbox())
        {
            let mut s = [1.0f32; 3];
            for k in 0..3 {
                let ext = hi[k] - lo[k];
                // A flat axis (a rug, a picture) keeps its zero thickness.
                s[k] = if ext > 1e-9 { size[k] / ext } else { 1.0 };
            }
            mesh.scale_axes(s);
        }
        Ok(LoadedModel { mesh, warnings })
    }

    fn listing_warnings(&self) -> Vec<String> {
        self.warnings.clone()
    }
}
