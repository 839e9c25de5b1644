//! Pinhole cameras looking at the origin from a random direction, at a distance that makes the
//! object cover a chosen fraction of the image.
//!
//! Conventions (stored in `cameras.json`):
//! - world: the model's canonical frame, y up, front towards +z, bbox centred at the origin;
//! - azimuth about +y, 0° = camera on the +z axis (seeing the front), 90° = on +x;
//!   elevation above the xz plane; the camera looks at the origin;
//! - camera frame OpenCV-style: x right, y down, z forward; `world_to_camera` is 4×4 row-major
//!   `[R | t]` with `X_cam = R X_world + t`;
//! - intrinsics row-major `[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`, pixel `(u, v) = (fx X/Z + cx,
//!   fy Y/Z + cy)`, where pixel `(i, j)` spans `[i, i+1) × [j, j+1)` (centres at `+0.5`);
//! - `fov_deg` is the full vertical (= horizontal, square images) field of view;
//! - `coverage` is the larger side of the projected vertex bounding box over the image size.

use serde::{Deserialize, Serialize};

use crate::Point;

use super::error::DataError;
use super::rng::Rng;

/// A pinhole camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    /// Azimuth in degrees, `[0, 360)`.
    pub azimuth_deg: f64,
    /// Elevation in degrees.
    pub elevation_deg: f64,
    /// Distance from the origin.
    pub distance: f64,
    /// Full field of view, degrees.
    pub fov_deg: f64,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// World → camera, 4×4 row-major.
    pub world_to_camera: [[f64; 4]; 4],
    /// Intrinsics, 3×3 row-major.
    pub intrinsics: [[f64; 3]; 3],
    /// Projected extent (larger side of the projected bounding box) / image size.
    pub coverage: f64,
}

fn norm(v: [f64; 3]) -> [f64; 3] {
    let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    [v[0] / l, v[1] / l, v[2] / l]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

impl Camera {
    /// A camera at `(azimuth, elevation, distance)` looking at the origin (elevation below 90°).
    pub fn look_at_origin(
        azimuth_deg: f64,
        elevation_deg: f64,
        distance: f64,
        fov_deg: f64,
        width: u32,
        height: u32,
    ) -> Self {
        let (az, el) = (azimuth_deg.to_radians(), elevation_deg.to_radians());
        let c =
            [distance * el.cos() * az.sin(), distance * el.sin(), distance * el.cos() * az.cos()];
        let f = norm([-c[0], -c[1], -c[2]]);
        let r = norm(cross(f, [0.0, 1.0, 0.0]));
        let d = cross(f, r);
        let rot = [r, d, f];
        let mut m = [[0.0; 4]; 4];
        for (i, row) in rot.iter().enumerate() {
            m[i][..3].copy_from_slice(row);
            m[i][3] = -(row[0] * c[0] + row[1] * c[1] + row[2] * c[2]);
        }
        m[3][3] = 1.0;
        let fy = (height as f64 * 0.5) / (fov_deg.to_radians() * 0.5).tan();
        let k = [[fy, 0.0, width as f64 * 0.5], [0.0, fy, height as f64 * 0.5], [0.0, 0.0, 1.0]];
        Camera {
            azimuth_deg,
            elevation_deg,
            distance,
            fov_deg,
            width,
            height,
            world_to_camera: m,
            intrinsics: k,
            coverage: 0.0,
        }
    }

    /// The camera centre in world coordinates.
    pub fn position(&self) -> [f64; 3] {
        let m = &self.world_to_camera;
        // C = -Rᵀ t
        let mut c = [0.0; 3];
        for (k, ck) in c.iter_mut().enumerate() {
            *ck = -(m[0][k] * m[0][3] + m[1][k] * m[1][3] + m[2][k] * m[2][3]);
        }
        c
    }

    /// A world point in camera coordinates.
    pub fn to_camera(&self, p: [f64; 3]) -> [f64; 3] {
        let m = &self.world_to_camera;
        let mut x = [0.0; 3];
        for (i, xi) in x.iter_mut().enumerate() {
            *xi = m[i][0] * p[0] + m[i][1] * p[1] + m[i][2] * p[2] + m[i][3];
        }
        x
    }

    /// Points in the camera's axes about the world origin (`X_cam = R X`, no translation): the
    /// viewer-centred frame of [`crate::net::CloudFrame::Viewer`]. A rotation keeps distances,
    /// so nested FPS prefixes stay FPS prefixes.
    pub fn rotate_to_camera(&self, pts: &mut [Point]) {
        let m = &self.world_to_camera;
        for p in pts {
            let q = [f64::from(p[0]), f64::from(p[1]), f64::from(p[2])];
            for (i, pi) in p.iter_mut().enumerate() {
                *pi = (m[i][0] * q[0] + m[i][1] * q[1] + m[i][2] * q[2]) as f32;
            }
        }
    }

    /// `(u, v, Z)`: pixel coordinates and depth; `None` behind or on the camera plane.
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 3]> {
        let x = self.to_camera(p);
        if x[2] <= 1e-9 {
            return None;
        }
        let k = &self.intrinsics;
        Some([k[0][0] * x[0] / x[2] + k[0][2], k[1][1] * x[1] / x[2] + k[1][2], x[2]])
    }

    /// `(u_min, v_min, u_max, v_max)` of the projected points; `None` if one is behind the camera.
    pub fn projected_bbox(&self, pts: &[Point]) -> Option<[f64; 4]> {
        let mut b = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
        for p in pts {
            let q = self.project([p[0] as f64, p[1] as f64, p[2] as f64])?;
            b[0] = b[0].min(q[0]);
            b[1] = b[1].min(q[1]);
            b[2] = b[2].max(q[0]);
            b[3] = b[3].max(q[1]);
        }
        Some(b)
    }

    /// Larger side of the projected bounding box over the image size (∞ if a point is behind).
    pub fn coverage_of(&self, pts: &[Point]) -> f64 {
        match self.projected_bbox(pts) {
            Some(b) => ((b[2] - b[0]) / self.width as f64).max((b[3] - b[1]) / self.height as f64),
            None => f64::INFINITY,
        }
    }
}

