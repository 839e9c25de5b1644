//! PointCloud2 ⇄ points: the standard layout out, any consistent layout in, typed errors for
//! everything inconsistent.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use common::*;
use densepcr_msgs::cloud::{
    CloudError, ids_from_point_cloud2, points_from_point_cloud2, to_point_cloud2,
    to_point_cloud2_with_ids,
};
use densepcr_msgs::sensor_msgs::{PointCloud2, PointField};

#[test]
fn standard_layout() {
    let cloud = to_point_cloud2(&small_points(), header(1, 2, "object")).expect("fits");
    assert_eq!((cloud.height, cloud.width, cloud.point_step, cloud.row_step), (1, 3, 16, 48));
    assert_eq!(cloud.fields, vec![field("x", 0), field("y", 4), field("z", 8)]);
    assert!(!cloud.is_bigendian);
    assert!(cloud.is_dense);
    assert_eq!(cloud.data.len(), 48);
    assert_eq!(points_from_point_cloud2(&cloud).expect("readable"), small_points());
}

#[test]
fn nan_clears_is_dense() {
    let cloud = to_point_cloud2(&[[0.0, f32::NAN, 1.0]], header(0, 0, "")).expect("fits");
    assert!(!cloud.is_dense);
}

#[test]
fn empty_cloud() {
    let cloud = to_point_cloud2(&[], header(0, 0, "")).expect("fits");
    assert_eq!((cloud.width, cloud.row_step, cloud.data.len()), (0, 0, 0));
    assert!(points_from_point_cloud2(&cloud).expect("readable").is_empty());
}

/// A big-endian organised 2×2 cloud with z first, an extra intensity field and row padding.
#[test]
fn reads_other_layouts() {
    let pts = [[1.0f32, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0], [-1.0, -2.0, -3.0]];
    let fields = vec![
        field("z", 0),
        PointField { name: "intensity".into(), offset: 4, datatype: PointField::UINT16, count: 1 },
        field("x", 8),
        field("y", 12),
    ];
    let (point_step, row_step) = (20u32, 48u32);
    let mut data = vec![0u8; (row_step * 2) as usize];
    for (i, p) in pts.iter().enumerate() {
        let base = (i / 2) * row_step as usize + (i % 2) * point_step as usize;
        data[base..base + 4].copy_from_slice(&p[2].to_be_bytes());
        data[base + 8..base + 12].copy_from_slice(&p[0].to_be_bytes());
        data[base + 12..base + 16].copy_from_slice(&p[1].to_be_bytes());
        data[base + 4] = 0xAB;
    }
    let cloud = PointCloud2 {
        header: header(0, 0, "o"),
        height: 2,
        width: 2,
        fields,
        is_bigendian: true,
        point_step,
        row_step,
        data,
        is_dense: true,
    };
    assert_eq!(points_from_point_cloud2(&cloud).expect("readable"), pts.to_vec());
}

#[test]
fn missing_field() {
    let mut cloud = pointcloud2_small();
    cloud.fields.retain(|f| f.name != "y");
    assert_eq!(points_from_point_cloud2(&cloud), Err(CloudError::MissingField("y")));
}

#[test]
fn wrong_datatype() {
    let mut cloud = pointcloud2_small();
    cloud.fields[2].datatype = PointField::FLOAT64;
    assert_eq!(
        points_from_point_cloud2(&cloud),
        Err(CloudError::WrongDatatype { field: "z", datatype: 8, expected: "FLOAT32 (7)" })
    );
}

#[test]
fn field_out_of_bounds() {
    let mut cloud = pointcloud2_small();
    cloud.fields[0].offset = 13;
    assert!(matches!(
        points_from_point_cloud2(&cloud),
        Err(CloudError::FieldOutOfBounds { field: "x", .. })
    ));
    cloud.fields[0].offset = u32::MAX;
    assert!(matches!(points_from_point_cloud2(&cloud), Err(CloudError::FieldOutOfBounds { .. })));
}

#[test]
fn row_step_and_data_length_mismatch() {
    let mut cloud = pointcloud2_small();
    cloud.row_step = 47;
    assert!(matches!(points_from_point_cloud2(&cloud), Err(CloudError::RowStepTooSmall { .. })));
    let mut cloud = pointcloud2_small();
    cloud.data.pop();
    assert_eq!(
        points_from_point_cloud2(&cloud),
        Err(CloudError::DataLength { expected: 48, actual: 47 })
    );
    let mut cloud = pointcloud2_small();
    cloud.data.extend_from_slice(&[0; 16]);
    assert_eq!(
        points_from_point_cloud2(&cloud),
        Err(CloudError::DataLength { expected: 48, actual: 64 })
    );
}

#[test]
fn size_overflow() {
    let mut cloud = pointcloud2_small();
    cloud.width = u32::MAX;
    cloud.height = u32::MAX;
    cloud.point_step = u32::MAX;
    cloud.fields = vec![field("x", 0), field("y", 4), field("z", 8)];
    assert!(matches!(points_from_point_cloud2(&cloud), Err(CloudError::Overflow { .. })));
}

#[test]
fn ids_go_in_the_padding_and_read_back() {
    let pts = small_points();
    let cloud =
        to_point_cloud2_with_ids(&pts, &[0, 7, u32::MAX], header(1, 2, "cam")).expect("fits");
    let id = PointField { name: "id".into(), offset: 12, datatype: PointField::UINT32, count: 1 };
    assert_eq!(cloud.fields, vec![field("x", 0), field("y", 4), field("z", 8), id]);
    assert_eq!((cloud.point_step, cloud.row_step, cloud.data.len()), (16, 48, 48));
    assert_eq!(&cloud.data[16 + 12..32], &7u32.to_le_bytes());
    assert_eq!(points_from_point_cloud2(&cloud).expect("xyz"), pts);
    assert_eq!(ids_from_point_cloud2(&cloud).expect("ids"), [0, 7, u32::MAX]);
    // The plain cloud is byte for byte the same but for the id bytes and the field list.
    let plain = to_point_cloud2(&pts, header(1, 2, "cam")).expect("fits");
    assert_eq!(ids_from_point_cloud2(&plain), Err(CloudError::MissingField("id")));
    assert_eq!(
        to_point_cloud2_with_ids(&pts, &[1], header(0, 0, "")),
        Err(CloudError::IdCount { points: 3, ids: 1 })
    );
    let empty = to_point_cloud2_with_ids(&[], &[], header(0, 0, "")).expect("fits");
    assert_eq!((empty.width, empty.fields.len()), (0, 4));
    assert!(ids_from_point_cloud2(&empty).expect("empty").is_empty());
}
