//! The software renderer: coverage of the random cameras, white background, Lambertian colour
//! = MTL colour × shading, textures, opacity, determinism.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::Arc;

use densepcr_model::data::cache::{BuildParams, process_mesh};
use densepcr_model::data::camera::{Camera, fit_camera};
use densepcr_model::data::procedural::{box_mesh, procedural_model};
use densepcr_model::data::render::{
    Background, Light, RenderOptions, render_mesh, render_points_preview,
};
use densepcr_model::data::{Face, Texture, TriMesh};

const WHITE: [u8; 3] = [255, 255, 255];

fn non_white_bbox(img: &image::RgbImage) -> Option<[u32; 4]> {
    let mut b: Option<[u32; 4]> = None;
    for (x, y, p) in img.enumerate_pixels() {
        if p.0 != WHITE {
            b = Some(match b {
                None => [x, y, x, y],
                Some(q) => [q[0].min(x), q[1].min(y), q[2].max(x), q[3].max(y)],
            });
        }
    }
    b
}

fn normalised(mut m: TriMesh) -> TriMesh {
    m.normalize("test").unwrap();
    m
}

#[test]
fn random_views_cover_40_to_95_percent_on_white() {
    let mesh = box_mesh([0.0; 3], [0.6, 1.0, 0.8], [0.7, 0.3, 0.2]);
    let params =
        BuildParams { views: 12, points: 512, surface_samples: 2000, ..BuildParams::default() };
    let out = process_mesh("box-coverage", mesh, &params).unwrap();
    let verts = out.mesh.used_vertices();
    for (img, rec) in out.views.iter().zip(&out.records) {
        let cam = rec.camera.as_ref().unwrap();
        assert_eq!(img.dimensions(), (128, 128));
        assert!(
            (0.0..360.0).contains(&cam.azimuth_deg) && (0.0..=45.0).contains(&cam.elevation_deg)
        );
        assert!(
            (0.40 - 1e-9..=0.95 + 1e-9).contains(&cam.coverage),
            "camera coverage {}",
            cam.coverage
        );
        let b = non_white_bbox(img).expect("the box is visible");
        let side = ((b[2] - b[0] + 1).max(b[3] - b[1] + 1)) as f64 / 128.0;
        assert!((0.39..=0.96).contains(&side), "view {}: rendered extent {side}", rec.index);
        assert!(
            (side - cam.coverage).abs() <= 2.5 / 128.0,
            "rendered {side} vs camera {}",
            cam.coverage
        );
        // Outside the projected vertex bbox (+1.5 px) every pixel is pure white.
        let pb = cam.projected_bbox(&verts).unwrap();
        for (x, y, p) in img.enumerate_pixels() {
            let (cx, cy) = (x as f64 + 0.5, y as f64 + 0.5);
            if cx < pb[0] - 1.5 || cx > pb[2] + 1.5 || cy < pb[1] - 1.5 || cy > pb[3] + 1.5 {
                assert_eq!(p.0, WHITE, "view {} pixel ({x},{y})", rec.index);
            }
        }
        // Inside the object's bbox the JSON camera matrices agree with the pixels.
        assert!(pb[0] >= 0.0 && pb[1] >= 0.0 && pb[2] <= 128.0 && pb[3] <= 128.0);
    }
}

fn front_camera(mesh: &TriMesh) -> Camera {
    fit_camera(&mesh.used_vertices(), 0.0, 0.0, 30.0, 128, 128, 0.6)
}

fn unit(v: [f32; 3]) -> [f32; 3] {
    let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    v.map(|x| x / l)
}

fn expect(kd: [f32; 3], shade: f32) -> [u8; 3] {
    kd.map(|c| ((c * shade).clamp(0.0, 1.0) * 255.0).round() as u8)
}

fn close(a: [u8; 3], b: [u8; 3], tol: i32) -> bool {
    a.iter().zip(&b).all(|(x, y)| (*x as i32 - *y as i32).abs() <= tol)
}

