//! Placing an object's cloud where the object is: in the camera's optical frame (x right, y
//! down, z forward, metres), scaled and moved along the ray through its box so that its
//! projection fits the box (`cloud_frame:=camera`).
//!
//! The network's cloud is centred and of unit longest side. The camera's intrinsics come from
//! `sensor_msgs/CameraInfo`; the distance from one of two sources:
//! - an aligned depth image: the median depth of the box's central part, which sees the
//!   object's front surface; the cloud's own visible surface, found with a coarse z-buffer of
//!   the same central part, says how far behind it the centre lies;
//! - a size prior: the object's longest side in metres (`object_size`). The network's unit is
//!   that side (its training data are normalised so), so the prior is the scale.
//!
//! Written by hand: a few lines of pinhole geometry that no crate packages this way.

use densepcr_msgs::sensor_msgs::CameraInfo;

/// A pinhole camera from `CameraInfo.k`, in the pixels of the image it describes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pinhole {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraInfoError {
    #[error("CameraInfo K has no focal length (fx {fx}, fy {fy}): the camera is uncalibrated")]
    Uncalibrated { fx: f64, fy: f64 },
    #[error("CameraInfo K is not finite")]
    NotFinite,
    #[error("CameraInfo is for {info_w}×{info_h} images, the image is {image_w}×{image_h}")]
    SizeMismatch { info_w: u32, info_h: u32, image_w: u32, image_h: u32 },
}

impl Pinhole {
    /// The camera of `info` for the image it accompanies: K scaled by the binning and shifted
    /// by the ROI, as `image_geometry::PinholeCameraModel` reads them. Distortion is not
    /// undone: boxes and clouds are placed with K alone (a few pixels off at the edges of a
    /// wide-angle lens).
    pub fn from_camera_info(info: &CameraInfo) -> Result<Self, CameraInfoError> {
        let k = &info.k;
        if k.iter().any(|v| !v.is_finite()) {
            return Err(CameraInfoError::NotFinite);
        }
        let (fx, fy) = (k[0], k[4]);
        if fx <= 0.0 || fy <= 0.0 {
            return Err(CameraInfoError::Uncalibrated { fx, fy });
        }
        let (bx, by) = (f64::from(info.binning_x.max(1)), f64::from(info.binning_y.max(1)));
        let (ox, oy) = (f64::from(info.roi.x_offset), f64::from(info.roi.y_offset));
        let roi = info.roi.width > 0 && info.roi.height > 0;
        let (w, h) =
            if roi { (info.roi.width, info.roi.height) } else { (info.width, info.height) };
        Ok(Self {
            fx: fx / bx,
            fy: fy / by,
            cx: (k[2] - ox) / bx,
            cy: (k[5] - oy) / by,
            width: w / info.binning_x.max(1),
            height: h / info.binning_y.max(1),
        })
    }

    /// Whether this camera describes `width × height` images.
    pub fn check_image(&self, width: u32, height: u32) -> Result<(), CameraInfoError> {
        if (self.width, self.height) == (width, height) {
            Ok(())
        } else {
            Err(CameraInfoError::SizeMismatch {
                info_w: self.width,
                info_h: self.height,
                image_w: width,
                image_h: height,
            })
        }
    }

    /// `(u, v)` of a point in the optical frame; `None` on or behind the camera plane.
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        (p[2] > 1e-9).then(|| [self.fx * p[0] / p[2] + self.cx, self.fy * p[1] / p[2] + self.cy])
    }

    /// The point at depth `z` on the ray through pixel `(u, v)`.
    pub fn unproject(&self, u: f64, v: f64, z: f64) -> [f64; 3] {
        [(u - self.cx) / self.fx * z, (v - self.cy) / self.fy * z, z]
    }
}

/// Where the object's distance comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Distance {
    /// The median depth (metres) of the box's central part in an aligned depth image.
    Depth(f64),
    /// The object's longest side in metres.
    Size(f64),
}

