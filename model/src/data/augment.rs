//! Left–right mirroring of a training pair, an augmentation the paper does not use (`train
//! --mirror`, off by default).
//!
//! Mirroring the whole scene in the canonical frame's `x = 0` plane (object, camera and light)
//! gives the horizontally flipped image of the original view: the camera at azimuth `θ` goes to
//! `−θ` and keeps `y` up, and the renderer's pixel centres and principal point are symmetric
//! about the image's vertical midline ([`super::camera`]). The prediction is in the object's
//! canonical frame, not the camera's, so the flipped image's ground truth is the cloud with `x`
//! negated: the pair of a mirrored object, seen from an azimuth the cache may not hold. Negating
//! one coordinate keeps every distance, so the nested FPS prefixes stay FPS prefixes.
//! `tests` below check the claim against the renderer itself.

use crate::Point;

/// Flips an interleaved `height × width × channels` image left–right in place.
pub fn mirror_image<T>(pixels: &mut [T], width: usize, channels: usize) {
    let row = width * channels;
    if row == 0 {
        return;
    }
    for line in pixels.chunks_exact_mut(row) {
        for x in 0..width / 2 {
            let (a, b) = (x * channels, (width - 1 - x) * channels);
            for c in 0..channels {
                line.swap(a + c, b + c);
            }
        }
    }
}

/// Mirrors points in the canonical frame's `x = 0` plane.
pub fn mirror_points(points: &mut [Point]) {
    for p in points {
        p[0] = -p[0];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::camera::Camera;
    use crate::data::mesh::TriMesh;
    use crate::data::procedural::box_mesh;
    use crate::data::render::{Background, Light, RenderOptions, render_mesh};

    /// A chair-like object with no left–right symmetry: a seat, a back on one side only, a red
    /// arm on the left (−x) and a blue block under the right front corner.
    fn lopsided() -> TriMesh {
        let mut m = box_mesh([0.0, 0.0, 0.0], [0.8, 0.1, 0.6], [0.7, 0.6, 0.4]);
        m.append(&box_mesh([0.0, 0.35, -0.28], [0.8, 0.6, 0.05], [0.3, 0.7, 0.3]));
        m.append(&box_mesh([-0.38, 0.15, 0.0], [0.05, 0.2, 0.55], [0.9, 0.1, 0.1]));
        m.append(&box_mesh([0.3, -0.25, 0.22], [0.15, 0.4, 0.15], [0.1, 0.2, 0.9]));
        m
    }

    #[test]
    fn mirror_image_reverses_each_row_and_keeps_channels() {
        // 2 rows × 3 pixels × 2 channels.
        let mut px = vec![1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12];
        mirror_image(&mut px, 3, 2);
        assert_eq!(px, vec![5, 6, 3, 4, 1, 2, 11, 12, 9, 10, 7, 8]);
        mirror_image(&mut px, 3, 2);
        assert_eq!(px, vec![1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]);
    }

    /// The flipped render of an object equals the render of the mirrored object from the
    /// mirrored camera and light, which is the training pair `--mirror` makes.
    #[test]
    fn a_flipped_view_is_the_mirrored_object_seen_from_the_mirrored_camera() {
        let mesh = lopsided();
        let mut mirrored = mesh.clone();
        mirror_points(&mut mirrored.positions);
        let opts = RenderOptions { supersample: 3 };
        for (az, el) in [(35.0, 20.0), (160.0, 40.0), (270.0, 5.0)] {
            let cam = Camera::look_at_origin(az, el, 2.4, 40.0, 64, 64);
            let cam_m = Camera::look_at_origin((360.0 - az) % 360.0, el, 2.4, 40.0, 64, 64);
            let light = Light { direction: [0.48, 0.8, 0.36], intensity: 0.7, ambient: 0.3 };
            let light_m = Light { direction: [-0.48, 0.8, 0.36], ..light };
            let unflipped = render_mesh(&mesh, &cam, &light, &Background::White, &opts).into_raw();
            let mut flipped = unflipped.clone();
            mirror_image(&mut flipped, 64, 3);
            let truth =
                render_mesh(&mirrored, &cam_m, &light_m, &Background::White, &opts).into_raw();
            let diff: Vec<u8> = flipped.iter().zip(&truth).map(|(a, b)| a.abs_diff(*b)).collect();
            let off = diff.iter().filter(|&&d| d > 2).count();
            // Exact but for pixels a triangle edge passes through the sample centre of (the
            // rasteriser's edge rule is not symmetric): a handful of 12,288 values.
            assert!(
                off * 200 < diff.len(),
                "azimuth {az}: {off} of {} values differ by more than 2",
                diff.len()
            );
            // …and the object is really lopsided: the flip is not the unflipped view. Counted
            // over the values the object covers in either image, since the white background
            // is most of a side view.
            let object =
                unflipped.iter().zip(&truth).filter(|(a, b)| **a < 255 || **b < 255).count();
            let apart = unflipped.iter().zip(&truth).filter(|(a, b)| a.abs_diff(**b) > 2).count();
            assert!(
                apart * 4 > object,
                "azimuth {az}: the test object looks symmetric ({apart} of {object} values differ)"
            );
        }
    }
}
