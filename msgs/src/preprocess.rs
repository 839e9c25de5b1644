//! RGB8 → the network input: a square crop, resized to 128×128, as HWC `f32` in raw 0..255.
//!
//! The released DensePCR code feeds the 128×128 crop of the 3D-R2N2 render unscaled (no /255),
//! so the values here stay in 0..255 (MODEL.md §1).

use image::{Rgb, RgbImage, imageops};

use crate::sensor_msgs::RegionOfInterest;

/// Side of the network's input image.
pub const INPUT_SIDE: u32 = 128;
/// Values per network input: 128 × 128 × 3.
pub const INPUT_LEN: usize = (INPUT_SIDE * INPUT_SIDE * 3) as usize;
/// What pads a region that reaches past the image: the white background the model saw in training.
pub const PAD: Rgb<u8> = Rgb([255, 255, 255]);

/// Which part of the image the object is in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Crop {
    /// The centred square of side min(width, height).
    #[default]
    CentreSquare,
    /// The square of side max(w, h) centred on this region; parts outside the image are white.
    /// An all-zero region means the whole image, as in `sensor_msgs/CameraInfo`.
    Roi(RegionOfInterest),
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PreprocessError {
    #[error("image has zero size ({0}×{1})")]
    ZeroSize(u32, u32),
    #[error("region of interest {roi:?} lies outside the {width}×{height} image")]
    RoiOutside { roi: RegionOfInterest, width: u32, height: u32 },
}

/// The square region (x0, y0, side) that `crop` selects, in image pixels; may reach outside.
pub fn square_region(width: u32, height: u32, crop: Crop) -> Result<(i64, i64, u32), PreprocessError> {
    if width == 0 || height == 0 {
        return Err(PreprocessError::ZeroSize(width, height));
    }
    let (w, h) = (i64::from(width), i64::from(height));
    let roi = match crop {
        Crop::Roi(r) if r.width != 0 || r.height != 0 || r.x_offset != 0 || r.y_offset != 0 => r,
        _ => {
            let side = width.min(height);
            return Ok(((w - i64::from(side)) / 2, (h - i64::from(side)) / 2, side));
        }
    };
    let (x, y, rw, rh) =
        (i64::from(roi.x_offset), i64::from(roi.y_offset), i64::from(roi.width), i64::from(roi.height));
    if rw == 0 || rh == 0 || x >= w || y >= h {
        return Err(PreprocessError::RoiOutside { roi, width, height });
    }
    let side = rw.max(rh);
    let (cx2, cy2) = (2 * x + rw, 2 * y + rh);
    Ok(((cx2 - side) / 2, (cy2 - side) / 2, side as u32))
}

/// Crops the square that `crop` selects and resizes it to 128×128 (triangle filter, which
/// `image` widens with the scale factor, so a downscale averages like an area filter).
pub fn crop_and_resize(img: &RgbImage, crop: Crop) -> Result<RgbImage, PreprocessError> {
    let (x0, y0, side) = square_region(img.width(), img.height(), crop)?;
    let inside = x0 >= 0
        && y0 >= 0
        && x0 + i64::from(side) <= i64::from(img.width())
        && y0 + i64::from(side) <= i64::from(img.height());
    let square = if inside {
        imageops::crop_imm(img, x0 as u32, y0 as u32, side, side).to_image()
    } else {
        let mut canvas = RgbImage::from_pixel(side, side, PAD);
        imageops::overlay(&mut canvas, img, -x0, -y0);
        canvas
    };
    if side == INPUT_SIDE {
        return Ok(square);
    }
    Ok(imageops::resize(&square, INPUT_SIDE, INPUT_SIDE, imageops::FilterType::Triangle))
}

/// The network input of one image: HWC, RGB, `f32` in 0..255, `INPUT_LEN` values.
pub fn to_network_input(img: &RgbImage, crop: Crop) -> Result<Vec<f32>, PreprocessError> {
    let small = crop_and_resize(img, crop)?;
    Ok(small.as_raw().iter().map(|&v| f32::from(v)).collect())
}
