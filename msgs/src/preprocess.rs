//! RGB8 → a network input: a square crop, resized to the network's side, as HWC `f32` in raw
//! 0..255. The side is the model's to say (`densepcr_model::net::Config::image_side`, 128 for
//! the paper), so it is a parameter here.
//!
//! The released DensePCR code feeds the 128×128 crop of the 3D-R2N2 render unscaled (no /255),
//! so the values here stay in 0..255 (docs/model.md §1).

use image::{Rgb, RgbImage, imageops};

use crate::sensor_msgs::RegionOfInterest;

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
    /// A square given in image pixels, top-left corner (x0, y0) and side, which may reach past
    /// any edge (a detection's box with its margin); parts outside the image are white.
    Square { x0: i64, y0: i64, side: u32 },
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PreprocessError {
    #[error("image has zero size ({0}×{1})")]
    ZeroSize(u32, u32),
    #[error("region of interest {roi:?} lies outside the {width}×{height} image")]
    RoiOutside { roi: RegionOfInterest, width: u32, height: u32 },
    #[error("square at ({x0}, {y0}) of side {side} lies outside the {width}×{height} image")]
    SquareOutside { x0: i64, y0: i64, side: u32, width: u32, height: u32 },
}

/// The square region (x0, y0, side) that `crop` selects, in image pixels; may reach outside.
pub fn square_region(
    width: u32,
    height: u32,
    crop: Crop,
) -> Result<(i64, i64, u32), PreprocessError> {
    if width == 0 || height == 0 {
        return Err(PreprocessError::ZeroSize(width, height));
    }
    let (w, h) = (i64::from(width), i64::from(height));
    if let Crop::Square { x0, y0, side } = crop {
        let s = i64::from(side);
        if side == 0 || x0 >= w || y0 >= h || x0.saturating_add(s) <= 0 || y0.saturating_add(s) <= 0
        {
            return Err(PreprocessError::SquareOutside { x0, y0, side, width, height });
        }
        return Ok((x0, y0, side));
    }
    let roi = match crop {
        Crop::Roi(r) if r.width != 0 || r.height != 0 || r.x_offset != 0 || r.y_offset != 0 => r,
        _ => {
            let side = width.min(height);
            return Ok(((w - i64::from(side)) / 2, (h - i64::from(side)) / 2, side));
        }
    };
    let (x, y, rw, rh) = (
        i64::from(roi.x_offset),
        i64::from(roi.y_offset),
        i64::from(roi.width),
        i64::from(roi.height),
    );
    if rw == 0 || rh == 0 || x >= w || y >= h {
        return Err(PreprocessError::RoiOutside { roi, width, height });
    }
    let side = rw.max(rh);
    let (cx2, cy2) = (2 * x + rw, 2 * y + rh);
    Ok(((cx2 - side) / 2, (cy2 - side) / 2, side as u32))
}

/// Crops the square that `crop` selects and resizes it to `side`×`side` (triangle filter, which
/// `image` widens with the scale factor, so a downscale averages like an area filter).
///
/// Where the square reaches past the image, only the part inside is resized, onto a white
/// canvas at the square's scale: the cost is bounded by the image, never by the square
/// (a region of interest of 100000×100000 would otherwise allocate 30 GB; the fuzzer found it).
pub fn crop_and_resize(
    img: &RgbImage,
    crop: Crop,
    side_out: u32,
) -> Result<RgbImage, PreprocessError> {
    if side_out == 0 {
        return Err(PreprocessError::ZeroSize(0, 0));
    }
    let (x0, y0, side) = square_region(img.width(), img.height(), crop)?;
    let (w, h, s) = (i64::from(img.width()), i64::from(img.height()), i64::from(side));
    let inside = x0 >= 0 && y0 >= 0 && x0 + s <= w && y0 + s <= h;
    if inside {
        let square = imageops::crop_imm(img, x0 as u32, y0 as u32, side, side).to_image();
        if side == side_out {
            return Ok(square);
        }
        return Ok(imageops::resize(&square, side_out, side_out, imageops::FilterType::Triangle));
    }
    let mut canvas = RgbImage::from_pixel(side_out, side_out, PAD);
    // The visible part of the square, in image pixels (never empty: the region starts inside).
    let (ix0, iy0, ix1, iy1) = (x0.max(0), y0.max(0), (x0 + s).min(w), (y0 + s).min(h));
    if ix1 <= ix0 || iy1 <= iy0 {
        return Ok(canvas);
    }
    // …and where it lands in the output.
    let scale = f64::from(side_out) / s as f64;
    let to_out = |v: i64| (v as f64 * scale).round() as i64;
    let (ox0, oy0) = (to_out(ix0 - x0), to_out(iy0 - y0));
    let ow = (to_out(ix1 - x0) - ox0).clamp(1, i64::from(side_out)) as u32;
    let oh = (to_out(iy1 - y0) - oy0).clamp(1, i64::from(side_out)) as u32;
    let part =
        imageops::crop_imm(img, ix0 as u32, iy0 as u32, (ix1 - ix0) as u32, (iy1 - iy0) as u32)
            .to_image();
    let small = imageops::resize(&part, ow, oh, imageops::FilterType::Triangle);
    imageops::overlay(&mut canvas, &small, ox0, oy0);
    Ok(canvas)
}

/// The network input of one image: HWC, RGB, `f32` in 0..255, `side`² × 3 values.
pub fn to_network_input(
    img: &RgbImage,
    crop: Crop,
    side: u32,
) -> Result<Vec<f32>, PreprocessError> {
    let small = crop_and_resize(img, crop, side)?;
    Ok(small.as_raw().iter().map(|&v| f32::from(v)).collect())
}
