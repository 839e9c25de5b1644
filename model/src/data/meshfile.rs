//! STL, PLY, OFF and glTF meshes (for `--source folder`), read by well-kept crates (`stl_io`,
//! `ply-rs-bw`, `off-rs`, `gltf`) into the same [`TriMesh`] the OBJ reader makes. STL carries no
//! colour, so it gets the default material. PLY vertex or face colours and OFF face or vertex
//! colours become per-face materials ([`FaceColours`]); glTF materials give their base colour
//! factor, and their base colour texture where they have one (with the primitive's texture
//! coordinates).

use std::collections::HashMap;
use std::io::Cursor;
use std::path::Path;
use std::sync::Arc;

use super::error::DataError;
use super::mesh::{Face, Material, Texture, TriMesh};

fn bad(path: &str, reason: String) -> DataError {
    DataError::BadMesh { what: path.to_owned(), reason }
}

/// Reads binary or ASCII STL (`stl_io` tells them apart and merges equal vertices).
pub fn load_stl(bytes: &[u8], path: &str) -> Result<TriMesh, DataError> {
    // A binary STL's header claims its triangle count; check it against the file before stl_io
    // reserves room for them, so a damaged file fails instead of asking for gigabytes.
    if !bytes.starts_with(b"solid") && bytes.len() >= 84 {
        let claimed = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as usize;
        if claimed.saturating_mul(50) > bytes.len() - 84 {
            return Err(bad(
                path,
                format!(
                    "STL: header claims {claimed} triangles, the file holds {}",
                    (bytes.len() - 84) / 50
                ),
            ));
        }
    }
    let stl =
        stl_io::read_stl(&mut Cursor::new(bytes)).map_err(|e| bad(path, format!("STL: {e}")))?;
    let positions = stl.vertices.iter().map(|v| [v[0], v[1], v[2]]).collect();
    let mut faces = Vec::with_capacity(stl.faces.len());
    for t in &stl.faces {
        let [a, b, c] = t.vertices;
        let idx =
            |i: usize| u32::try_from(i).map_err(|_| bad(path, "STL: too many vertices".into()));
        faces.push(Face { v: [idx(a)?, idx(b)?, idx(c)?], uv: None, material: 0 });
    }
    let mesh = TriMesh { positions, faces, materials: Vec::new() };
    mesh.validate(path)?;
    Ok(mesh)
}

/// Per-face colours as materials. The renderer shades a face in one material's colour, so a
/// face's colour is quantised to 5 bits a channel (32 levels, 1/64 at most from the file's
/// colour: below what a 128×128 view shows) and faces of equal colour share a material; a mesh
/// then has at most 32,768 materials however many vertices carry a colour.
#[derive(Debug, Default)]
pub struct FaceColours {
    materials: Vec<Material>,
    index: HashMap<[u8; 3], u32>,
}

impl FaceColours {
    /// The material of a face of colour `rgb` (each channel in `[0, 1]`; clamped, NaN as 0).
    pub fn material(&mut self, rgb: [f32; 3]) -> u32 {
        let q = rgb.map(|c| (c.clamp(0.0, 1.0) * 31.0).round() as u8);
        let materials = &mut self.materials;
        *self.index.entry(q).or_insert_with(|| {
            let name = format!("colour #{:02x}{:02x}{:02x}", q[0] * 8, q[1] * 8, q[2] * 8);
            materials.push(Material::colour(&name, q.map(|c| f32::from(c) / 31.0)));
            (materials.len() - 1) as u32
        })
    }

    /// The mean colour of a face's corners, when every corner has one.
    fn mean(corners: &[usize], colour_of: impl Fn(usize) -> Option<[f32; 3]>) -> Option<[f32; 3]> {
        let mut sum = [0.0f32; 3];
        for &c in corners {
            let rgb = colour_of(c)?;
            for k in 0..3 {
                sum[k] += rgb[k];
            }
        }
        let n = corners.len().max(1) as f32;
        Some(sum.map(|s| s / n))
    }

    /// The materials made, in index order.
    pub fn into_materials(self) -> Vec<Material> {
        self.materials
    }
}

