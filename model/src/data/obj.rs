//! OBJ + MTL loading (through `tobj`) from a zip archive or a folder, with `Kd` colours, `d`
//! opacity and `map_Kd` textures resolved next to the MTL file.

use std::collections::HashMap;
use std::fs::File;
use std::io::{Cursor, Read};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::error::DataError;
use super::mesh::{Face, Material, Texture, TriMesh};
use super::properties::decode_text;

/// Reads files by `/`-separated path relative to a container (a zip archive or a folder).
pub trait FileReader {
    /// The whole file.
    fn read(&mut self, path: &str) -> Result<Vec<u8>, DataError>;
    /// What the container is, for messages.
    fn describe(&self) -> String;
}

/// Joins `rel` to the folder `base` (both `/`-separated), resolving `.` and `..`; `\` counts as
/// `/` and a leading `/` means the container root.
pub fn resolve_path(base: &str, rel: &str) -> String {
    let rel = rel.replace('\\', "/");
    let mut parts: Vec<&str> = Vec::new();
    let joined;
    let full: &str = if rel.starts_with('/') {
        &rel
    } else {
        joined = format!("{base}/{rel}");
        &joined
    };
    for p in full.split('/') {
        match p {
            "" | "." => {}
            ".." => {
                parts.pop();
            }
            other => parts.push(other),
        }
    }
    parts.join("/")
}

/// The folder part of a `/`-separated path (`""` for a bare name).
pub fn parent_path(path: &str) -> &str {
    path.rfind('/').map_or("", |i| &path[..i])
}

/// A zip archive (`.sh3f`); names are matched exactly, then case-insensitively.
pub struct ZipReader {
    path: PathBuf,
    archive: zip::ZipArchive<File>,
    lower: Option<HashMap<String, String>>,
}

impl ZipReader {
    /// Opens an archive.
    pub fn open(path: &Path) -> Result<Self, DataError> {
        let file = File::open(path).map_err(|e| DataError::io(path, e))?;
        let archive = zip::ZipArchive::new(file).map_err(|source| DataError::Zip {
            path: path.into(),
            what: "opening".into(),
            source,
        })?;
        Ok(ZipReader { path: path.into(), archive, lower: None })
    }

    /// Every entry name.
    pub fn names(&self) -> Vec<String> {
        self.archive.file_names().filter_map(|n| n.ok().map(|n| n.into_owned())).collect()
    }

    fn lookup(&mut self, path: &str) -> Option<String> {
        let path = path.trim_start_matches('/');
        if self.archive.index_for_name(path).is_some() {
            return Some(path.to_owned());
        }
        if self.lower.is_none() {
            let map = self.names().into_iter().map(|n| (n.to_lowercase(), n)).collect();
            self.lower = Some(map);
        }
        self.lower.as_ref().and_then(|m| m.get(&path.to_lowercase()).cloned())
    }
}

impl FileReader for ZipReader {
    fn read(&mut self, path: &str) -> Result<Vec<u8>, DataError> {
        let name = self.lookup(path).ok_or_else(|| DataError::MissingFile {
            container: self.describe(),
            path: path.to_owned(),
        })?;
        let zerr = |source| DataError::Zip {
            path: self.path.clone(),
            what: format!("reading `{name}`"),
            source,
        };
        let mut f = self.archive.by_name(&name).map_err(zerr)?;
        let mut buf = Vec::with_capacity(f.size() as usize);
        f.read_to_end(&mut buf).map_err(|e| DataError::io(self.path.join(&name), e))?;
        Ok(buf)
    }

    fn describe(&self) -> String {
        self.path.display().to_string()
    }
}

/// A folder on disk.
pub struct DirReader {
    root: PathBuf,
}

impl DirReader {
    /// Files under `root`.
    pub fn new(root: &Path) -> Self {
        DirReader { root: root.into() }
    }
}

impl FileReader for DirReader {
    fn read(&mut self, path: &str) -> Result<Vec<u8>, DataError> {
        let p = self.root.join(path.trim_start_matches('/'));
        match std::fs::read(&p) {
            Ok(b) => Ok(b),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                Err(DataError::MissingFile { container: self.describe(), path: path.to_owned() })
            }
            Err(e) => Err(DataError::io(p, e)),
        }
    }

    fn describe(&self) -> String {
        self.root.display().to_string()
    }
}

fn mtllib_names(obj_text: &str) -> Vec<String> {
    obj_text
        .lines()
        .filter_map(|l| {
            let l = l.trim_start();
            let rest = l.strip_prefix("mtllib")?;
            if !rest.starts_with([' ', '\t']) {
                return None;
            }
            let name = rest.trim();
            (!name.is_empty()).then(|| name.to_owned())
        })
        .collect()
}

/// `map_Kd [-options …] file`: the file name, options skipped (names may hold spaces).
fn texture_file(spec: &str) -> &str {
    let spec = spec.trim();
    if !spec.starts_with('-') {
        return spec;
    }
    // With options, the file is the last token.
    spec.rsplit([' ', '\t']).next().unwrap_or(spec)
}

