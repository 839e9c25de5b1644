//! Views a source publishes itself (3D-R2N2's renderings, Pix3D's photographs) instead of views
//! the renderer makes. The source hands over an image whose alpha is the object's mask, already
//! framed by its protocol (R2N2's `[4:-5, 4:-5]` crop, Pix3D's mask–crop–pad); the cache resizes
//! it to the build's image size and lays it over the build's background (white, or random with
//! `--random-background`), so every source's views share one convention.
//!
//! Images are kept in premultiplied alpha while they are resized so the colour of transparent
//! pixels (black in R2N2's PNGs) does not bleed into the object's edge.

use image::{Rgb, RgbImage, Rgba, Rgba32FImage, RgbaImage, imageops};

use super::render::Background;

/// One published view.
#[derive(Debug, Clone)]
pub struct PublishedView {
    /// The framed image, premultiplied RGBA in `[0, 1]` (alpha 0 outside the object).
    pub image: Rgba32FImage,
    /// The file it came from, relative to the source's root.
    pub origin: String,
    /// The camera as the source publishes it, verbatim (`null` when it gives none).
    pub source_camera: serde_json::Value,
}

/// RGBA8 → premultiplied RGBA f32.
pub fn premultiply(img: &RgbaImage) -> Rgba32FImage {
    Rgba32FImage::from_fn(img.width(), img.height(), |x, y| {
        let p = img.get_pixel(x, y).0;
        let a = f32::from(p[3]) / 255.0;
        Rgba([
            f32::from(p[0]) / 255.0 * a,
            f32::from(p[1]) / 255.0 * a,
            f32::from(p[2]) / 255.0 * a,
            a,
        ])
    })
}

/// Bilinear resize of a premultiplied image (a copy when the size is already right).
pub fn resize_premultiplied(img: &Rgba32FImage, width: u32, height: u32) -> Rgba32FImage {
    if img.width() == width && img.height() == height {
        return img.clone();
    }
    imageops::resize(img, width, height, imageops::FilterType::Triangle)
}

/// A view at `size × size` over `background`.
pub fn composite(img: &Rgba32FImage, size: u32, background: &Background) -> RgbImage {
    let img = resize_premultiplied(img, size, size);
    RgbImage::from_fn(size, size, |x, y| {
        let p = img.get_pixel(x, y).0;
        let a = p[3].clamp(0.0, 1.0);
        let bg = background.at((y as f32 + 0.5) / size as f32);
        Rgb([0, 1, 2].map(|k| ((p[k] + (1.0 - a) * bg[k]).clamp(0.0, 1.0) * 255.0).round() as u8))
    })
}

/// Scales `img` (premultiplied) so its longer side is `longest`, keeping the aspect ratio, and
/// centres it on a transparent `size × size` canvas (Pix3D's protocol: longest side 93 of 128).
pub fn fit_centered(img: &Rgba32FImage, size: u32, longest: u32) -> Rgba32FImage {
    let (w, h) = (img.width().max(1), img.height().max(1));
    let longest = longest.clamp(1, size);
    let s = f64::from(longest) / f64::from(w.max(h));
    let nw = ((f64::from(w) * s).round() as u32).clamp(1, size);
    let nh = ((f64::from(h) * s).round() as u32).clamp(1, size);
    let scaled = resize_premultiplied(img, nw, nh);
    let mut canvas = Rgba32FImage::new(size, size);
    imageops::replace(&mut canvas, &scaled, i64::from((size - nw) / 2), i64::from((size - nh) / 2));
    canvas
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transparent_colour_does_not_bleed_and_background_shows_through() {
        // Left half opaque red, right half transparent *black*: over white, resized down, the
        // boundary column is a red/white mix, never darkened.
        let img = RgbaImage::from_fn(8, 8, |x, _| {
            if x < 4 { Rgba([255, 0, 0, 255]) } else { Rgba([0, 0, 0, 0]) }
        });
        let out = composite(&premultiply(&img), 4, &Background::White);
        assert_eq!(out.get_pixel(0, 0).0, [255, 0, 0]);
        assert_eq!(out.get_pixel(3, 0).0, [255, 255, 255]);
        for x in 0..4 {
            let p = out.get_pixel(x, 2).0;
            assert_eq!(p[0], 255, "red channel stays full at x={x}: {p:?}");
            assert_eq!(p[1], p[2]);
        }
        let grey = composite(&premultiply(&img), 8, &Background::Solid { rgb: [10, 20, 30] });
        assert_eq!(grey.get_pixel(7, 7).0, [10, 20, 30]);
    }

    #[test]
    fn fit_centered_keeps_aspect_and_centres() {
        // 20×10 opaque → longest 8 on a 16 canvas: 8×4 at (4, 6).
        let img = premultiply(&RgbaImage::from_pixel(20, 10, Rgba([0, 255, 0, 255])));
        let out = fit_centered(&img, 16, 8);
        let opaque: Vec<(u32, u32)> = (0..16)
            .flat_map(|y| (0..16).map(move |x| (x, y)))
            .filter(|&(x, y)| out.get_pixel(x, y).0[3] > 0.5)
            .collect();
        assert_eq!(opaque.len(), 32);
        assert_eq!(opaque.first(), Some(&(4, 6)));
        assert_eq!(opaque.last(), Some(&(11, 9)));
    }
}