/// A PLY colour channel in `[0, 1]`: 8-bit integers over 255, 16-bit over 65,535, floats as
/// they are (other integer types over 255, clamped later).
fn ply_channel(p: &ply_rs_bw::ply::Property) -> Option<f32> {
    use ply_rs_bw::ply::Property as P;
    match p {
        P::UChar(v) => Some(f32::from(*v) / 255.0),
        P::UShort(v) => Some(f32::from(*v) / 65535.0),
        P::Float(v) => Some(*v),
        P::Double(v) => Some(*v as f32),
        other => other.to_f32_lossy().map(|v| v / 255.0),
    }
}

/// The `red green blue` (or `r g b`, or `diffuse_red …`) colour of a PLY element, if it has one.
fn ply_colour(e: &ply_rs_bw::ply::DefaultElement) -> Option<[f32; 3]> {
    for names in [
        ["red", "green", "blue"],
        ["r", "g", "b"],
        ["diffuse_red", "diffuse_green", "diffuse_blue"],
    ] {
        if let (Some(r), Some(g), Some(b)) = (e.get(names[0]), e.get(names[1]), e.get(names[2])) {
            return Some([ply_channel(r)?, ply_channel(g)?, ply_channel(b)?]);
        }
    }
    None
}

/// Reads ASCII or binary PLY: `vertex` elements with `x y z` of any numeric type, `face`
/// elements with a `vertex_indices` (or `vertex_index`) list of any integer type; polygons are
/// fanned into triangles. A face's colour is its own `red green blue` where the face element
/// has them, else the mean of its corners' vertex colours, else the default material's grey.
pub fn load_ply(bytes: &[u8], path: &str) -> Result<TriMesh, DataError> {
    let parser = ply_rs_bw::parser::Parser::<ply_rs_bw::ply::DefaultElement>::new();
    let ply =
        parser.read_ply(&mut Cursor::new(bytes)).map_err(|e| bad(path, format!("PLY: {e}")))?;
    let vertices =
        ply.payload.get("vertex").ok_or_else(|| bad(path, "PLY: no `vertex` element".into()))?;
    let mut positions = Vec::with_capacity(vertices.len());
    let mut vertex_colours = Vec::with_capacity(vertices.len());
    for (i, v) in vertices.iter().enumerate() {
        let coord = |k: &str| {
            v.get(k)
                .and_then(|p| p.to_f32_lossy())
                .ok_or_else(|| bad(path, format!("PLY: vertex {i} has no numeric `{k}`")))
        };
        positions.push([coord("x")?, coord("y")?, coord("z")?]);
        vertex_colours.push(ply_colour(v));
    }
    let polys = ply
        .payload
        .get("face")
        .ok_or_else(|| bad(path, "PLY: no `face` element (a point cloud, not a mesh)".into()))?;
    let mut polygons = Polygons::default();
    for (i, f) in polys.iter().enumerate() {
        let idx = f
            .get("vertex_indices")
            .or_else(|| f.get("vertex_index"))
            .and_then(|p| p.to_u32_list())
            .ok_or_else(|| {
                bad(
                    path,
                    format!("PLY: face {i} has no non-negative integer `vertex_indices` list"),
                )
            })?;
        let corners: Vec<usize> = idx.iter().map(|&v| v as usize).collect();
        let rgb = ply_colour(f)
            .or_else(|| FaceColours::mean(&corners, |c| vertex_colours.get(c).copied().flatten()));
        polygons.push(&idx, rgb);
    }
    let mesh = polygons.into_mesh(positions);
    mesh.validate(path)?;
    Ok(mesh)
}

/// Polygons as triangles with their colours, for the PLY and OFF readers.
#[derive(Debug, Default)]
struct Polygons {
    faces: Vec<Face>,
    colours: FaceColours,
    /// Whether any face has a colour.
    coloured: bool,
}

/// The material of a face without a colour until [`Polygons::into_mesh`] knows whether others
/// have one.
const NO_COLOUR: u32 = u32::MAX;

