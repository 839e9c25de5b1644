//! NumPy `.npy` point clouds: the `pointcloud_{1024,4096,16k}.npy` files the DensePCR and
//! 3D-LMNet authors publish for ShapeNet (docs/model.md §7), read by `npyz`. Accepted: shape `(N, 3)`,
//! float32 or float64 of either byte order, C or Fortran order — what `np.save` writes for a
//! float cloud.

use std::path::Path;

use npyz::{DType, NpyFile, Order, TypeChar};

use crate::Point;

use super::error::DataError;

/// The largest cloud read (points), so a damaged header cannot ask for gigabytes.
pub const MAX_NPY_POINTS: usize = 1 << 24;

/// Reads an `(N, 3)` float cloud.
pub fn read_npy_points(path: &Path) -> Result<Vec<Point>, DataError> {
    let bad = |reason: String| DataError::Npy { path: path.into(), reason };
    let bytes = std::fs::read(path).map_err(|e| DataError::io(path, e))?;
    let npy = NpyFile::new(&bytes[..]).map_err(|e| bad(e.to_string()))?;
    let shape = npy.shape().to_vec();
    let n = match shape[..] {
        [n, 3] => usize::try_from(n).map_err(|_| bad(format!("shape {shape:?} is too large")))?,
        _ => return Err(bad(format!("shape {shape:?}, expected (N, 3)"))),
    };
    if n == 0 || n > MAX_NPY_POINTS {
        return Err(bad(format!("{n} points (1 to {MAX_NPY_POINTS} are read)")));
    }
    let fortran = npy.order() == Order::Fortran;
    let dtype = npy.dtype();
    // The data the header claims must be in the file before anything is allocated for it.
    let data_len = bytes.len().saturating_sub(data_offset(&bytes)) as u64;
    if let DType::Plain(t) = &dtype
        && (n as u64).saturating_mul(3).saturating_mul(t.size_field()) > data_len
    {
        return Err(bad(format!(
            "the header claims {n} points of {} bytes, the file holds {data_len} bytes of data",
            t.size_field() * 3
        )));
    }
    let values: Vec<f64> = match dtype {
        DType::Plain(t) if t.type_char() == TypeChar::Float && t.size_field() == 4 => npy
            .into_vec::<f32>()
            .map_err(|e| bad(e.to_string()))?
            .into_iter()
            .map(f64::from)
            .collect(),
        DType::Plain(t) if t.type_char() == TypeChar::Float && t.size_field() == 8 => {
            npy.into_vec::<f64>().map_err(|e| bad(e.to_string()))?
        }
        d => return Err(bad(format!("dtype {}, expected float32 or float64", d.descr()))),
    };
    if values.len() != n * 3 {
        return Err(bad(format!("{} values for shape {shape:?}", values.len())));
    }
    let at = |i: usize, k: usize| if fortran { values[k * n + i] } else { values[i * 3 + k] };
    let points: Vec<Point> = (0..n).map(|i| [0, 1, 2].map(|k| at(i, k) as f32)).collect();
    if let Some(i) = points.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
        return Err(bad(format!("point {i} is not finite: {:?}", points[i])));
    }
    Ok(points)
}

/// Where an npy file's data start: the 6-byte magic, 2 version bytes, the header length
/// (2 bytes little-endian in version 1, 4 in versions 2 and 3) and the header. `NpyFile` reads
/// past it without saying where it ended. Only called after `NpyFile::new` accepted the file.
fn data_offset(bytes: &[u8]) -> usize {
    let byte = |i: usize| bytes.get(i).copied().unwrap_or(0) as usize;
    match byte(6) {
        1 => 10 + (byte(8) | byte(9) << 8),
        _ => 12 + (byte(8) | byte(9) << 8 | byte(10) << 16 | byte(11) << 24),
    }
}