fn keyword(line: &str) -> &str {
    line.split_whitespace().next().unwrap_or("")
}

/// The OBJ with every `v`/`vt`/`vn` line moved before everything else (order kept), or `None`
/// when a face uses negative (relative) indices, whose meaning that would change.
pub fn hoist_vertex_data(text: &str) -> Option<String> {
    let mut data = String::with_capacity(text.len());
    let mut rest = String::with_capacity(text.len());
    for line in text.lines() {
        match keyword(line) {
            "v" | "vt" | "vn" => {
                data.push_str(line);
                data.push('\n');
            }
            kw => {
                if matches!(kw, "f" | "l" | "p")
                    && line.split_whitespace().skip(1).any(|t| t.contains('-'))
                {
                    return None;
                }
                rest.push_str(line);
                rest.push('\n');
            }
        }
    }
    data.push_str(&rest);
    Some(data)
}

/// The OBJ with face corners reduced to their vertex index (`a/b/c` → `a`).
pub fn strip_face_attributes(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for line in text.lines() {
        if keyword(line) == "f" {
            out.push('f');
            for t in line.split_whitespace().skip(1) {
                out.push(' ');
                out.push_str(t.split('/').next().unwrap_or(t));
            }
        } else {
            out.push_str(line);
        }
        out.push('\n');
    }
    out
}

fn decode_texture(bytes: &[u8], path: &str) -> Result<Texture, DataError> {
    let img = image::load_from_memory(bytes)
        .map_err(|source| DataError::Image { path: path.to_owned(), source })?;
    let rgb = img.to_rgb8();
    Ok(Texture { width: rgb.width(), height: rgb.height(), rgb: rgb.into_raw() })
}

/// The `mtllib` name under which [`load_obj_with_fallback`]'s library reaches tobj (no file has
/// it: `<` and `>` are not in the libraries' names).
const FALLBACK_MTLLIB: &str = "<fallback materials>";

/// Loads an OBJ (with its MTL files and diffuse textures) from a container. Problems that still
/// leave a usable mesh (a missing MTL or texture) go to `warnings`.
pub fn load_obj(
    reader: &mut dyn FileReader,
    obj_path: &str,
    warnings: &mut Vec<String>,
) -> Result<TriMesh, DataError> {
    load_obj_with_fallback(reader, obj_path, None, warnings)
}