impl Polygons {
    /// Adds the polygon `idx` as a fan from its first corner (as OBJ readers triangulate convex
    /// polygons), in colour `rgb` where it has one.
    fn push(&mut self, idx: &[u32], rgb: Option<[f32; 3]>) {
        let material = match rgb {
            Some(rgb) => {
                self.coloured = true;
                self.colours.material(rgb)
            }
            None => NO_COLOUR,
        };
        for k in 2..idx.len() {
            self.faces.push(Face { v: [idx[0], idx[k - 1], idx[k]], uv: None, material });
        }
    }

    /// The mesh: faces without a colour get a default material appended after the colours; a
    /// mesh without any colour keeps an empty material list (all default), as STL does.
    fn into_mesh(self, positions: Vec<[f32; 3]>) -> TriMesh {
        let Polygons { mut faces, colours, coloured } = self;
        if !coloured {
            for f in &mut faces {
                f.material = 0;
            }
            return TriMesh { positions, faces, materials: Vec::new() };
        }
        let mut materials = colours.into_materials();
        if faces.iter().any(|f| f.material == NO_COLOUR) {
            let default = materials.len() as u32;
            materials.push(Material::default());
            for f in faces.iter_mut().filter(|f| f.material == NO_COLOUR) {
                f.material = default;
            }
        }
        TriMesh { positions, faces, materials }
    }
}

/// Reads ASCII OFF (Princeton Shape Benchmark, ModelNet) with `off-rs`: vertices, then faces
/// as `n i₁ … iₙ [r g b [a]]`, polygons fanned into triangles. Also takes a `COFF` header
/// (vertex colours) and ModelNet's fused first line (`OFF1234 5678 0`, the header and counts
/// run together in many ModelNet files), which `off-rs` alone does not. A face's colour is its
/// own, else the mean of its corners' vertex colours, else the default grey. Colours are
/// 0–255 integers or 0–1 floats, with or without alpha (tried in that order: `off-rs` parses
/// one format per file).
pub fn load_off(bytes: &[u8], path: &str) -> Result<TriMesh, DataError> {
    use off_rs::parser::{
        color_format::ColorFormat,
        error::Kind,
        options::{Limits, Options},
    };
    let text = std::str::from_utf8(bytes)
        .map_err(|e| bad(path, format!("OFF: not text ({e}); binary OFF is not read")))?;
    let text = off_header(text).map_err(|reason| bad(path, format!("OFF: {reason}")))?;
    let mut last = None;
    let mut parsed = None;
    for color_format in [
        ColorFormat::RGBInteger,
        ColorFormat::RGBAInteger,
        ColorFormat::RGBFloat,
        ColorFormat::RGBAFloat,
    ] {
        // The file's own size bounds what it can hold; off-rs's default limits (10,000 vertices,
        // 1,000 faces) would refuse most real meshes.
        let options = Options { color_format, limits: Limits::MAX };
        match off_rs::parse(&text, options) {
            Ok(m) => {
                parsed = Some(m);
                break;
            }
            Err(off_rs::Error::ParserError(e)) if e.kind == Kind::InvalidColor => {
                last = Some(e.to_string())
            }
            Err(e) => return Err(bad(path, format!("OFF: {e}"))),
        }
    }
    let off = parsed.ok_or_else(|| bad(path, format!("OFF: {}", last.unwrap_or_default())))?;
    let n = off.vertices.len();
    if u32::try_from(n).is_err() {
        return Err(bad(path, "OFF: too many vertices".into()));
    }
    let positions: Vec<[f32; 3]> =
        off.vertices.iter().map(|v| [v.position.x, v.position.y, v.position.z]).collect();
    let vertex_colour =
        |i: usize| off.vertices.get(i).and_then(|v| v.color).map(|c| [c.red, c.green, c.blue]);
    let mut polygons = Polygons::default();
    for (i, f) in off.faces.iter().enumerate() {
        if let Some(&v) = f.vertices.iter().find(|&&v| v >= n) {
            return Err(bad(path, format!("OFF: face {i} refers to vertex {v} of {n}")));
        }
        let idx: Vec<u32> = f.vertices.iter().map(|&v| v as u32).collect();
        let rgb = f
            .color
            .map(|c| [c.red, c.green, c.blue])
            .or_else(|| FaceColours::mean(&f.vertices, vertex_colour));
        polygons.push(&idx, rgb);
    }
    let mesh = polygons.into_mesh(positions);
    mesh.validate(path)?;
    Ok(mesh)
}

