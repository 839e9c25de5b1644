//! CDR and image-path benchmarks (results in BENCHMARKS.md).
#![allow(clippy::expect_used, clippy::unwrap_used)] // benchmark and test code: a panic is a failed run

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use densepcr_msgs::builtin_interfaces::Time;
use densepcr_msgs::preprocess::{Crop, to_network_input};
use densepcr_msgs::sensor_msgs::{CompressedImage, Image, PointCloud2};
use densepcr_msgs::std_msgs::Header;
use densepcr_msgs::{cdr, cloud, pixels};

fn points() -> Vec<[f32; 3]> {
    (0..16384)
        .map(|i| [(i % 128) as f32 / 128.0, (i / 128) as f32 / 128.0, i as f32 / 16384.0])
        .collect()
}

fn bgr8() -> Image {
    Image {
        header: Header { stamp: Time { sec: 1, nanosec: 2 }, frame_id: "camera".into() },
        height: 480,
        width: 640,
        encoding: "bgr8".into(),
        is_bigendian: 0,
        step: 640 * 3,
        data: (0..640 * 480 * 3).map(|i: u32| (i.wrapping_mul(2654435761) >> 24) as u8).collect(),
    }
}

fn bench(c: &mut Criterion) {
    let pts = points();
    let header = Header { stamp: Time { sec: 1, nanosec: 2 }, frame_id: "object".into() };
    let msg = cloud::to_point_cloud2(&pts, header.clone()).expect("fits");
    let bytes = cdr::encode(&msg).expect("encode");
    let mut buf = Vec::new();

    c.bench_function("cloud16384/points_to_pointcloud2", |b| {
        b.iter(|| cloud::to_point_cloud2(black_box(&pts), header.clone()))
    });
    c.bench_function("cloud16384/cdr_encode", |b| {
        b.iter(|| cdr::encode_into(black_box(&msg), &mut buf))
    });
    c.bench_function("cloud16384/cdr_decode", |b| {
        b.iter(|| cdr::decode::<PointCloud2>(black_box(&bytes)))
    });
    c.bench_function("cloud16384/pointcloud2_to_points", |b| {
        b.iter(|| cloud::points_from_point_cloud2(black_box(&msg)))
    });

    let img = bgr8();
    let img_bytes = cdr::encode(&img).expect("encode");
    c.bench_function("bgr8_640x480/cdr_encode", |b| {
        b.iter(|| cdr::encode_into(black_box(&img), &mut buf))
    });
    c.bench_function("bgr8_640x480/cdr_decode", |b| {
        b.iter(|| cdr::decode::<Image>(black_box(&img_bytes)))
    });
    c.bench_function("bgr8_640x480/to_rgb_and_preprocess", |b| {
        b.iter(|| {
            let rgb =
                pixels::image_to_rgb(black_box(&img), pixels::DEFAULT_MAX_PIXELS).expect("valid");
            to_network_input(&rgb, Crop::CentreSquare, 128)
        })
    });

    let rgb = pixels::image_to_rgb(&img, pixels::DEFAULT_MAX_PIXELS).expect("valid");
    // A smooth picture, as a camera gives, so the JPEG is of realistic size.
    let smooth = image::RgbImage::from_fn(640, 480, |x, y| {
        image::Rgb([(x / 3) as u8, (y / 2) as u8, ((x + y) / 5) as u8])
    });
    let mut jpeg = std::io::Cursor::new(Vec::new());
    image::DynamicImage::ImageRgb8(smooth)
        .write_to(&mut jpeg, image::ImageFormat::Jpeg)
        .expect("jpeg");
    let compressed = CompressedImage {
        header,
        format: "rgb8; jpeg compressed bgr8".into(),
        data: jpeg.into_inner(),
    };
    c.bench_function("jpeg_640x480/decode_and_preprocess", |b| {
        b.iter(|| {
            let rgb = pixels::compressed_to_rgb(black_box(&compressed), pixels::DEFAULT_MAX_PIXELS)
                .expect("valid");
            to_network_input(&rgb, Crop::CentreSquare, 128)
        })
    });
    c.bench_function("rgb_640x480/preprocess_only", |b| {
        b.iter(|| to_network_input(black_box(&rgb), Crop::CentreSquare, 128))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
