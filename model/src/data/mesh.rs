//! Triangle meshes with materials (MTL diffuse colour, opacity, diffuse texture), and the
//! canonical-frame normalisation every source goes through.

use std::sync::Arc;

use crate::Point;

use super::error::DataError;

/// An RGB8 texture image (row 0 at the top, as decoded).
#[derive(Debug, Clone)]
pub struct Texture {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Row-major RGB bytes, `width * height * 3`.
    pub rgb: Vec<u8>,
}

impl Texture {
    /// Bilinear lookup at OBJ texture coordinates (`v = 0` is the image's bottom row), wrapping
    /// (repeat) outside `[0, 1)`. Returns linear RGB in `[0, 1]`.
    pub fn sample(&self, u: f32, v: f32) -> [f32; 3] {
        let (w, h) = (self.width as usize, self.height as usize);
        if w == 0 || h == 0 || self.rgb.len() < w * h * 3 {
            return [1.0, 1.0, 1.0];
        }
        let x = (u - u.floor()) * w as f32 - 0.5;
        let y = (1.0 - (v - v.floor())) * h as f32 - 0.5;
        let x0 = x.floor();
        let y0 = y.floor();
        let fx = x - x0;
        let fy = y - y0;
        let wrap = |i: f32, n: usize| -> usize { (i as i64).rem_euclid(n as i64) as usize };
        let (xa, xb) = (wrap(x0, w), wrap(x0 + 1.0, w));
        let (ya, yb) = (wrap(y0, h), wrap(y0 + 1.0, h));
        let px = |xx: usize, yy: usize, c: usize| self.rgb[(yy * w + xx) * 3 + c] as f32;
        let mut out = [0.0f32; 3];
        for (c, o) in out.iter_mut().enumerate() {
            let top = px(xa, ya, c) * (1.0 - fx) + px(xb, ya, c) * fx;
            let bot = px(xa, yb, c) * (1.0 - fx) + px(xb, yb, c) * fx;
            *o = (top * (1.0 - fy) + bot * fy) / 255.0;
        }
        out
    }
}

/// A surface material: MTL `Kd`, `d`, and `map_Kd`.
#[derive(Debug, Clone)]
pub struct Material {
    /// The MTL material name.
    pub name: String,
    /// Diffuse colour `Kd`, linear `[0, 1]`.
    pub diffuse: [f32; 3],
    /// Opacity `d` (1 opaque).
    pub alpha: f32,
    /// The diffuse texture; where present its colour replaces `Kd`.
    pub texture: Option<Arc<Texture>>,
}

impl Default for Material {
    fn default() -> Self {
        Material { name: "default".into(), diffuse: [0.8, 0.8, 0.8], alpha: 1.0, texture: None }
    }
}

impl Material {
    /// An untextured opaque material of a colour.
    pub fn colour(name: &str, diffuse: [f32; 3]) -> Self {
        Material { name: name.into(), diffuse, alpha: 1.0, texture: None }
    }
}

/// One triangle: vertex indices, optional texture coordinates per corner, material index.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Face {
    /// Indices into [`TriMesh::positions`].
    pub v: [u32; 3],
    /// OBJ `vt` per corner, when the face has them.
    pub uv: Option<[[f32; 2]; 3]>,
    /// Index into [`TriMesh::materials`].
    pub material: u32,
}

/// A triangle soup with shared vertices and materials.
#[derive(Debug, Clone, Default)]
pub struct TriMesh {
    /// Vertex positions.
    pub positions: Vec<Point>,
    /// Triangles.
    pub faces: Vec<Face>,
    /// Materials (a face's `material` indexes here; an empty list means all default).
    pub materials: Vec<Material>,
}

/// How [`TriMesh::normalize`] moved the mesh: `p_new = (p_old - center) * scale`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Normalization {
    /// The old bounding-box centre.
    pub center: [f32; 3],
    /// The factor applied (1 / old longest side).
    pub scale: f32,
    /// The old bounding-box size.
    pub extent: [f32; 3],
}

impl Normalization {
    /// The normalisation that takes the box `lo..hi` to its centre at the origin and longest
    /// side 1.
    pub fn of_bbox(lo: [f32; 3], hi: [f32; 3], what: &str) -> Result<Self, DataError> {
        let extent = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
        let longest = extent[0].max(extent[1]).max(extent[2]);
        if !(longest.is_finite() && longest > 0.0) {
            return Err(DataError::BadMesh {
                what: what.to_owned(),
                reason: "zero-size bounding box".into(),
            });
        }
        let center = [(lo[0] + hi[0]) * 0.5, (lo[1] + hi[1]) * 0.5, (lo[2] + hi[2]) * 0.5];
        Ok(Normalization { center, scale: 1.0 / longest, extent })
    }

    /// Applies `p ← (p - center) * scale`.
    pub fn apply(&self, points: &mut [Point]) {
        for p in points {
            for (c, centre) in p.iter_mut().zip(self.center) {
                *c = (*c - centre) * self.scale;
            }
        }
    }

