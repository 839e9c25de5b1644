//! Pictures of placed clouds: each cloud's points projected through the camera onto the image,
//! a colour per object, with the boxes they were fitted to (`densepcr replay --overlay DIR`).

use image::{Rgb, RgbImage};

use crate::camera::Box2;
use crate::placement::Pinhole;

/// Colours of objects 0, 1, 2, … (then again).
const PALETTE: [[u8; 3]; 6] =
    [[230, 25, 75], [60, 180, 75], [0, 130, 200], [245, 130, 48], [145, 30, 180], [70, 240, 240]];

fn blend(px: &mut Rgb<u8>, c: [u8; 3], a: f32) {
    for (p, c) in px.0.iter_mut().zip(c) {
        *p = (f32::from(*p) * (1.0 - a) + f32::from(c) * a).round() as u8;
    }
}

/// Draws `points` (optical frame, metres; object `ids[i]`, or 0) through `cam` onto `rgb`, and
/// the outline of each `boxes[k]` in object k's colour.
pub fn draw(
    rgb: &mut RgbImage,
    cam: &Pinhole,
    points: &[[f32; 3]],
    ids: Option<&[u32]>,
    boxes: &[Box2],
) {
    let (w, h) = (rgb.width() as i64, rgb.height() as i64);
    for (i, p) in points.iter().enumerate() {
        let id = ids.and_then(|d| d.get(i)).copied().unwrap_or(0) as usize;
        let Some([u, v]) = cam.project(p.map(f64::from)) else { continue };
        let (x, y) = (u.floor() as i64, v.floor() as i64);
        if (0..w).contains(&x) && (0..h).contains(&y) {
            blend(rgb.get_pixel_mut(x as u32, y as u32), PALETTE[id % PALETTE.len()], 0.6);
        }
    }
    for (k, b) in boxes.iter().enumerate() {
        let c = PALETTE[k % PALETTE.len()];
        let (x0, y0) =
            ((b[0].floor() as i64).clamp(0, w - 1), (b[1].floor() as i64).clamp(0, h - 1));
        let (x1, y1) =
            ((b[2].ceil() as i64 - 1).clamp(0, w - 1), (b[3].ceil() as i64 - 1).clamp(0, h - 1));
        for x in x0..=x1 {
            for y in [y0, y1] {
                rgb.put_pixel(x as u32, y as u32, Rgb(c));
            }
        }
        for y in y0..=y1 {
            for x in [x0, x1] {
                rgb.put_pixel(x as u32, y as u32, Rgb(c));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_land_where_k_projects_them_and_boxes_are_outlined() {
        let cam = Pinhole { fx: 100.0, fy: 100.0, cx: 16.0, cy: 8.0, width: 32, height: 16 };
        let mut img = RgbImage::from_pixel(32, 16, Rgb([255, 255, 255]));
        // (1/16, 1/32, 1) → (22.25, 11.125); behind the camera and off the image: nothing.
        let pts = [[0.0625, 0.03125, 1.0], [0.0, 0.0, -1.0], [5.0, 0.0, 1.0]];
        draw(&mut img, &cam, &pts, Some(&[1, 1, 1]), &[[2.0, 2.0, 6.0, 5.0]]);
        assert_ne!(img.get_pixel(22, 11).0, [255, 255, 255]);
        let changed = img.pixels().filter(|p| p.0 != [255, 255, 255]).count();
        // One point, and the 4×3 box's 10 outline pixels in object 0's colour.
        assert_eq!(changed, 1 + 10);
        assert_eq!(img.get_pixel(2, 2).0, PALETTE[0]);
        assert_eq!(img.get_pixel(3, 3).0, [255, 255, 255]);
    }
}
