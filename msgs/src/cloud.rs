//! `PointCloud2` ⇄ `[[f32; 3]]`.
//!
//! Writing uses the layout PCL and `point_cloud2_iterator.hpp` (`setPointCloud2FieldsByString(1,
//! "xyz")`) produce: x, y, z FLOAT32 at offsets 0, 4, 8, `point_step` 16 (4 bytes of padding),
//! height 1, little-endian. Reading takes any layout with FLOAT32 x/y/z fields.
//!
//! Clouds of several objects ([`to_point_cloud2_with_ids`]) put a UINT32 `id` field in those
//! padding bytes (offset 12): the same 16-byte step, one more named field, which RViz (colour
//! by channel), PCL's `fromROSMsg` and `point_cloud2.read_points` read by name.

use crate::sensor_msgs::{PointCloud2, PointField};
use crate::std_msgs::Header;

/// Bytes per point in the clouds we write.
pub const POINT_STEP: u32 = 16;

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CloudError {
    #[error("PointCloud2 has no field named {0:?}")]
    MissingField(&'static str),
    #[error("PointCloud2 field {field:?} has datatype {datatype}, expected {expected}")]
    WrongDatatype { field: &'static str, datatype: u8, expected: &'static str },
    #[error(
        "PointCloud2 field {field:?} at offset {offset} does not fit in point_step {point_step}"
    )]
    FieldOutOfBounds { field: &'static str, offset: u32, point_step: u32 },
    #[error(
        "PointCloud2 size overflows: width {width} × height {height} × point_step {point_step}"
    )]
    Overflow { width: u32, height: u32, point_step: u32 },
    #[error("PointCloud2 row_step {row_step} is less than width {width} × point_step {point_step}")]
    RowStepTooSmall { row_step: u32, width: u32, point_step: u32 },
    #[error("PointCloud2 data has {actual} bytes, height × row_step needs {expected}")]
    DataLength { expected: usize, actual: usize },
    #[error("cloud of {0} points does not fit a PointCloud2 (width is u32)")]
    TooManyPoints(usize),
    #[error("{ids} ids for {points} points")]
    IdCount { points: usize, ids: usize },
}

/// The standard x/y/z FLOAT32 fields.
pub fn xyz_fields() -> Vec<PointField> {
    ["x", "y", "z"]
        .into_iter()
        .zip([0u32, 4, 8])
        .map(|(name, offset)| PointField {
            name: name.to_owned(),
            offset,
            datatype: PointField::FLOAT32,
            count: 1,
        })
        .collect()
}

/// The x/y/z fields and a UINT32 `id` at offset 12.
pub fn xyz_id_fields() -> Vec<PointField> {
    let mut f = xyz_fields();
    f.push(PointField { name: "id".into(), offset: 12, datatype: PointField::UINT32, count: 1 });
    f
}

/// Packs `points` as an unorganised (height 1) little-endian cloud with `point_step` 16.
pub fn to_point_cloud2(points: &[[f32; 3]], header: Header) -> Result<PointCloud2, CloudError> {
    pack(points, None, header)
}

/// As [`to_point_cloud2`], with `ids[i]` in the `id` field of point `i` (`ids` as long as
/// `points`; a shorter list is an error, as a cloud with unlabelled points would mislead).
pub fn to_point_cloud2_with_ids(
    points: &[[f32; 3]],
    ids: &[u32],
    header: Header,
) -> Result<PointCloud2, CloudError> {
    if ids.len() != points.len() {
        return Err(CloudError::IdCount { points: points.len(), ids: ids.len() });
    }
    pack(points, Some(ids), header)
}

fn pack(
    points: &[[f32; 3]],
    ids: Option<&[u32]>,
    header: Header,
) -> Result<PointCloud2, CloudError> {
    let width = u32::try_from(points.len()).map_err(|_| CloudError::TooManyPoints(points.len()))?;
    let row_step = width.checked_mul(POINT_STEP).ok_or(CloudError::TooManyPoints(points.len()))?;
    let mut data = vec![0u8; points.len() * POINT_STEP as usize];
    let mut is_dense = true;
    for (i, (chunk, p)) in data.chunks_exact_mut(POINT_STEP as usize).zip(points).enumerate() {
        chunk[0..4].copy_from_slice(&p[0].to_le_bytes());
        chunk[4..8].copy_from_slice(&p[1].to_le_bytes());
        chunk[8..12].copy_from_slice(&p[2].to_le_bytes());
        if let Some(id) = ids.and_then(|ids| ids.get(i)) {
            chunk[12..16].copy_from_slice(&id.to_le_bytes());
        }
        is_dense &= !(p[0].is_nan() || p[1].is_nan() || p[2].is_nan());
    }
    Ok(PointCloud2 {
        header,
        height: 1,
        width,
        fields: if ids.is_some() { xyz_id_fields() } else { xyz_fields() },
        is_bigendian: false,
        point_step: POINT_STEP,
        row_step,
        data,
        is_dense,
    })
}