/// Ranges the random cameras are drawn from (uniformly).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ViewSampling {
    /// Elevation range, degrees.
    pub elevation_deg: (f64, f64),
    /// Field-of-view range, degrees.
    pub fov_deg: (f64, f64),
    /// Coverage range (projected extent / image size).
    pub coverage: (f64, f64),
}

impl Default for ViewSampling {
    fn default() -> Self {
        ViewSampling { elevation_deg: (0.0, 45.0), fov_deg: (20.0, 50.0), coverage: (0.40, 0.95) }
    }
}

impl ViewSampling {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<(), DataError> {
        let bad = |reason: &str| {
            Err(DataError::InvalidOption { name: "view sampling", reason: reason.into() })
        };
        let (e0, e1) = self.elevation_deg;
        let (f0, f1) = self.fov_deg;
        let (c0, c1) = self.coverage;
        if !(-89.0..=89.0).contains(&e0) || !(-89.0..=89.0).contains(&e1) || e0 > e1 {
            return bad("elevation must lie in [-89°, 89°], low ≤ high");
        }
        if !(f0 > 1.0 && f1 < 170.0 && f0 <= f1) {
            return bad("field of view must lie in (1°, 170°), low ≤ high");
        }
        if !(c0 > 0.01 && c1 <= 1.0 && c0 <= c1) {
            return bad("coverage must lie in (0.01, 1], low ≤ high");
        }
        Ok(())
    }
}

/// The distance at which `pts` (around the origin) cover `coverage` of the image from this
/// direction, then moved back as needed so every point is inside the image. Returns the camera,
/// its `coverage` field set to the value reached.
pub fn fit_camera(
    pts: &[Point],
    azimuth_deg: f64,
    elevation_deg: f64,
    fov_deg: f64,
    width: u32,
    height: u32,
    coverage: f64,
) -> Camera {
    let radius = pts
        .iter()
        .map(|p| ((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]) as f64).sqrt())
        .fold(0.0f64, f64::max)
        .max(1e-6);
    let cam =
        |d: f64| Camera::look_at_origin(azimuth_deg, elevation_deg, d, fov_deg, width, height);
    let cov = |d: f64| cam(d).coverage_of(pts);
    let mut lo = radius * 1.02 + 1e-3;
    let mut d = if cov(lo) <= coverage {
        lo
    } else {
        let mut hi = lo * 2.0;
        while cov(hi) > coverage && hi < 1e6 * radius {
            lo = hi;
            hi *= 2.0;
        }
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            if cov(mid) > coverage { lo = mid } else { hi = mid }
        }
        hi
    };
    let inside = |c: &Camera| {
        c.projected_bbox(pts).is_some_and(|b| {
            b[0] >= 0.0 && b[1] >= 0.0 && b[2] <= width as f64 && b[3] <= height as f64
        })
    };
    let mut c = cam(d);
    let mut tries = 0;
    while !inside(&c) && tries < 200 {
        d *= 1.01;
        c = cam(d);
        tries += 1;
    }
    c.coverage = c.coverage_of(pts);
    c
}

/// A random camera: azimuth over the full circle, the other parameters from `sampling`.
pub fn random_camera(
    rng: &mut Rng,
    pts: &[Point],
    sampling: &ViewSampling,
    width: u32,
    height: u32,
) -> Camera {
    let az = rng.range(0.0, 360.0);
    let el = rng.range(sampling.elevation_deg.0, sampling.elevation_deg.1);
    let fov = rng.range(sampling.fov_deg.0, sampling.fov_deg.1);
    let cov = rng.range(sampling.coverage.0, sampling.coverage.1);
    fit_camera(pts, az, el, fov, width, height, cov)
}