/// [`load_obj`] with a material library (MTL text) that `usemtl` names fall back on when the
/// OBJ's own MTL files lack them, as Sweet Home 3D's loader does with its built-in one.
pub fn load_obj_with_fallback(
    reader: &mut dyn FileReader,
    obj_path: &str,
    fallback_mtl: Option<&str>,
    warnings: &mut Vec<String>,
) -> Result<TriMesh, DataError> {
    let obj_path = resolve_path("", obj_path);
    if !obj_path.to_lowercase().ends_with(".obj") {
        return Err(DataError::UnsupportedFormat { path: obj_path });
    }
    let mut obj_text = decode_text(&reader.read(&obj_path)?);
    let obj_dir = parent_path(&obj_path).to_owned();

    // MTL files first (tobj asks for them through a closure that cannot borrow the reader).
    let mut mtl_results: HashMap<String, tobj::MTLLoadResult> = HashMap::new();
    let mut material_dir: HashMap<String, String> = HashMap::new();
    if let Some(text) = fallback_mtl {
        // Loaded before the file's own libraries, whose names then win (tobj maps a name to
        // the last library that defines it).
        obj_text = format!("mtllib {FALLBACK_MTLLIB}\n{obj_text}");
        let r = tobj::load_mtl_buf(&mut Cursor::new(text.as_bytes()));
        if let Err(e) = &r {
            warnings.push(format!("{FALLBACK_MTLLIB}: MTL: {e}"));
        }
        mtl_results.insert(FALLBACK_MTLLIB.into(), r);
    }
    for lib in mtllib_names(&obj_text).into_iter().filter(|l| l != FALLBACK_MTLLIB) {
        let mtl_path = resolve_path(&obj_dir, &lib);
        let result = match reader.read(&mtl_path) {
            Ok(bytes) => {
                let text = decode_text(&bytes);
                let r = tobj::load_mtl_buf(&mut Cursor::new(text.as_bytes()));
                if let Ok((mats, _)) = &r {
                    for m in mats {
                        material_dir.insert(m.name.clone(), parent_path(&mtl_path).to_owned());
                    }
                }
                if let Err(e) = &r {
                    warnings.push(format!("{mtl_path}: MTL: {e}; default material used"));
                }
                r
            }
            Err(e) => {
                warnings.push(format!("{e}; default material used"));
                Err(tobj::LoadError::OpenFileFailed)
            }
        };
        mtl_results.insert(lib, result);
    }
    // Spelled out, with `..Default::default()` for the fields tobj's optional features add.
    #[allow(clippy::needless_update)]
    let opts = tobj::LoadOptions {
        single_index: false,
        triangulate: true,
        ignore_points: true,
        ignore_lines: true,
        ..Default::default()
    };
    let loader = |p: &Path| -> tobj::MTLLoadResult {
        let key = p.to_string_lossy().into_owned();
        match mtl_results.get(&key) {
            Some(Ok(r)) => Ok(r.clone()),
            _ => Err(tobj::LoadError::OpenFileFailed),
        }
    };
    let parse = |text: &str| tobj::load_obj_buf(&mut Cursor::new(text.as_bytes()), &opts, loader);
    let index_error = |e: &tobj::LoadError| {
        matches!(
            e,
            tobj::LoadError::FaceVertexOutOfBounds
                | tobj::LoadError::FaceTexCoordOutOfBounds
                | tobj::LoadError::FaceNormalOutOfBounds
        )
    };
    let (models, materials) = match parse(&obj_text) {
        Ok(r) => r,
        Err(e) if index_error(&e) => {
            // Some exporters write an object's `vt`/`v` after faces that use them (Scopia's truck);
            // tobj checks indices per object. Retry with all vertex data first (same numbering,
            // valid without negative indices), then without texture coordinates and normals.
            let retried = match hoist_vertex_data(&obj_text) {
                Some(hoisted) => parse(&hoisted).inspect(|_| {
                    warnings
                        .push("faces refer to vertex data defined later in the file; read with it moved first".into());
                }),
                None => Err(e),
            };
            match retried {
                Ok(r) => r,
                Err(_) => {
                    let stripped = strip_face_attributes(&obj_text);
                    let r = parse(&stripped)
                        .map_err(|source| DataError::Obj { path: obj_path.clone(), source })?;
                    warnings.push(format!("{e}: read without texture coordinates and normals"));
                    r
                }
            }
        }
        Err(source) => return Err(DataError::Obj { path: obj_path.clone(), source }),
    };
    let tmats = materials.unwrap_or_default();

    let mut textures: HashMap<String, Option<Arc<Texture>>> = HashMap::new();
    let mut mats: Vec<Material> = Vec::with_capacity(tmats.len() + 1);
    for m in &tmats {
        let mut texture = None;
        if let Some(spec) = m.diffuse_texture.as_deref().filter(|s| !s.trim().is_empty()) {
            let dir = material_dir.get(&m.name).map_or(obj_dir.as_str(), String::as_str);
            let tex_path = resolve_path(dir, texture_file(spec));
            texture = match textures.get(&tex_path) {
                Some(t) => t.clone(),
                None => {
                    // An absolute path from the author's machine (`C:/…/wood.jpg`): try the bare
                    // file name next to the MTL too, as most loaders do.
                    let file = texture_file(spec).replace('\\', "/");
                    let base = file.rsplit('/').next().unwrap_or(&file);
                    let bytes = reader.read(&tex_path).or_else(|e| match e {
                        DataError::MissingFile { .. } if base != file => {
                            reader.read(&resolve_path(dir, base))
                        }
                        other => Err(other),
                    });
                    let t = match bytes.and_then(|b| decode_texture(&b, &tex_path)) {
                        Ok(t) => Some(Arc::new(t)),
                        Err(e) => {
                            warnings
                                .push(format!("texture of material `{}`: {e}; Kd used", m.name));
                            None
                        }
                    };
                    textures.insert(tex_path, t.clone());
                    t
                }
            };
        }
        mats.push(Material {
            name: m.name.clone(),
            diffuse: m.diffuse.map(|d| d.map(|c| c.clamp(0.0, 1.0))).unwrap_or([0.8, 0.8, 0.8]),
            alpha: m.dissolve.unwrap_or(1.0).clamp(0.0, 1.0),
            texture,
        });
    }
    let default_material = mats.len() as u32;
    mats.push(Material::default());

    let mut mesh = TriMesh { materials: mats, ..Default::default() };
    for model in &models {
        let m = &model.mesh;
        let v0 = mesh.positions.len() as u32;
        let nverts = m.positions.len() / 3;
        mesh.positions.extend(m.positions.chunks_exact(3).map(|c| [c[0], c[1], c[2]]));
        let material =
            m.material_id.filter(|&i| i < tmats.len()).map_or(default_material, |i| i as u32);
        let has_uv = !m.texcoords.is_empty() && m.texcoord_indices.len() == m.indices.len();
        for (t, tri) in m.indices.chunks_exact(3).enumerate() {
            if tri.iter().any(|&i| i as usize >= nverts) {
                return Err(DataError::BadMesh {
                    what: obj_path.clone(),
                    reason: "face index out of range".into(),
                });
            }
            let uv = if has_uv {
                let mut uv = [[0.0f32; 2]; 3];
                let mut ok = true;
                for (k, c) in uv.iter_mut().enumerate() {
                    let ti = m.texcoord_indices[t * 3 + k] as usize;
                    match (m.texcoords.get(2 * ti), m.texcoords.get(2 * ti + 1)) {
                        (Some(&u), Some(&v)) => *c = [u, v],
                        _ => ok = false,
                    }
                }
                ok.then_some(uv)
            } else {
                None
            };
            mesh.faces.push(Face { v: [tri[0] + v0, tri[1] + v0, tri[2] + v0], uv, material });
        }
    }
    mesh.validate(&obj_path)?;
    Ok(mesh)
}