    /// Normalises a point cloud by its own bounding box (as [`TriMesh::normalize`] a mesh).
    pub fn normalize_points(points: &mut [Point], what: &str) -> Result<Self, DataError> {
        let mut it = points.iter();
        let first = *it.next().ok_or_else(|| DataError::BadMesh {
            what: what.to_owned(),
            reason: "no points".into(),
        })?;
        let (lo, hi) = it.fold((first, first), |(mut lo, mut hi), p| {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
            (lo, hi)
        });
        let n = Self::of_bbox(lo, hi, what)?;
        n.apply(points);
        Ok(n)
    }
}

impl TriMesh {
    /// The material of a face (the default material when out of range).
    pub fn material_of(&self, face: &Face) -> Material {
        self.materials.get(face.material as usize).cloned().unwrap_or_default()
    }

    /// Checks indices and finiteness; fails on a mesh without a single face.
    pub fn validate(&self, what: &str) -> Result<(), DataError> {
        let bad = |reason: String| DataError::BadMesh { what: what.to_owned(), reason };
        if self.faces.is_empty() {
            return Err(bad("no triangles".into()));
        }
        let n = self.positions.len();
        for (i, f) in self.faces.iter().enumerate() {
            if f.v.iter().any(|&v| v as usize >= n) {
                return Err(bad(format!("face {i} refers to a missing vertex")));
            }
        }
        if let Some(i) = self.positions.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(bad(format!("vertex {i} is not finite")));
        }
        Ok(())
    }

    /// Bounding box `(min, max)` of the vertices that faces use; `None` without faces.
    pub fn bbox(&self) -> Option<([f32; 3], [f32; 3])> {
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        let mut any = false;
        for f in &self.faces {
            for &vi in &f.v {
                if let Some(p) = self.positions.get(vi as usize) {
                    any = true;
                    for k in 0..3 {
                        lo[k] = lo[k].min(p[k]);
                        hi[k] = hi[k].max(p[k]);
                    }
                }
            }
        }
        any.then_some((lo, hi))
    }

    /// Applies `p ← M p` (M row-major, column vectors), as Sweet Home 3D applies `modelRotation`.
    pub fn transform_linear(&mut self, m: &[[f32; 3]; 3]) {
        for p in &mut self.positions {
            let q = *p;
            for (r, row) in m.iter().enumerate() {
                p[r] = row[0] * q[0] + row[1] * q[1] + row[2] * q[2];
            }
        }
    }

    /// Scales each axis by its own factor.
    pub fn scale_axes(&mut self, s: [f32; 3]) {
        for p in &mut self.positions {
            for k in 0..3 {
                p[k] *= s[k];
            }
        }
    }

    /// Moves the bounding-box centre to the origin and scales the longest side to 1.
    pub fn normalize(&mut self, what: &str) -> Result<Normalization, DataError> {
        let (lo, hi) = self.bbox().ok_or_else(|| DataError::BadMesh {
            what: what.to_owned(),
            reason: "no triangles".into(),
        })?;
        let n = Normalization::of_bbox(lo, hi, what)?;
        n.apply(&mut self.positions);
        Ok(n)
    }

    /// Area of one face.
    pub fn face_area(&self, f: &Face) -> f64 {
        let a = self.positions[f.v[0] as usize];
        let b = self.positions[f.v[1] as usize];
        let c = self.positions[f.v[2] as usize];
        let u = [(b[0] - a[0]) as f64, (b[1] - a[1]) as f64, (b[2] - a[2]) as f64];
        let v = [(c[0] - a[0]) as f64, (c[1] - a[1]) as f64, (c[2] - a[2]) as f64];
        let x = u[1] * v[2] - u[2] * v[1];
        let y = u[2] * v[0] - u[0] * v[2];
        let z = u[0] * v[1] - u[1] * v[0];
        0.5 * (x * x + y * y + z * z).sqrt()
    }

    /// Total surface area.
    pub fn area(&self) -> f64 {
        self.faces.iter().map(|f| self.face_area(f)).sum()
    }

    /// Appends another mesh (its vertices, faces and materials re-indexed).
    pub fn append(&mut self, other: &TriMesh) {
        let v0 = self.positions.len() as u32;
        let m0 = self.materials.len() as u32;
        self.positions.extend_from_slice(&other.positions);
        let had_materials = !other.materials.is_empty();
        if had_materials {
            self.materials.extend(other.materials.iter().cloned());
        } else {
            self.materials.push(Material::default());
        }
        for f in &other.faces {
            let material = if had_materials { m0 + f.material } else { m0 };
            self.faces.push(Face {
                v: [f.v[0] + v0, f.v[1] + v0, f.v[2] + v0],
                uv: f.uv,
                material,
            });
        }
    }

    /// Vertices that faces use (the bbox and camera fitting work on these).
    pub fn used_vertices(&self) -> Vec<Point> {
        let mut used = vec![false; self.positions.len()];
        for f in &self.faces {
            for &v in &f.v {
                if let Some(u) = used.get_mut(v as usize) {
                    *u = true;
                }
            }
        }
        self.positions.iter().zip(&used).filter(|(_, u)| **u).map(|(p, _)| *p).collect()
    }
}
