//! Crop and resize to the network input.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test

use densepcr_msgs::preprocess::{Crop, PreprocessError, square_region};

/// The paper network's input side (the model crate's `net::INPUT_SIDE`; msgs does not depend on it).
const INPUT_SIDE: u32 = 128;
const INPUT_LEN: usize = (INPUT_SIDE * INPUT_SIDE * 3) as usize;

fn crop_and_resize(img: &image::RgbImage, crop: Crop) -> Result<image::RgbImage, PreprocessError> {
    densepcr_msgs::preprocess::crop_and_resize(img, crop, INPUT_SIDE)
}

fn to_network_input(img: &image::RgbImage, crop: Crop) -> Result<Vec<f32>, PreprocessError> {
    densepcr_msgs::preprocess::to_network_input(img, crop, INPUT_SIDE)
}
use densepcr_msgs::sensor_msgs::RegionOfInterest;
use image::{Rgb, RgbImage};

#[test]
fn centre_square_of_landscape_and_portrait() {
    assert_eq!(square_region(640, 480, Crop::CentreSquare), Ok((80, 0, 480)));
    assert_eq!(square_region(480, 640, Crop::CentreSquare), Ok((0, 80, 480)));
    assert_eq!(square_region(128, 128, Crop::CentreSquare), Ok((0, 0, 128)));
}

#[test]
fn all_zero_roi_is_whole_image() {
    assert_eq!(square_region(640, 480, Crop::Roi(RegionOfInterest::default())), Ok((80, 0, 480)));
}

#[test]
fn roi_square_is_centred_on_region() {
    let roi = RegionOfInterest {
        x_offset: 100,
        y_offset: 50,
        width: 200,
        height: 100,
        do_rectify: false,
    };
    assert_eq!(square_region(640, 480, Crop::Roi(roi)), Ok((100, 0, 200)));
}

#[test]
fn roi_outside_image_is_an_error() {
    let roi =
        RegionOfInterest { x_offset: 700, y_offset: 0, width: 10, height: 10, do_rectify: false };
    assert!(matches!(
        square_region(640, 480, Crop::Roi(roi)),
        Err(PreprocessError::RoiOutside { .. })
    ));
    let zero_w =
        RegionOfInterest { x_offset: 5, y_offset: 5, width: 0, height: 10, do_rectify: false };
    assert!(matches!(
        square_region(640, 480, Crop::Roi(zero_w)),
        Err(PreprocessError::RoiOutside { .. })
    ));
}

#[test]
fn zero_size_image() {
    assert_eq!(square_region(0, 10, Crop::CentreSquare), Err(PreprocessError::ZeroSize(0, 10)));
}

#[test]
fn crop_takes_the_centre_and_resizes() {
    // Left and right quarters red, centre blue: the centre crop of 256×128 is all blue.
    let img = RgbImage::from_fn(256, 128, |x, _| {
        if (64..192).contains(&x) { Rgb([0, 0, 255]) } else { Rgb([255, 0, 0]) }
    });
    let out = crop_and_resize(&img, Crop::CentreSquare).expect("crop");
    assert_eq!(out.dimensions(), (INPUT_SIDE, INPUT_SIDE));
    assert!(out.pixels().all(|p| *p == Rgb([0, 0, 255])));
}

#[test]
fn downscale_averages() {
    // A 256×256 checkerboard of single pixels averages to mid grey at 128×128.
    let img = RgbImage::from_fn(256, 256, |x, y| {
        if (x + y) % 2 == 0 { Rgb([0, 0, 0]) } else { Rgb([254, 254, 254]) }
    });
    let out = crop_and_resize(&img, Crop::CentreSquare).expect("crop");
    let inner: Vec<u8> = out
        .enumerate_pixels()
        .filter(|(x, y, _)| (4..124).contains(x) && (4..124).contains(y))
        .map(|(_, _, p)| p.0[0])
        .collect();
    assert!(inner.iter().all(|&v| (100..=154).contains(&v)), "not averaged: {:?}", &inner[..8]);
}

#[test]
fn roi_reaching_outside_pads_white() {
    let img = RgbImage::from_pixel(100, 100, Rgb([0, 0, 0]));
    let roi =
        RegionOfInterest { x_offset: 0, y_offset: 0, width: 100, height: 50, do_rectify: false };
    // Square of side 100 centred on y = 25 spans y -25..75: its top quarter is padding.
    let out = crop_and_resize(&img, Crop::Roi(roi)).expect("crop");
    assert_eq!(*out.get_pixel(64, 5), Rgb([255, 255, 255]));
    assert_eq!(*out.get_pixel(64, 100), Rgb([0, 0, 0]));
}