#[test]
fn lambertian_colour_is_mtl_colour_times_shading() {
    let kd = [0.8, 0.4, 0.2];
    let mesh = normalised(box_mesh([0.0; 3], [1.0, 1.0, 1.0], kd));
    let cam = front_camera(&mesh);
    let l = unit([0.3, 0.5, 0.8]);
    let light = Light { direction: l, intensity: 0.7, ambient: 0.2 };
    let img =
        render_mesh(&mesh, &cam, &light, &Background::White, &RenderOptions { supersample: 4 });
    // Seen head-on from +z only the front face (normal +z) is visible.
    let want = expect(kd, 0.2 + 0.7 * l[2]);
    for (x, y) in [(64, 64), (50, 60), (75, 70)] {
        let got = img.get_pixel(x, y).0;
        assert!(close(got, want, 1), "pixel ({x},{y}) {got:?} vs {want:?}");
    }
    assert_eq!(img.get_pixel(2, 2).0, WHITE);
    // A light from behind leaves the ambient term only.
    let back = Light { direction: [0.0, 0.0, -1.0], intensity: 0.9, ambient: 0.3 };
    let img =
        render_mesh(&mesh, &cam, &back, &Background::White, &RenderOptions { supersample: 2 });
    assert!(close(img.get_pixel(64, 64).0, expect(kd, 0.3), 1));
    // Two-sided: the same with the winding flipped.
    let mut flipped = mesh.clone();
    for f in &mut flipped.faces {
        f.v.swap(1, 2);
    }
    let img2 =
        render_mesh(&flipped, &cam, &back, &Background::White, &RenderOptions { supersample: 2 });
    assert_eq!(img.as_raw(), img2.as_raw());
}

#[test]
fn textures_replace_kd_and_opacity_blends() {
    let mut mesh = normalised(box_mesh([0.0; 3], [1.0, 1.0, 1.0], [0.1, 0.1, 0.1]));
    let tex = Texture { width: 2, height: 2, rgb: [20u8, 128, 240].repeat(4) };
    mesh.materials[0].texture = Some(Arc::new(tex));
    for f in &mut mesh.faces {
        *f = Face { uv: Some([[0.1, 0.1], [0.9, 0.1], [0.9, 0.9]]), ..*f };
    }
    let cam = front_camera(&mesh);
    let light = Light { direction: [0.0, 0.0, 1.0], intensity: 0.5, ambient: 0.25 };
    let img = render_mesh(&mesh, &cam, &light, &Background::White, &RenderOptions::default());
    let want = expect([20.0 / 255.0, 128.0 / 255.0, 240.0 / 255.0], 0.75);
    assert!(close(img.get_pixel(64, 64).0, want, 1), "{:?} vs {want:?}", img.get_pixel(64, 64).0);

    // Black at opacity 0.5, front and back faces over white: 255 · 0.5 · 0.5.
    let mut glass = normalised(box_mesh([0.0; 3], [1.0, 1.0, 1.0], [0.0, 0.0, 0.0]));
    glass.materials[0].alpha = 0.5;
    let img = render_mesh(&glass, &cam, &light, &Background::White, &RenderOptions::default());
    assert!(close(img.get_pixel(64, 64).0, [64, 64, 64], 1), "{:?}", img.get_pixel(64, 64).0);
}

#[test]
fn views_are_deterministic_for_a_seed() {
    let (info, mesh) = procedural_model(0, 5);
    let params = BuildParams {
        views: 3,
        points: 256,
        surface_samples: 2000,
        supersample: 2,
        ..BuildParams::default()
    };
    let a = process_mesh(&info.id, mesh.clone(), &params).unwrap();
    let b = process_mesh(&info.id, mesh.clone(), &params).unwrap();
    for (x, y) in a.views.iter().zip(&b.views) {
        assert_eq!(x.as_raw(), y.as_raw());
    }
    assert_eq!(a.records, b.records);
    let c = process_mesh(&info.id, mesh, &BuildParams { seed: 1, ..params }).unwrap();
    assert_ne!(a.records[0].camera, c.records[0].camera);
    assert_ne!(a.views[0].as_raw(), c.views[0].as_raw());
}