/// The OFF text with its header as `off-rs` reads it: `OFF` alone on its line. Splits ModelNet's
/// fused `OFF<counts>` line and turns `COFF` into `OFF` (`off-rs` reads vertex colours after
/// the position on any vertex line); refuses the variants whose vertex lines hold something
/// else (normals, texture coordinates, other dimensions) and binary OFF.
fn off_header(text: &str) -> Result<std::borrow::Cow<'_, str>, String> {
    use std::borrow::Cow;
    let mut offset = 0;
    for line in text.split_inclusive('\n') {
        let content = line.split('#').next().unwrap_or("").trim();
        if content.is_empty() {
            offset += line.len();
            continue;
        }
        let rest = &text[offset + line.len()..];
        let mut words = content.split_whitespace();
        let first = words.next().unwrap_or("");
        let tail: Vec<&str> = words.collect();
        if tail.first() == Some(&"BINARY") {
            return Err("binary OFF is not read".into());
        }
        let keyword = first.trim_end_matches(|c: char| c.is_ascii_digit());
        let fused = &first[keyword.len()..];
        return match keyword {
            "OFF" if fused.is_empty() && tail.is_empty() => Ok(Cow::Borrowed(text)),
            "OFF" | "COFF" => {
                let counts: Vec<&str> =
                    std::iter::once(fused).filter(|s| !s.is_empty()).chain(tail).collect();
                Ok(Cow::Owned(format!("{}OFF\n{}\n{rest}", &text[..offset], counts.join(" "))))
            }
            _ if first.ends_with("OFF") => Err(format!(
                "`{first}` files (normals, texture coordinates or other dimensions on each vertex) are not read; OFF and COFF are"
            )),
            _ => Err(format!("the first line is `{content}`, not an OFF header")),
        };
    }
    Err("empty file".into())
}