impl Distance {
    /// The name the diagnostics give the source.
    pub fn source(&self) -> &'static str {
        match self {
            Distance::Depth(_) => "depth",
            Distance::Size(_) => "size_prior",
        }
    }
}

/// A similarity from the network's frame to the optical frame: `x ↦ scale · R x + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    pub scale: f64,
    pub rotation: [[f64; 3]; 3],
    pub translation: [f64; 3],
}

impl Placement {
    pub fn apply(&self, p: [f32; 3]) -> [f32; 3] {
        let q = rotate(&self.rotation, p);
        [0, 1, 2].map(|i| (self.scale * q[i] + self.translation[i]) as f32)
    }
}

/// The pose the object-centred model's clouds are assumed to have: upright, front towards the
/// camera (object y up → optical −y, front +z → optical −z).
pub const FACING_CAMERA: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]];

/// A viewer-centred model's clouds are already in the camera's axes.
pub const IDENTITY: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

fn rotate(r: &[[f64; 3]; 3], p: [f32; 3]) -> [f64; 3] {
    let p = p.map(f64::from);
    [0, 1, 2].map(|i| r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2])
}

/// `[u0, v0, u1, v1]` box of projected points.
fn projected_box(cam: &Pinhole, pts: &[[f64; 3]], s: f64, t: [f64; 3]) -> Option<[f64; 4]> {
    let mut b = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
    for p in pts {
        let [u, v] = cam.project([s * p[0] + t[0], s * p[1] + t[1], s * p[2] + t[2]])?;
        b = [b[0].min(u), b[1].min(v), b[2].max(u), b[3].max(v)];
    }
    (b[2] > b[0] && b[3] > b[1]).then_some(b)
}

/// Intersection over union of two `[u0, v0, u1, v1]` boxes.
pub fn iou(a: [f64; 4], b: [f64; 4]) -> f64 {
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let area = |q: [f64; 4]| (q[2] - q[0]).max(0.0) * (q[3] - q[1]).max(0.0);
    let i = w * h;
    let u = area(a) + area(b) - i;
    if u > 0.0 { i / u } else { 0.0 }
}

/// How far the points' visible surface lies from their centre along z (metres; negative: in
/// front), seen as the depth image is read: the median of a z-buffer over the central half of
/// their projected box, placed at scale `s` and centre `t`. The grid is as coarse as the cloud
/// is sparse (about three points a cell): a cell that holds one point holds a back-surface
/// point as often as a front one, and a fine grid over 1024 points would put the "surface"
/// halfway into the object.
fn visible_offset(cam: &Pinhole, pts: &[[f64; 3]], s: f64, t: [f64; 3]) -> Option<f64> {
    let b = projected_box(cam, pts, s, t)?;
    let (w, h) = (b[2] - b[0], b[3] - b[1]);
    let (u0, v0) = (b[0] + w / 4.0, b[1] + h / 4.0);
    // (cell coordinates in 0..1 of the central half, z) of the points that project there.
    let inside: Vec<(f64, f64, f64)> = pts
        .iter()
        .filter_map(|p| {
            let q = [s * p[0] + t[0], s * p[1] + t[1], s * p[2] + t[2]];
            let [u, v] = cam.project(q)?;
            let (i, j) = ((u - u0) / (w / 2.0), (v - v0) / (h / 2.0));
            ((0.0..1.0).contains(&i) && (0.0..1.0).contains(&j)).then_some((i, j, q[2]))
        })
        .collect();
    let n = ((inside.len() as f64 / 3.0).sqrt().floor() as usize).clamp(1, 24);
    let mut zbuf = vec![f64::INFINITY; n * n];
    for (i, j, z) in inside {
        let k = (j * n as f64) as usize * n + (i * n as f64) as usize;
        zbuf[k] = zbuf[k].min(z);
    }
    let mut z: Vec<f64> = zbuf.into_iter().filter(|z| z.is_finite()).collect();
    if z.is_empty() {
        return None;
    }
    z.sort_by(f64::total_cmp);
    Some(z[z.len() / 2] - t[2])
}