fn xyz_offset(cloud: &PointCloud2, name: &'static str) -> Result<usize, CloudError> {
    let field =
        cloud.fields.iter().find(|f| f.name == name).ok_or(CloudError::MissingField(name))?;
    if field.datatype != PointField::FLOAT32 {
        return Err(CloudError::WrongDatatype {
            field: name,
            datatype: field.datatype,
            expected: "FLOAT32 (7)",
        });
    }
    if field.offset.checked_add(4).is_none_or(|end| end > cloud.point_step) {
        return Err(CloudError::FieldOutOfBounds {
            field: name,
            offset: field.offset,
            point_step: cloud.point_step,
        });
    }
    Ok(field.offset as usize)
}

/// Checks that the sizes of `cloud` are consistent; returns the used bytes of each row.
fn row_bytes(cloud: &PointCloud2) -> Result<usize, CloudError> {
    let overflow = CloudError::Overflow {
        width: cloud.width,
        height: cloud.height,
        point_step: cloud.point_step,
    };
    let row_bytes =
        (cloud.width as usize).checked_mul(cloud.point_step as usize).ok_or(overflow.clone())?;
    row_bytes.checked_mul(cloud.height as usize).ok_or(overflow.clone())?;
    if (cloud.row_step as usize) < row_bytes {
        return Err(CloudError::RowStepTooSmall {
            row_step: cloud.row_step,
            width: cloud.width,
            point_step: cloud.point_step,
        });
    }
    let expected = (cloud.row_step as usize).checked_mul(cloud.height as usize).ok_or(overflow)?;
    if cloud.data.len() != expected {
        return Err(CloudError::DataLength { expected, actual: cloud.data.len() });
    }
    Ok(row_bytes)
}

/// Each point's bytes, row by row (empty for a cloud without points).
fn point_bytes(cloud: &PointCloud2, row_bytes: usize) -> impl Iterator<Item = &[u8]> {
    let (step, row_step) = (cloud.point_step as usize, cloud.row_step as usize);
    let rows =
        if step == 0 || row_step == 0 { None } else { Some(cloud.data.chunks_exact(row_step)) };
    rows.into_iter().flatten().flat_map(move |row| row[..row_bytes].chunks_exact(step))
}

fn word(cloud: &PointCloud2, b: &[u8], at: usize) -> [u8; 4] {
    let mut raw = [0u8; 4];
    raw.copy_from_slice(&b[at..at + 4]);
    if cloud.is_bigendian {
        raw.reverse();
    }
    raw
}

/// Reads the x/y/z of every point, row by row, whatever the layout (other offsets, extra
/// fields, big-endian, organised clouds), after checking that the sizes are consistent.
pub fn points_from_point_cloud2(cloud: &PointCloud2) -> Result<Vec<[f32; 3]>, CloudError> {
    let offsets = [xyz_offset(cloud, "x")?, xyz_offset(cloud, "y")?, xyz_offset(cloud, "z")?];
    let row_bytes = row_bytes(cloud)?;
    if cloud.width == 0 || cloud.height == 0 {
        return Ok(Vec::new());
    }
    let read = |b: &[u8], at: usize| f32::from_le_bytes(word(cloud, b, at));
    Ok(point_bytes(cloud, row_bytes)
        .map(|p| [read(p, offsets[0]), read(p, offsets[1]), read(p, offsets[2])])
        .collect())
}

/// Reads the UINT32 `id` field of every point (clouds of several objects), as
/// [`points_from_point_cloud2`] reads x/y/z.
pub fn ids_from_point_cloud2(cloud: &PointCloud2) -> Result<Vec<u32>, CloudError> {
    let field =
        cloud.fields.iter().find(|f| f.name == "id").ok_or(CloudError::MissingField("id"))?;
    if field.datatype != PointField::UINT32 {
        return Err(CloudError::WrongDatatype {
            field: "id",
            datatype: field.datatype,
            expected: "UINT32 (6)",
        });
    }
    if field.offset.checked_add(4).is_none_or(|end| end > cloud.point_step) {
        return Err(CloudError::FieldOutOfBounds {
            field: "id",
            offset: field.offset,
            point_step: cloud.point_step,
        });
    }
    let row_bytes = row_bytes(cloud)?;
    if cloud.width == 0 || cloud.height == 0 {
        return Ok(Vec::new());
    }
    let at = field.offset as usize;
    Ok(point_bytes(cloud, row_bytes).map(|p| u32::from_le_bytes(word(cloud, p, at))).collect())
}