#[test]
fn random_backgrounds_fill_the_corners() {
    let mesh = box_mesh([0.0; 3], [1.0, 1.0, 1.0], [0.5, 0.5, 0.5]);
    let params = BuildParams {
        views: 4,
        points: 256,
        surface_samples: 2000,
        supersample: 2,
        random_background: true,
        ..BuildParams::default()
    };
    let out = process_mesh("bg", mesh, &params).unwrap();
    for (img, rec) in out.views.iter().zip(&out.records) {
        let corner = img.get_pixel(0, 0).0;
        match rec.background {
            Background::Solid { rgb } => assert_eq!(corner, rgb),
            Background::Gradient { top, bottom } => {
                let t = 0.5 / 128.0f32;
                let want: [u8; 3] = std::array::from_fn(|k| {
                    ((top[k] as f32 + (bottom[k] as f32 - top[k] as f32) * t).round()) as u8
                });
                assert!(close(corner, want, 1), "{corner:?} vs {want:?}");
            }
            Background::White => panic!("random background expected"),
        }
    }
}

#[test]
fn point_preview_draws_points() {
    let (info, mesh) = procedural_model(0, 6);
    let params = BuildParams {
        views: 1,
        points: 1024,
        surface_samples: 4000,
        supersample: 1,
        ..BuildParams::default()
    };
    let out = process_mesh(&info.id, mesh, &params).unwrap();
    let img = render_points_preview(
        &out.points,
        out.records[0].camera.as_ref().unwrap(),
        1.0,
        &Background::White,
        &RenderOptions::default(),
    );
    let n = img.pixels().filter(|p| p.0 != WHITE).count();
    assert!(n > 200, "{n} points drawn");
}

/// The viewer-centred target (`Camera::rotate_to_camera`, what `residual-viewer` trains on) is
/// the object as the render shows it: moved by the camera's translation and projected with its
/// intrinsics, the rotated surface points cover the rendered object's pixels (IoU of the boxes
/// ≥ 0.9), and the rotation keeps every distance.
#[test]
fn viewer_centred_targets_project_onto_the_render() {
    let mesh = box_mesh([0.0; 3], [0.3, 1.0, 0.6], [0.2, 0.5, 0.7]);
    let params =
        BuildParams { views: 6, points: 2048, surface_samples: 4000, ..BuildParams::default() };
    let out = process_mesh("box-viewer", mesh, &params).unwrap();
    for (img, rec) in out.views.iter().zip(&out.records) {
        let cam = rec.camera.as_ref().unwrap();
        let mut pts = out.points.clone();
        cam.rotate_to_camera(&mut pts);
        for (a, b) in [(0, 1), (5, 900), (17, 2047)] {
            let d = |p: &[[f32; 3]]| {
                ((p[a][0] - p[b][0]).powi(2)
                    + (p[a][1] - p[b][1]).powi(2)
                    + (p[a][2] - p[b][2]).powi(2))
                .sqrt()
            };
            assert!((d(&pts) - d(&out.points)).abs() < 1e-5);
        }
        let t = [cam.world_to_camera[0][3], cam.world_to_camera[1][3], cam.world_to_camera[2][3]];
        let k = cam.intrinsics;
        let mut b = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
        for p in &pts {
            let x = [f64::from(p[0]) + t[0], f64::from(p[1]) + t[1], f64::from(p[2]) + t[2]];
            let (u, v) = (k[0][0] * x[0] / x[2] + k[0][2], k[1][1] * x[1] / x[2] + k[1][2]);
            b = [b[0].min(u), b[1].min(v), b[2].max(u), b[3].max(v)];
        }
        let r = non_white_bbox(img).expect("visible");
        let r = [f64::from(r[0]), f64::from(r[1]), f64::from(r[2] + 1), f64::from(r[3] + 1)];
        let inter =
            (b[2].min(r[2]) - b[0].max(r[0])).max(0.0) * (b[3].min(r[3]) - b[1].max(r[1])).max(0.0);
        let area = |q: [f64; 4]| (q[2] - q[0]) * (q[3] - q[1]);
        let iou = inter / (area(b) + area(r) - inter);
        assert!(iou >= 0.9, "view {}: IoU {iou:.3} (projected {b:?}, rendered {r:?})", rec.index);
    }
}