/// [`visible_offset`] averaged over the cloud turned to each of `turned`'s yaws.
fn mean_visible_offset(cam: &Pinhole, turned: &[Vec<[f64; 3]>], s: f64, t: [f64; 3]) -> f64 {
    let v: Vec<f64> = turned.iter().filter_map(|p| visible_offset(cam, p, s, t)).collect();
    if v.is_empty() { 0.0 } else { v.iter().sum::<f64>() / v.len() as f64 }
}

/// The axes of a camera looking straight at the centre of `bbox`, in `cam`'s optical axes (as
/// the columns of the returned rotation): z along the ray through the box's centre, x level
/// with the image rows. The network only ever saw objects in the middle of the view (training
/// cameras look at the object's centre), and the square crop around a box is close to such a
/// view, so the network's "camera axes" are these, not the optical axes: an object at the edge
/// of a wide image is seen turned by the angle of its ray.
pub fn towards_box(cam: &Pinhole, bbox: [f64; 4]) -> [[f64; 3]; 3] {
    let (uc, vc) = ((bbox[0] + bbox[2]) / 2.0, (bbox[1] + bbox[3]) / 2.0);
    let unit = |v: [f64; 3]| {
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        v.map(|x| x / n)
    };
    let z = unit([(uc - cam.cx) / cam.fx, (vc - cam.cy) / cam.fy, 1.0]);
    // x = (optical y) × z, y = z × x: the optical axes themselves for a box at the centre.
    let x = unit([z[2], 0.0, -z[0]]);
    let y = [z[1] * x[2] - z[2] * x[1], z[2] * x[0] - z[0] * x[2], z[0] * x[1] - z[1] * x[0]];
    [[x[0], y[0], z[0]], [x[1], y[1], z[1]], [x[2], y[2], z[2]]]
}