/// Reads glTF 2.0 (`.gltf` with its buffers, or `.glb`): every triangle primitive of the default
/// scene (or the first), placed by its node's world transform, with its material's base colour.
pub fn load_gltf(
    file: &Path,
    path: &str,
    warnings: &mut Vec<String>,
) -> Result<TriMesh, DataError> {
    let (doc, buffers, images) = gltf::import(file).map_err(|e| bad(path, format!("glTF: {e}")))?;
    let scene = doc
        .default_scene()
        .or_else(|| doc.scenes().next())
        .ok_or_else(|| bad(path, "glTF: no scene".into()))?;
    let mut mesh = TriMesh::default();
    let mut material_of = std::collections::HashMap::new();
    let identity =
        [[1.0f32, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
    let mut stack: Vec<(gltf::Node, [[f32; 4]; 4])> =
        scene.nodes().map(|n| (n, identity)).collect();
    let mut skipped = 0usize;
    while let Some((node, parent)) = stack.pop() {
        let world = mat_mul(&parent, &node.transform().matrix());
        for child in node.children() {
            stack.push((child, world));
        }
        let Some(m) = node.mesh() else { continue };
        for prim in m.primitives() {
            if prim.mode() != gltf::mesh::Mode::Triangles {
                skipped += 1;
                continue;
            }
            let reader = prim.reader(|b| buffers.get(b.index()).map(|d| &d.0[..]));
            let Some(pos) = reader.read_positions() else { continue };
            let base = u32::try_from(mesh.positions.len())
                .map_err(|_| bad(path, "glTF: too many vertices".into()))?;
            let start = mesh.positions.len();
            mesh.positions.extend(pos.map(|p| transform_point(&world, p)));
            let n = (mesh.positions.len() - start) as u32;
            let idx: Vec<u32> = match reader.read_indices() {
                Some(i) => i.into_u32().collect(),
                None => (0..n).collect(),
            };
            let mat = prim.material();
            let key = mat.index();
            let pbr = mat.pbr_metallic_roughness();
            let tex_info = pbr.base_color_texture();
            let material = *material_of.entry(key).or_insert_with(|| {
                // A primitive without a material would be glTF's default white, unseen on the
                // white background: it gets the grey every source's default material has.
                mesh.materials.push(match key {
                    None => Material::default(),
                    Some(k) => {
                        let [r, g, b, a] = pbr.base_color_factor();
                        let texture = tex_info.as_ref().and_then(|info| {
                            let t = images.get(info.texture().source().index()).and_then(texture_of);
                            if t.is_none() {
                                warnings.push(format!("{path}: glTF material {k}: its base colour texture is in a pixel format not read; base colour used"));
                            }
                            t
                        });
                        Material { alpha: a, texture, ..Material::colour(&format!("glTF material {k}"), [r, g, b]) }
                    }
                });
                (mesh.materials.len() - 1) as u32
            });
            // glTF puts texture v = 0 at the image's top row, OBJ (and `Texture::sample`) at its
            // bottom: flip v.
            let uvs: Option<Vec<[f32; 2]>> = tex_info
                .as_ref()
                .and_then(|info| reader.read_tex_coords(info.tex_coord()))
                .map(|t| t.into_f32().map(|[u, v]| [u, 1.0 - v]).collect())
                .filter(|t: &Vec<[f32; 2]>| t.len() == n as usize);
            for t in idx.chunks_exact(3) {
                let uv = uvs.as_ref().and_then(|uvs| {
                    Some([
                        *uvs.get(t[0] as usize)?,
                        *uvs.get(t[1] as usize)?,
                        *uvs.get(t[2] as usize)?,
                    ])
                });
                mesh.faces.push(Face { v: [base + t[0], base + t[1], base + t[2]], uv, material });
            }
        }
    }
    if skipped > 0 {
        warnings
            .push(format!("{path}: {skipped} glTF primitives that are not triangle lists skipped"));
    }
    mesh.validate(path)?;
    Ok(mesh)
}

/// A decoded glTF image as an RGB8 texture (8- and 16-bit grey, grey+alpha, RGB and RGBA; alpha
/// dropped; float images are not read).
fn texture_of(img: &gltf::image::Data) -> Option<Arc<Texture>> {
    use gltf::image::Format;
    let px = img.width as usize * img.height as usize;
    let (channels, bytes_per) = match img.format {
        Format::R8 => (1, 1),
        Format::R8G8 => (2, 1),
        Format::R8G8B8 => (3, 1),
        Format::R8G8B8A8 => (4, 1),
        Format::R16 => (1, 2),
        Format::R16G16 => (2, 2),
        Format::R16G16B16 => (3, 2),
        Format::R16G16B16A16 => (4, 2),
        _ => return None,
    };
    if img.pixels.len() != px * channels * bytes_per {
        return None;
    }
    // The gltf crate lays 16-bit samples out in native byte order (little-endian on every
    // target this builds for): the high byte is the second.
    let at = |i: usize, c: usize| img.pixels[(i * channels + c) * bytes_per + bytes_per - 1];
    let mut rgb = Vec::with_capacity(px * 3);
    for i in 0..px {
        if channels < 3 {
            rgb.extend_from_slice(&[at(i, 0); 3]);
        } else {
            rgb.extend_from_slice(&[at(i, 0), at(i, 1), at(i, 2)]);
        }
    }
    Some(Arc::new(Texture { width: img.width, height: img.height, rgb }))
}

/// `a · b` for glTF's column-major 4×4 matrices (`m[column][row]`).
fn mat_mul(a: &[[f32; 4]; 4], b: &[[f32; 4]; 4]) -> [[f32; 4]; 4] {
    let mut out = [[0.0f32; 4]; 4];
    for (c, col) in out.iter_mut().enumerate() {
        for (r, v) in col.iter_mut().enumerate() {
            *v = (0..4).map(|k| a[k][r] * b[c][k]).sum();
        }
    }
    out
}

fn transform_point(m: &[[f32; 4]; 4], p: [f32; 3]) -> [f32; 3] {
    let row = |r: usize| m[0][r] * p[0] + m[1][r] * p[1] + m[2][r] * p[2] + m[3][r];
    [row(0), row(1), row(2)]
}
