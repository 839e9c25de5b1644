//! Area-weighted surface sampling and FPS ordering, and the `points.safetensors` file.

use std::collections::HashMap;
use std::path::Path;

use safetensors::{Dtype, SafeTensors};

use crate::Point;
use crate::ops::farthest_point_sample;

use super::error::DataError;
use super::mesh::TriMesh;
use super::rng::Rng;

/// `n` points uniform over the surface by area (triangle chosen by area, then a uniform point in
/// it by the square-root barycentric rule), from `seed`.
pub fn sample_surface(mesh: &TriMesh, n: usize, seed: u64) -> Result<Vec<Point>, DataError> {
    let mut cdf = Vec::with_capacity(mesh.faces.len());
    let mut total = 0.0f64;
    for f in &mesh.faces {
        total += mesh.face_area(f);
        cdf.push(total);
    }
    if !(total.is_finite() && total > 0.0) {
        return Err(DataError::BadMesh {
            what: "surface sampling".into(),
            reason: "zero surface area".into(),
        });
    }
    let mut rng = Rng::new(seed);
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let t = rng.f64() * total;
        let i = cdf.partition_point(|&c| c <= t).min(cdf.len() - 1);
        let f = &mesh.faces[i];
        let a = mesh.positions[f.v[0] as usize];
        let b = mesh.positions[f.v[1] as usize];
        let c = mesh.positions[f.v[2] as usize];
        let r1 = rng.f64().sqrt();
        let r2 = rng.f64();
        let (wa, wb, wc) = (1.0 - r1, r1 * (1.0 - r2), r1 * r2);
        let mut p = [0.0f32; 3];
        for k in 0..3 {
            p[k] = (wa * a[k] as f64 + wb * b[k] as f64 + wc * c[k] as f64) as f32;
        }
        out.push(p);
    }
    Ok(out)
}

/// The first `m` points of `samples` in exact farthest-point order (starting at `samples[0]`), so
/// that every prefix (1024, 4096, …) is itself an FPS subsample.
pub fn fps_order(samples: &[Point], m: usize) -> Result<Vec<Point>, DataError> {
    if m > samples.len() {
        return Err(DataError::InvalidOption {
            name: "points",
            reason: format!("{m} points requested from only {} surface samples", samples.len()),
        });
    }
    let idx = farthest_point_sample(samples, m)?;
    Ok(idx.iter().map(|&i| samples[i as usize]).collect())
}

/// Writes `points` as safetensors `points` `[N, 3]` f32 (metadata: `order = fps`), via a temp file.
pub fn write_points(
    path: &Path,
    points: &[Point],
    metadata: HashMap<String, String>,
) -> Result<(), DataError> {
    let mut bytes = Vec::with_capacity(points.len() * 12);
    for p in points {
        for c in p {
            bytes.extend_from_slice(&c.to_le_bytes());
        }
    }
    let st_err = |e: safetensors::SafeTensorError| DataError::Safetensors {
        path: path.into(),
        reason: e.to_string(),
    };
    let view = safetensors::tensor::TensorView::new(Dtype::F32, vec![points.len(), 3], &bytes)
        .map_err(st_err)?;
    let mut meta = metadata;
    meta.insert("order".into(), "fps".into());
    let data = safetensors::serialize([("points", view)], Some(meta)).map_err(st_err)?;
    std::fs::write(path, data).map_err(|e| DataError::io(path, e))
}

/// Reads the first `n` points (all with `None`) of a `points.safetensors`.
pub fn read_points(path: &Path, n: Option<usize>) -> Result<Vec<Point>, DataError> {
    let bytes = std::fs::read(path).map_err(|e| DataError::io(path, e))?;
    let bad = |reason: String| DataError::Safetensors { path: path.into(), reason };
    let st = SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
    let t = st.tensor("points").map_err(|e| bad(e.to_string()))?;
    if t.dtype() != Dtype::F32 || t.shape().len() != 2 || t.shape()[1] != 3 {
        return Err(bad(format!("`points` is {:?} {:?}, not F32 [N, 3]", t.dtype(), t.shape())));
    }
    let total = t.shape()[0];
    let n = n.unwrap_or(total);
    if n > total {
        return Err(bad(format!("{n} points asked for, the file holds {total}")));
    }
    let data = t.data();
    let f = |i: usize| {
        f32::from_le_bytes([data[4 * i], data[4 * i + 1], data[4 * i + 2], data[4 * i + 3]])
    };
    Ok((0..n).map(|i| [f(3 * i), f(3 * i + 1), f(3 * i + 2)]).collect())
}