fn matmul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|i| [0, 1, 2].map(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

/// The similarity that puts `cloud` (in the network's frame, turned into the axes of a camera
/// looking at the box by `rotation`, then, when `pose_known`, along the box's ray by
/// [`towards_box`]) where its
/// projection fits `bbox` (`[u0, v0, u1, v1]`, pixels of the image `cam` describes), at the
/// distance `distance` gives. `None` for an empty or degenerate cloud or box.
///
/// With depth, the centre lies behind the measured surface by the cloud's own visible offset
/// when `pose_known` (a viewer-centred cloud, as the camera sees the object); an object-centred
/// cloud's turn about the vertical is unknown, so its visible offset is averaged over eight
/// turns of 45°.
pub fn place(
    cloud: &[[f32; 3]],
    rotation: &[[f64; 3]; 3],
    pose_known: bool,
    bbox: [f64; 4],
    cam: &Pinhole,
    distance: Distance,
) -> Option<Placement> {
    let (bw, bh) = (bbox[2] - bbox[0], bbox[3] - bbox[1]);
    if cloud.is_empty() || !(bw > 0.0 && bh > 0.0) {
        return None;
    }
    // The cloud in the camera's axes, about its bounding box's centre.
    // A viewer-centred cloud is in the axes of a camera looking at the box; an object-centred
    // one's turn is unknown anyway, and its assumed upright pose is the camera's (a level
    // camera sees objects upright wherever they are in the image), so it is not turned.
    let rotation = &if pose_known { matmul(&towards_box(cam, bbox), rotation) } else { *rotation };
    let mut pts: Vec<[f64; 3]> = cloud.iter().map(|&p| rotate(rotation, p)).collect();
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in &pts {
        for i in 0..3 {
            lo[i] = lo[i].min(p[i]);
            hi[i] = hi[i].max(p[i]);
        }
    }
    let centre = [0, 1, 2].map(|i| (lo[i] + hi[i]) / 2.0);
    for p in &mut pts {
        for i in 0..3 {
            p[i] -= centre[i];
        }
    }
    let longest = (0..3).map(|i| hi[i] - lo[i]).fold(0.0, f64::max);
    if longest.is_nan() || longest <= 1e-9 || !longest.is_finite() {
        return None;
    }
    let (ex, ey) = ((hi[0] - lo[0]).max(1e-9), (hi[1] - lo[1]).max(1e-9));
    let (uc, vc) = ((bbox[0] + bbox[2]) / 2.0, (bbox[1] + bbox[3]) / 2.0);
    // A first guess from the box's size, then a few rounds of fitting the projected box's size
    // (the scale, or the distance) and centre (along the image axes) to the box.
    let size_ratio = ((bw / cam.fx) / ex + (bh / cam.fy) / ey) / 2.0; // metres per unit at 1 m
    let (mut s, mut z) = match distance {
        // The network's unit is the object's longest side in its canonical frame (the data's
        // normalisation), whichever frame it predicts in: a rotated cloud's own box is no
        // measure of it.
        Distance::Size(m) if m > 0.0 && m.is_finite() => (m, m / size_ratio),
        Distance::Depth(d) if d > 0.0 && d.is_finite() => (d * size_ratio, d),
        _ => return None,
    };
    // The cloud turned about the camera's vertical (y) axis, for an unknown turn.
    let turned: Vec<Vec<[f64; 3]>> = if pose_known {
        Vec::new()
    } else {
        (0..8)
            .map(|k| {
                let (sn, cs) = (f64::from(k) * std::f64::consts::FRAC_PI_4).sin_cos();
                pts.iter().map(|p| [cs * p[0] + sn * p[2], p[1], -sn * p[0] + cs * p[2]]).collect()
            })
            .collect()
    };
    let mut t = cam.unproject(uc, vc, z);
    for _ in 0..12 {
        let b = projected_box(cam, &pts, s, t)?;
        let ratio = (((bw * bh) / ((b[2] - b[0]) * (b[3] - b[1]))).sqrt()).clamp(0.25, 4.0);
        match distance {
            Distance::Size(_) => z /= ratio,
            Distance::Depth(d) => {
                s *= ratio;
                let behind = if pose_known {
                    -visible_offset(cam, &pts, s, t).unwrap_or(0.0)
                } else {
                    -mean_visible_offset(cam, &turned, s, t)
                };
                z = d + behind;
            }
        }
        let (du, dv) = (uc - (b[0] + b[2]) / 2.0, vc - (b[1] + b[3]) / 2.0);
        let (u, v) = cam.project(t).map_or((uc, vc), |[u, v]| (u + du, v + dv));
        t = cam.unproject(u, v, z);
    }
    // `x ↦ s (R x − centre) + t`, written as one similarity.
    let rc = centre;
    let translation = [0, 1, 2].map(|i| t[i] - s * rc[i]);
    Some(Placement { scale: s, rotation: *rotation, translation })
}

/// The median of the valid depths (finite, > 0; metres) in the central half of `bbox`
/// (`[u0, v0, u1, v1]`) of a row-major `width × height` depth image: the object's front
/// surface, with the box's corners (often background) left out.
pub fn median_depth(depth: &[f32], width: u32, height: u32, bbox: [f64; 4]) -> Option<f64> {
    let (w, h) = (bbox[2] - bbox[0], bbox[3] - bbox[1]);
    let clampx = |x: f64| x.clamp(0.0, f64::from(width)) as usize;
    let clampy = |y: f64| y.clamp(0.0, f64::from(height)) as usize;
    let (x0, x1) = (clampx(bbox[0] + w / 4.0), clampx(bbox[2] - w / 4.0));
    let (y0, y1) = (clampy(bbox[1] + h / 4.0), clampy(bbox[3] - h / 4.0));
    let mut v: Vec<f32> = Vec::new();
    for y in y0..y1 {
        let row = y * width as usize;
        v.extend(depth.get(row + x0..row + x1)?.iter().filter(|d| d.is_finite() && **d > 0.0));
    }
    if v.is_empty() {
        return None;
    }
    v.sort_by(f32::total_cmp);
    Some(f64::from(v[v.len() / 2]))
}

#[cfg(test)]
mod tests {
    use densepcr_model::data::cache::{BuildParams, process_mesh};
    use densepcr_model::data::camera::Camera;
    use densepcr_model::data::procedural::box_mesh;
    use densepcr_model::data::render::{Background, Light, RenderOptions, render_mesh_with_depth};

    use super::*;

    fn pinhole(c: &Camera) -> Pinhole {
        let k = c.intrinsics;
        Pinhole {
            fx: k[0][0],
            fy: k[1][1],
            cx: k[0][2],
            cy: k[1][2],
            width: c.width,
            height: c.height,
        }
    }

    /// Per view: the camera, the object's box from the render, the depth image (metres), the
    /// true cloud in the optical frame, and the viewer-centred unit cloud a perfect network gives.
    type View = (Pinhole, [f64; 4], Vec<f32>, Vec<[f64; 3]>, Vec<[f32; 3]>);

    /// A chair-like object (seat, back, four legs) through the data pipeline, `views` cameras.
    fn chair(views: usize) -> densepcr_model::data::cache::ModelOutput {
        let mut m = box_mesh([0.0, 0.0, 0.0], [0.8, 0.1, 0.6], [0.7, 0.6, 0.4]);
        m.append(&box_mesh([0.0, 0.45, -0.28], [0.8, 0.8, 0.05], [0.3, 0.7, 0.3]));
        for (x, z) in [(-0.35, -0.25), (0.35, -0.25), (-0.35, 0.25), (0.35, 0.25)] {
            m.append(&box_mesh([x, -0.4, z], [0.06, 0.7, 0.06], [0.5, 0.3, 0.2]));
        }
        let params =
            BuildParams { views, points: 1024, surface_samples: 6000, ..BuildParams::default() };
        process_mesh("placement", m, &params).expect("process")
    }

    /// `out`'s object scaled to `size` metres and rendered by `cam`, its unit cloud as the
    /// network sees it through `near`, a camera looking at the object.
    fn view(
        out: &densepcr_model::data::cache::ModelOutput,
        cam: &Camera,
        near: &Camera,
        size: f64,
    ) -> View {
        let light = Light { direction: [0.48, 0.8, 0.36], intensity: 0.7, ambient: 0.3 };
        let (_, depth) = render_mesh_with_depth(
            &out.mesh,
            cam,
            &light,
            &Background::White,
            &RenderOptions { supersample: 2 },
        );
        // Everything scaled by `size`: the same image, depths and positions × size.
        let depth: Vec<f32> = depth.iter().map(|d| d * size as f32).collect();
        let (w, h) = (cam.width as usize, cam.height as usize);
        let mut b = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
        for (i, d) in depth.iter().enumerate() {
            if *d > 0.0 {
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                b = [b[0].min(x), b[1].min(y), b[2].max(x + 1.0), b[3].max(y + 1.0)];
            }
        }
        assert!(b[2] <= w as f64 && b[3] <= h as f64);
        let truth: Vec<[f64; 3]> =
            out.points.iter().map(|p| cam.to_camera(p.map(f64::from)).map(|x| x * size)).collect();
        let mut unit = out.points.clone();
        near.rotate_to_camera(&mut unit);
        (pinhole(cam), b, depth, truth, unit)
    }

    /// The chair's rendered views with their own cameras, scaled to `size` metres.
    fn views(size: f64) -> Vec<View> {
        let out = chair(6);
        let cams: Vec<Camera> =
            out.records.iter().map(|r| r.camera.clone().expect("camera")).collect();
        cams.iter().map(|c| view(&out, c, c, size)).collect()
    }

    /// As [`views`], each camera turned by `yaw` and `pitch` (degrees, about its own y and x
    /// axes) on a wider image, so the object is off the optical axis. The unit cloud stays the
    /// one of the camera looking at the object, as the network sees a crop.
    fn off_axis_views(size: f64, yaw: f64, pitch: f64) -> Vec<View> {
        let out = chair(3);
        let (sy, cy) = yaw.to_radians().sin_cos();
        let (sp, cp) = pitch.to_radians().sin_cos();
        // Turning the camera by R turns what it sees by R⁻¹: x_turned = Rᵀ x.
        let ry = [[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]];
        let rx = [[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]];
        let r = matmul(&ry, &rx);
        let cams: Vec<Camera> =
            out.records.iter().map(|r| r.camera.clone().expect("camera")).collect();
        cams.iter()
            .map(|near| {
                let mut cam = near.clone();
                let side = 3 * near.width;
                (cam.width, cam.height) = (side, side);
                cam.intrinsics[0][2] = f64::from(side) / 2.0;
                cam.intrinsics[1][2] = f64::from(side) / 2.0;
                for (i, row) in cam.world_to_camera.iter_mut().take(3).enumerate() {
                    for (j, x) in row.iter_mut().enumerate() {
                        *x = (0..3).map(|k| r[k][i] * near.world_to_camera[k][j]).sum();
                    }
                }
                let v = view(&out, &cam, near, size);
                let b = v.1;
                assert!(b[0] > 0.0 && b[1] > 0.0, "the object leaves the image: {b:?}");
                v
            })
            .collect()
    }

    #[test]
    fn an_object_off_the_optical_axis_is_placed_turned_by_its_ray() {
        for (yaw, pitch) in [(18.0, 0.0), (-22.0, 10.0), (0.0, -16.0)] {
            for (i, (cam, b, depth, truth, unit)) in
                off_axis_views(1.5, yaw, pitch).into_iter().enumerate()
            {
                let want = centroid(truth.iter().copied());
                let dist = (want[0].powi(2) + want[1].powi(2) + want[2].powi(2)).sqrt();
                let d = median_depth(&depth, cam.width, cam.height, b).expect("depth in box");
                let pl =
                    place(&unit, &IDENTITY, true, b, &cam, Distance::Depth(d)).expect("placed");
                let iou = iou(placed_box(&cam, &pl, &unit), b);
                let got = centroid(unit.iter().map(|&p| pl.apply(p).map(f64::from)));
                let err = (0..3).map(|k| (got[k] - want[k]).powi(2)).sum::<f64>().sqrt();
                let what = format!("yaw {yaw} pitch {pitch} view {i}");
                assert!(iou >= 0.7, "{what}: IoU {iou:.3}");
                assert!(err <= 0.05 * dist, "{what}: centroid off by {err:.3} m at {dist:.2} m");
                // The shape too: every placed point near the truth's (the same points, placed).
                let worst = unit
                    .iter()
                    .zip(&truth)
                    .map(|(&p, t)| {
                        let q = pl.apply(p).map(f64::from);
                        (0..3).map(|k| (q[k] - t[k]).powi(2)).sum::<f64>().sqrt()
                    })
                    .fold(0.0, f64::max);
                assert!(worst <= 0.1 * dist, "{what}: a point off by {worst:.3} m at {dist:.2} m");
            }
        }
    }

    fn centroid(p: impl Iterator<Item = [f64; 3]>) -> [f64; 3] {
        let (mut c, mut n) = ([0.0; 3], 0.0);
        for q in p {
            for i in 0..3 {
                c[i] += q[i];
            }
            n += 1.0;
        }
        c.map(|x| x / n)
    }

    fn placed_box(cam: &Pinhole, pl: &Placement, cloud: &[[f32; 3]]) -> [f64; 4] {
        let pts: Vec<[f64; 3]> = cloud.iter().map(|&p| pl.apply(p).map(f64::from)).collect();
        projected_box(cam, &pts, 1.0, [0.0; 3]).expect("in front")
    }

    #[test]
    fn placed_clouds_project_onto_their_boxes_and_depth_finds_the_distance() {
        for size in [0.45, 1.0, 2.5] {
            for (i, (cam, b, depth, truth, unit)) in views(size).into_iter().enumerate() {
                let want = centroid(truth.iter().copied());
                let dist = (want[0].powi(2) + want[1].powi(2) + want[2].powi(2)).sqrt();
                let d = median_depth(&depth, cam.width, cam.height, b).expect("depth in box");
                for distance in [Distance::Size(size), Distance::Depth(d)] {
                    let pl = place(&unit, &IDENTITY, true, b, &cam, distance).expect("placed");
                    let iou = iou(placed_box(&cam, &pl, &unit), b);
                    assert!(iou >= 0.7, "size {size} view {i} {distance:?}: IoU {iou:.3}");
                    let got = centroid(unit.iter().map(|&p| pl.apply(p).map(f64::from)));
                    let err = ((got[0] - want[0]).powi(2)
                        + (got[1] - want[1]).powi(2)
                        + (got[2] - want[2]).powi(2))
                    .sqrt();
                    assert!(
                        err <= 0.05 * dist,
                        "size {size} view {i} {distance:?}: centroid off by {err:.3} m at {dist:.2} m"
                    );
                }
                // The object-centred model's clouds get an assumed pose: still fitted to the box.
                let pl = place(&unit, &FACING_CAMERA, false, b, &cam, Distance::Size(size))
                    .expect("placed");
                assert!(iou(placed_box(&cam, &pl, &unit), b) >= 0.7);
            }
        }
    }

    #[test]
    fn camera_info_binning_roi_and_bad_calibration() {
        let mut info = CameraInfo { width: 640, height: 480, ..CameraInfo::default() };
        info.k = [500.0, 0.0, 320.0, 0.0, 510.0, 240.0, 0.0, 0.0, 1.0];
        let p = Pinhole::from_camera_info(&info).expect("calibrated");
        assert_eq!(
            (p.fx, p.fy, p.cx, p.cy, p.width, p.height),
            (500.0, 510.0, 320.0, 240.0, 640, 480)
        );
        assert!(p.check_image(640, 480).is_ok());
        assert!(matches!(p.check_image(320, 240), Err(CameraInfoError::SizeMismatch { .. })));
        info.binning_x = 2;
        info.binning_y = 2;
        let p = Pinhole::from_camera_info(&info).expect("binned");
        assert_eq!((p.fx, p.cx, p.width, p.height), (250.0, 160.0, 320, 240));
        info.binning_x = 0;
        info.binning_y = 0;
        info.roi.x_offset = 100;
        info.roi.y_offset = 40;
        info.roi.width = 200;
        info.roi.height = 100;
        let p = Pinhole::from_camera_info(&info).expect("roi");
        assert_eq!((p.cx, p.cy, p.width, p.height), (220.0, 200.0, 200, 100));
        info.k = [0.0; 9];
        assert!(matches!(
            Pinhole::from_camera_info(&info),
            Err(CameraInfoError::Uncalibrated { .. })
        ));
        info.k[0] = f64::NAN;
        assert_eq!(Pinhole::from_camera_info(&info), Err(CameraInfoError::NotFinite));
    }

    #[test]
    fn degenerate_input_is_not_placed() {
        let cam = Pinhole { fx: 100.0, fy: 100.0, cx: 64.0, cy: 64.0, width: 128, height: 128 };
        let b = [10.0, 10.0, 50.0, 60.0];
        assert_eq!(place(&[], &IDENTITY, true, b, &cam, Distance::Size(1.0)), None);
        assert_eq!(place(&[[0.0; 3]; 4], &IDENTITY, true, b, &cam, Distance::Size(1.0)), None);
        let unit = [[-0.5, -0.5, 0.0], [0.5, 0.5, 0.1]];
        assert_eq!(
            place(&unit, &IDENTITY, true, [5.0, 5.0, 5.0, 9.0], &cam, Distance::Size(1.0)),
            None
        );
        assert_eq!(place(&unit, &IDENTITY, true, b, &cam, Distance::Size(0.0)), None);
        assert_eq!(place(&unit, &IDENTITY, true, b, &cam, Distance::Depth(f64::NAN)), None);
        assert_eq!(median_depth(&[0.0; 16], 4, 4, [0.0, 0.0, 4.0, 4.0]), None);
        assert_eq!(median_depth(&[2.0; 16], 4, 4, [0.0, 0.0, 4.0, 4.0]), Some(2.0));
    }
}
