//! Image and CompressedImage → RGB8, and every way an input can be rejected.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use common::header;
use densepcr_msgs::pixels::{DEFAULT_MAX_PIXELS, PixelError, compressed_to_rgb, image_to_rgb};
use densepcr_msgs::sensor_msgs::{CompressedImage, Image};
use image::{ImageFormat, RgbImage};

/// A 3×2 test picture with distinct channels per pixel.
fn reference() -> RgbImage {
    RgbImage::from_fn(3, 2, |x, y| {
        image::Rgb([(10 + x * 40) as u8, (100 + y * 50) as u8, (7 * x + 3 * y) as u8])
    })
}

/// Lays `reference()` out in `encoding` with `pad` extra bytes per row.
fn raw(encoding: &str, pad: usize, big_endian: bool) -> Image {
    let img = reference();
    let mut data = Vec::new();
    let mut step = 0;
    for y in 0..img.height() {
        let start = data.len();
        for x in 0..img.width() {
            let [r, g, b] = img.get_pixel(x, y).0;
            match encoding {
                "rgb8" => data.extend_from_slice(&[r, g, b]),
                "bgr8" => data.extend_from_slice(&[b, g, r]),
                "rgba8" => data.extend_from_slice(&[r, g, b, 9]),
                "bgra8" => data.extend_from_slice(&[b, g, r, 9]),
                "mono8" => data.push(r),
                "mono16" => {
                    let v = u16::from(r) << 8 | 0x5A;
                    data.extend_from_slice(&if big_endian {
                        v.to_be_bytes()
                    } else {
                        v.to_le_bytes()
                    });
                }
                other => panic!("no such test encoding {other}"),
            }
        }
        data.extend(std::iter::repeat_n(0xEE, pad));
        step = data.len() - start;
    }
    Image {
        header: header(1, 2, "cam"),
        height: img.height(),
        width: img.width(),
        encoding: encoding.into(),
        is_bigendian: u8::from(big_endian),
        step: step as u32,
        data,
    }
}

#[test]
fn colour_encodings_with_row_padding() {
    for enc in ["rgb8", "bgr8", "rgba8", "bgra8"] {
        for pad in [0, 3] {
            let out = image_to_rgb(&raw(enc, pad, false), DEFAULT_MAX_PIXELS).expect(enc);
            assert_eq!(out, reference(), "{enc} pad {pad}");
        }
    }
}

#[test]
fn mono_encodings_both_byte_orders() {
    let expect = RgbImage::from_fn(3, 2, |x, y| {
        let r = reference().get_pixel(x, y).0[0];
        image::Rgb([r, r, r])
    });
    assert_eq!(image_to_rgb(&raw("mono8", 1, false), DEFAULT_MAX_PIXELS).expect("mono8"), expect);
    for be in [false, true] {
        assert_eq!(
            image_to_rgb(&raw("mono16", 2, be), DEFAULT_MAX_PIXELS).expect("mono16"),
            expect,
            "be {be}"
        );
    }
}

#[test]
fn unknown_encoding() {
    let mut img = raw("rgb8", 0, false);
    img.encoding = "yuv422".into();
    assert_eq!(
        image_to_rgb(&img, DEFAULT_MAX_PIXELS),
        Err(PixelError::UnknownEncoding("yuv422".into()))
    );
}

#[test]
fn zero_size() {
    let mut img = raw("rgb8", 0, false);
    img.width = 0;
    assert_eq!(
        image_to_rgb(&img, DEFAULT_MAX_PIXELS),
        Err(PixelError::ZeroSize { width: 0, height: 2 })
    );
}

#[test]
fn huge_size_rejected_before_allocating() {
    // 100k × 100k with 6 bytes of data: must fail on the limit, not try to allocate 30 GB.
    let img = Image {
        width: 100_000,
        height: 100_000,
        encoding: "rgb8".into(),
        step: 300_000,
        ..raw("rgb8", 0, false)
    };
    assert_eq!(
        image_to_rgb(&img, DEFAULT_MAX_PIXELS),
        Err(PixelError::TooManyPixels {
            width: 100_000,
            height: 100_000,
            limit: DEFAULT_MAX_PIXELS
        })
    );
    assert!(matches!(
        image_to_rgb(&raw("rgb8", 0, false), 5),
        Err(PixelError::TooManyPixels { .. })
    ));
}

#[test]
fn step_too_small() {
    let mut img = raw("rgb8", 0, false);
    img.step = 8;
    assert_eq!(
        image_to_rgb(&img, DEFAULT_MAX_PIXELS),
        Err(PixelError::StepTooSmall { step: 8, min: 9 })
    );
}