#[test]
fn network_input_is_hwc_raw_0_255() {
    let img = RgbImage::from_fn(128, 128, |x, y| Rgb([x as u8, y as u8, 255]));
    let input = to_network_input(&img, Crop::CentreSquare).expect("input");
    assert_eq!(input.len(), INPUT_LEN);
    // HWC: pixel (x=5, y=7) is at (7·128 + 5)·3.
    let at = (7 * 128 + 5) * 3;
    assert_eq!(&input[at..at + 3], &[5.0, 7.0, 255.0]);
}

#[test]
fn a_huge_region_costs_what_the_image_costs() {
    // Found by the image fuzz targets (fuzz/regressions/image_*): a region far larger than the
    // image used to allocate the whole padded square before resizing.
    let img = RgbImage::from_pixel(40, 30, Rgb([0, 0, 0]));
    let roi = RegionOfInterest {
        x_offset: 10,
        y_offset: 5,
        width: 2_000_000_000,
        height: 7,
        do_rectify: false,
    };
    let out = crop_and_resize(&img, Crop::Roi(roi)).expect("crop");
    assert_eq!(out.dimensions(), (128, 128));
    // The image is a sliver at the square's left edge, centred vertically; the rest is white.
    assert_eq!(*out.get_pixel(127, 64), Rgb([255, 255, 255]));
    assert_eq!(*out.get_pixel(0, 0), Rgb([255, 255, 255]));
    let dark = out.pixels().filter(|p| p.0 == [0, 0, 0]).count();
    assert!(dark <= 2, "a 30-pixel image in a 2e9-pixel square is at most a pixel or two: {dark}");
}

#[test]
fn a_region_reaching_outside_keeps_the_image_at_the_square_scale() {
    let img = RgbImage::from_pixel(100, 100, Rgb([0, 0, 0]));
    let roi =
        RegionOfInterest { x_offset: 0, y_offset: 0, width: 200, height: 200, do_rectify: false };
    let out = crop_and_resize(&img, Crop::Roi(roi)).expect("crop");
    // Square (0,0)-(200,200): the image is its top-left quarter, 64×64 of the output.
    assert_eq!(*out.get_pixel(32, 32), Rgb([0, 0, 0]));
    assert_eq!(*out.get_pixel(96, 96), Rgb([255, 255, 255]));
    assert_eq!(*out.get_pixel(63, 10), Rgb([0, 0, 0]));
    assert_eq!(*out.get_pixel(65, 10), Rgb([255, 255, 255]));
}

#[test]
fn a_square_is_taken_as_given_and_may_reach_past_the_edges() {
    assert_eq!(
        square_region(640, 480, Crop::Square { x0: -30, y0: 400, side: 100 }),
        Ok((-30, 400, 100))
    );
    for (x0, y0, side) in [(640, 0, 10), (0, 480, 10), (-10, 0, 10), (0, -10, 10), (5, 5, 0)] {
        assert!(
            matches!(
                square_region(640, 480, Crop::Square { x0, y0, side }),
                Err(PreprocessError::SquareOutside { .. })
            ),
            "({x0}, {y0}, {side})"
        );
    }
    // Where a region of interest gives the same square, both crop the same pixels.
    let img = RgbImage::from_fn(200, 100, |x, y| Rgb([x as u8, y as u8, (x ^ y) as u8]));
    let roi =
        RegionOfInterest { x_offset: 150, y_offset: 20, width: 80, height: 40, do_rectify: false };
    let (x0, y0, side) = square_region(200, 100, Crop::Roi(roi)).expect("roi");
    assert_eq!(
        crop_and_resize(&img, Crop::Roi(roi)).expect("roi crop"),
        crop_and_resize(&img, Crop::Square { x0, y0, side }).expect("square crop")
    );
    // Past the left edge, which no region of interest can say: the outside part is white.
    let out = crop_and_resize(&img, Crop::Square { x0: -64, y0: 0, side: 128 }).expect("crop");
    assert!((0..60).all(|x| *out.get_pixel(x, 64) == Rgb([255, 255, 255])));
    assert_eq!(*out.get_pixel(70, 10), *img.get_pixel(6, 10));
}
