//! STL and PLY meshes (for `--source folder`), read by well-kept crates (`stl_io`, `ply-rs-bw`)
//! into the same [`TriMesh`] the OBJ reader makes. Neither format carries MTL-style materials,
//! so these meshes get the default material (PLY vertex colours are not read in this version).

use std::io::Cursor;

use super::error::DataError;
use super::mesh::{Face, TriMesh};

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
            return Err(bad(path, format!("STL: header claims {claimed} triangles, the file holds {}", (bytes.len() - 84) / 50)));
        }
    }
    let stl = stl_io::read_stl(&mut Cursor::new(bytes)).map_err(|e| bad(path, format!("STL: {e}")))?;
    let positions = stl.vertices.iter().map(|v| [v[0], v[1], v[2]]).collect();
    let mut faces = Vec::with_capacity(stl.faces.len());
    for t in &stl.faces {
        let [a, b, c] = t.vertices;
        let idx = |i: usize| u32::try_from(i).map_err(|_| bad(path, "STL: too many vertices".into()));
        faces.push(Face { v: [idx(a)?, idx(b)?, idx(c)?], uv: None, material: 0 });
    }
    let mesh = TriMesh { positions, faces, materials: Vec::new() };
    mesh.validate(path)?;
    Ok(mesh)
}

/// Reads ASCII or binary PLY: `vertex` elements with `x y z` of any numeric type, `face`
/// elements with a `vertex_indices` (or `vertex_index`) list of any integer type; polygons are
/// fanned into triangles.
pub fn load_ply(bytes: &[u8], path: &str) -> Result<TriMesh, DataError> {
    let parser = ply_rs_bw::parser::Parser::<ply_rs_bw::ply::DefaultElement>::new();
    let ply = parser.read_ply(&mut Cursor::new(bytes)).map_err(|e| bad(path, format!("PLY: {e}")))?;
    let vertices = ply.payload.get("vertex").ok_or_else(|| bad(path, "PLY: no `vertex` element".into()))?;
    let mut positions = Vec::with_capacity(vertices.len());
    for (i, v) in vertices.iter().enumerate() {
        let coord = |k: &str| {
            v.get(k)
                .and_then(|p| p.to_f32_lossy())
                .ok_or_else(|| bad(path, format!("PLY: vertex {i} has no numeric `{k}`")))
        };
        positions.push([coord("x")?, coord("y")?, coord("z")?]);
    }
    let polys = ply.payload.get("face").ok_or_else(|| bad(path, "PLY: no `face` element (a point cloud, not a mesh)".into()))?;
    let mut faces = Vec::with_capacity(polys.len());
    for (i, f) in polys.iter().enumerate() {
        let idx = f
            .get("vertex_indices")
            .or_else(|| f.get("vertex_index"))
            .and_then(|p| p.to_u32_list())
            .ok_or_else(|| bad(path, format!("PLY: face {i} has no non-negative integer `vertex_indices` list")))?;
        // A fan from the first corner, as OBJ readers triangulate convex polygons.
        for k in 2..idx.len() {
            faces.push(Face { v: [idx[0], idx[k - 1], idx[k]], uv: None, material: 0 });
        }
    }
    let mesh = TriMesh { positions, faces, materials: Vec::new() };
    mesh.validate(path)?;
    Ok(mesh)
}