#[test]
fn data_too_short_or_long() {
    let mut img = raw("rgb8", 0, false);
    img.data.pop();
    assert_eq!(
        image_to_rgb(&img, DEFAULT_MAX_PIXELS),
        Err(PixelError::DataTooShort { expected: 18, actual: 17 })
    );
    let mut img = raw("rgb8", 0, false);
    img.data.push(0);
    assert_eq!(
        image_to_rgb(&img, DEFAULT_MAX_PIXELS),
        Err(PixelError::DataTooLong { expected: 18, actual: 19 })
    );
}

fn encoded(format: ImageFormat) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    image::DynamicImage::ImageRgb8(reference())
        .write_to(&mut out, format)
        .expect("encode test image");
    out.into_inner()
}

fn compressed(format: &str, data: Vec<u8>) -> CompressedImage {
    CompressedImage { header: header(1, 2, "cam"), format: format.into(), data }
}

#[test]
fn png_is_lossless_with_image_transport_format_strings() {
    for f in ["png", "rgb8; png compressed bgr8", "bgr8; png compressed bgr8", ""] {
        assert_eq!(
            compressed_to_rgb(&compressed(f, encoded(ImageFormat::Png)), DEFAULT_MAX_PIXELS)
                .expect(f),
            reference()
        );
    }
}

#[test]
fn jpeg_decodes_close_to_source() {
    let big = RgbImage::from_fn(32, 16, |x, _| image::Rgb([(x * 8) as u8, 128, 200]));
    let mut out = std::io::Cursor::new(Vec::new());
    image::DynamicImage::ImageRgb8(big.clone())
        .write_to(&mut out, ImageFormat::Jpeg)
        .expect("jpeg");
    let got = compressed_to_rgb(
        &compressed("rgb8; jpeg compressed bgr8", out.into_inner()),
        DEFAULT_MAX_PIXELS,
    )
    .expect("jpeg");
    assert_eq!(got.dimensions(), (32, 16));
    let max_err =
        got.as_raw().iter().zip(big.as_raw()).map(|(a, b)| a.abs_diff(*b)).max().unwrap_or(0);
    assert!(max_err < 24, "JPEG error {max_err}");
}

#[test]
fn unknown_format() {
    let msg = compressed("16UC1; compressedDepth png", vec![1, 2, 3]);
    assert!(matches!(
        compressed_to_rgb(&msg, DEFAULT_MAX_PIXELS),
        Err(PixelError::UnknownFormat(_))
    ));
    let msg = compressed("tiff", vec![1, 2, 3]);
    assert!(matches!(
        compressed_to_rgb(&msg, DEFAULT_MAX_PIXELS),
        Err(PixelError::UnknownFormat(_))
    ));
}

#[test]
fn corrupt_codec_data() {
    let mut png = encoded(ImageFormat::Png);
    png.truncate(png.len() / 2);
    assert!(matches!(
        compressed_to_rgb(&compressed("png", png), DEFAULT_MAX_PIXELS),
        Err(PixelError::Codec { .. })
    ));
    let junk = compressed("jpeg", vec![0xff, 0xd8, 0xff, 0xe0, 1, 2, 3]);
    assert!(matches!(compressed_to_rgb(&junk, DEFAULT_MAX_PIXELS), Err(PixelError::Codec { .. })));
    let empty = compressed("", vec![]);
    assert!(matches!(compressed_to_rgb(&empty, DEFAULT_MAX_PIXELS), Err(PixelError::Codec { .. })));
}

#[test]
fn compressed_pixel_limit_checked_from_header() {
    let png = encoded(ImageFormat::Png);
    assert_eq!(
        compressed_to_rgb(&compressed("png", png), 5),
        Err(PixelError::TooManyPixels { width: 3, height: 2, limit: 5 })
    );
}

#[test]
fn reject_reasons_are_distinct() {
    use std::collections::HashSet;
    let all = [
        PixelError::UnknownEncoding(String::new()),
        PixelError::ZeroSize { width: 0, height: 0 },
        PixelError::TooManyPixels { width: 0, height: 0, limit: 0 },
        PixelError::StepTooSmall { step: 0, min: 0 },
        PixelError::DataTooShort { expected: 0, actual: 0 },
        PixelError::DataTooLong { expected: 0, actual: 0 },
        PixelError::UnknownFormat(String::new()),
        PixelError::Codec { format: "png", reason: String::new() },
    ];
    assert_eq!(all.iter().map(PixelError::reason).collect::<HashSet<_>>().len(), all.len());
}
