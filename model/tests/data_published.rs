//! ShapeNetCore + 3D-R2N2 renderings and Pix3D in their published layouts (docs/model.md §7), on tiny
//! fixtures this test writes in those layouts: listing, categories, orientation per layout,
//! the R2N2 crop, Pix3D's mask–crop–fit framing, the cache built from them, resumed, and read
//! back through the dataset API.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

use densepcr_model::data::cache::{
    BuildOptions, BuildParams, build_cache, read_cameras, read_manifest,
};
use densepcr_model::data::split::model_dir_name;
use densepcr_model::data::{Dataset, Front, MeshSource, Pix3dSource, ShapeNetSource};
use image::{Luma, Rgb, RgbImage, Rgba, RgbaImage};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("densepcr-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn params(views: usize) -> BuildParams {
    BuildParams {
        views,
        points: 1024,
        surface_samples: 4000,
        supersample: 1,
        ..BuildParams::default()
    }
}

/// OBJ text of axis-aligned boxes `(min, max)`.
fn boxes_obj(boxes: &[([f32; 3], [f32; 3])]) -> String {
    let mut s = String::new();
    for (b, (lo, hi)) in boxes.iter().enumerate() {
        for i in 0..8 {
            let p = [0, 1, 2].map(|k| if (i >> k) & 1 == 1 { hi[k] } else { lo[k] });
            s += &format!("v {} {} {}\n", p[0], p[1], p[2]);
        }
        let o = b * 8 + 1;
        for q in
            [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
        {
            s += &format!(
                "f {} {} {}\nf {} {} {}\n",
                o + q[0],
                o + q[1],
                o + q[2],
                o + q[0],
                o + q[2],
                o + q[3]
            );
        }
    }
    s
}

/// A bar along `axis` (sign `dir`) with a knob at its front end: the knob tells which way the
/// model faces once points are made.
fn bar_with_front_knob(axis: usize, dir: f32) -> String {
    let mut lo = [-0.1, -0.1, -0.1];
    let mut hi = [0.1, 0.1, 0.1];
    lo[axis] = -1.0;
    hi[axis] = 1.0;
    let (mut klo, mut khi) = ([-0.3, -0.3, -0.3], [0.3, 0.3, 0.3]);
    klo[axis] = if dir > 0.0 { 0.7 } else { -1.0 };
    khi[axis] = if dir > 0.0 { 1.0 } else { -0.7 };
    boxes_obj(&[(lo, hi), (klo, khi)])
}

fn write(path: &Path, text: &str) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    std::fs::write(path, text).unwrap();
}

/// An R2N2-style 137×137 RGBA rendering: a 4/5-pixel red frame the crop must remove, inside it
/// the left half opaque blue and the right half transparent black.
fn r2n2_png(path: &Path) {
    let img = RgbaImage::from_fn(137, 137, |x, y| {
        if !(4..132).contains(&x) || !(4..132).contains(&y) {
            Rgba([255, 0, 0, 255])
        } else if x < 4 + 64 {
            Rgba([0, 0, 255, 255])
        } else {
            Rgba([0, 0, 0, 0])
        }
    });
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    img.save(path).unwrap();
}

/// ShapeNetCore (v1 and v2 layouts) and ShapeNetRendering in their published layouts.
fn shapenet_fixture(root: &Path) -> (PathBuf, PathBuf) {
    let core = root.join("ShapeNetCore");
    let rend = root.join("ShapeNetRendering");
    // v1: front +x; v2: front -z.
    write(
        &core.join("03001627/v1chair/model.obj"),
        &format!("mtllib model.mtl\nusemtl wood\n{}", bar_with_front_knob(0, 1.0)),
    );
    write(&core.join("03001627/v1chair/model.mtl"), "newmtl wood\nKd 0.6 0.4 0.2\n");
    write(
        &core.join("03001627/v2chair/models/model_normalized.obj"),
        &bar_with_front_knob(2, -1.0),
    );
    std::fs::create_dir_all(core.join("03001627/nomesh")).unwrap();
    write(&core.join("12345678/thing/model.obj"), &bar_with_front_knob(0, 1.0));
    for m in ["03001627/v1chair", "03001627/v2chair", "03001627/nomesh"] {
        let dir = rend.join(m).join("rendering");
        for v in 0..3 {
            r2n2_png(&dir.join(format!("{v:02}.png")));
        }
        write(&dir.join("renderings.txt"), "00.png\n01.png\n02.png\n");
        write(
            &dir.join("rendering_metadata.txt"),
            "290.0 25.5 0 0.8 25\n30.0 10.0 0 0.7 25\n140.0 40.0 0 0.9 25\n",
        );
    }
    (core, rend)
}

fn centroid(points: &[[f32; 3]]) -> [f32; 3] {
    let n = points.len() as f32;
    [0, 1, 2].map(|k| points.iter().map(|p| p[k]).sum::<f32>() / n)
}

fn extent(points: &[[f32; 3]]) -> [f32; 3] {
    [0, 1, 2].map(|k| {
        let (lo, hi) =
            points.iter().fold((f32::MAX, f32::MIN), |(a, b), p| (a.min(p[k]), b.max(p[k])));
        hi - lo
    })
}

#[test]
fn shapenet_layouts_list_orient_and_categorise() {
    let root = tmp("shapenet-list");
    let (core, rend) = shapenet_fixture(&root);
    let s = ShapeNetSource::open(&core, None, None).unwrap();
    let ids: Vec<&str> = s.models().iter().map(|m| m.id.as_str()).collect();
    assert_eq!(
        ids,
        ["shapenet#03001627/v1chair", "shapenet#03001627/v2chair", "shapenet#12345678/thing"]
    );
    assert_eq!(s.models()[0].category, "chair");
    assert_eq!(s.models()[2].category, "12345678", "a synset outside the 13 keeps its id");
    assert!(!s.publishes_views());
    assert_eq!(s.cache_name(), "shapenet");
    assert!(
        s.listing_warnings().iter().any(|w| w.contains("03001627/nomesh")),
        "{:?}",
        s.listing_warnings()
    );
    // Both layouts come out facing +z: the knob at the front end pulls the centroid to +z, and
    // the bar's length lies along z.
    for (i, id) in ids.iter().enumerate().take(2) {
        let mut mesh = s.load(i).unwrap().mesh;
        mesh.normalize("t").unwrap();
        let pts = mesh.used_vertices();
        let (c, e) = (centroid(&pts), extent(&pts));
        assert!(c[2] > 0.1 && c[0].abs() < 1e-4, "{id}: centroid {c:?}");
        assert!(e[2] > 0.99 && e[0] < 0.35, "{id}: extent {e:?}");
    }
    // --front overrides the layout's axis: v1 read as if it faced +z keeps its bar along x.
    let raw = ShapeNetSource::open(&core, None, Some(Front::PosZ)).unwrap();
    let mut mesh = raw.load(0).unwrap().mesh;
    mesh.normalize("t").unwrap();
    assert!(centroid(&mesh.used_vertices())[0] > 0.1);

    // With the renderings only models that have them are listed.
    let r = ShapeNetSource::open(&core, Some(&rend), None).unwrap();
    let ids: Vec<&str> = r.models().iter().map(|m| m.id.as_str()).collect();
    assert_eq!(ids, ["shapenet#03001627/v1chair", "shapenet#03001627/v2chair"]);
    assert!(r.publishes_views());
    assert_eq!(r.cache_name(), "shapenet-r2n2");
    assert!(
        r.listing_warnings().iter().any(|w| w.contains("12345678/thing")),
        "{:?}",
        r.listing_warnings()
    );
    let views = r.published_views(0, 24, 128).unwrap();
    assert_eq!(views.len(), 3);
    assert_eq!(views[1].origin, "03001627/v1chair/rendering/01.png");
    assert_eq!(views[1].source_camera["azimuth_deg"], 30.0);
    assert_eq!(views[2].source_camera["distance_ratio"], 0.9);
    // The crop [4:-5, 4:-5] takes 137 → 128 and removes the red frame entirely.
    let img = &views[0].image;
    assert_eq!(img.dimensions(), (128, 128));
    assert_eq!(img.get_pixel(0, 0).0, [0.0, 0.0, 1.0, 1.0]);
    assert_eq!(img.get_pixel(127, 127).0[3], 0.0);
    assert_eq!(r.published_views(0, 2, 128).unwrap().len(), 2);
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn shapenet_r2n2_cache_builds_resumes_and_reads_back() {
    let root = tmp("shapenet-cache");
    let (core, rend) = shapenet_fixture(&root);
    let src = ShapeNetSource::open(&core, Some(&rend), None).unwrap();
    let out = root.join("cache");
    // Ask for more views than R2N2 published: each model keeps its three.
    let opts = BuildOptions { out_dir: out.clone(), params: params(5), limit: None };
    let report = build_cache(&src, &opts, &|_| {}).unwrap();
    assert_eq!((report.built.len(), report.failed.len()), (2, 0), "{:?}", report.failed);
    let manifest = read_manifest(&out).unwrap();
    assert!(manifest.models.iter().all(|m| m.views == 3 && m.category == "chair"));
    let dir = out.join(model_dir_name("shapenet#03001627/v1chair"));
    let cams = read_cameras(&dir).unwrap();
    assert_eq!(cams.views.len(), 3);
    assert!(cams.views.iter().all(|v| v.camera.is_none() && v.light.is_none()));
    assert_eq!(cams.views[2].origin.as_deref(), Some("03001627/v1chair/rendering/02.png"));
    assert_eq!(cams.views[2].source_camera.as_ref().unwrap()["elevation_deg"], 40.0);
    // The stored view: blue where R2N2's image is opaque, the white background where not.
    let v = image::open(dir.join("views/00.png")).unwrap().to_rgb8();
    assert_eq!(v.dimensions(), (128, 128));
    assert_eq!(v.get_pixel(10, 10).0, [0, 0, 255]);
    assert_eq!(v.get_pixel(120, 10).0, [255, 255, 255]);
    assert!(!dir.join("views/03.png").exists());

    // Resumable: a second build skips both.
    let again = build_cache(&src, &opts, &|_| {}).unwrap();
    assert_eq!((again.built.len(), again.skipped), (0, 2));
    assert_eq!(read_manifest(&out).unwrap().models, manifest.models);

    // Read back: points in the canonical frame, views within what each model has.
    let ds = Dataset::open(&out).unwrap();
    let n_test = ds.test().len();
    let train = ds.train(0.0).unwrap();
    assert_eq!(train.len() + n_test, 2);
    let set_has = |i: usize| -> (Vec<[f32; 3]>, Vec<f32>) {
        if i < train.len() {
            (train.points(i, 1024).unwrap(), train.view(i, 2).unwrap())
        } else {
            let t = ds.test();
            (t.points(i - train.len(), 1024).unwrap(), t.view(i - train.len(), 2).unwrap())
        }
    };
    for i in 0..2 {
        let (pts, view) = set_has(i);
        assert!(centroid(&pts)[2] > 0.1, "faces +z");
        assert_eq!(view.len(), 128 * 128 * 3);
    }
    if !train.is_empty() {
        assert!(train.view(0, 3).is_err(), "view 3 of a model that has three");
        assert!(
            train.camera(0, 0).is_err(),
            "a published view has no camera of this project's convention"
        );
    }

    // Random backgrounds apply to published views too (the alpha is kept until the build).
    let out2 = root.join("cache-bg");
    let opts2 = BuildOptions {
        out_dir: out2.clone(),
        params: BuildParams { random_background: true, ..params(1) },
        limit: None,
    };
    build_cache(&src, &opts2, &|_| {}).unwrap();
    let v =
        image::open(out2.join(model_dir_name("shapenet#03001627/v1chair")).join("views/00.png"))
            .unwrap()
            .to_rgb8();
    assert_eq!(v.get_pixel(10, 10).0, [0, 0, 255]);
    assert_ne!(v.get_pixel(120, 10).0, [255, 255, 255]);
    let _ = std::fs::remove_dir_all(&root);
}

/// A Pix3D-style photograph: red everywhere, a green 20×10 object at bbox [10, 5, 30, 15] that
/// the mask covers.
fn pix3d_photo(root: &Path, img: &str, mask: &str) {
    let photo = RgbImage::from_fn(40, 20, |x, y| {
        if (10..30).contains(&x) && (5..15).contains(&y) {
            Rgb([0, 200, 0])
        } else {
            Rgb([220, 0, 0])
        }
    });
    let m = image::GrayImage::from_fn(40, 20, |x, y| {
        Luma([if (10..30).contains(&x) && (5..15).contains(&y) { 255 } else { 0 }])
    });
    for (p, f) in [(img, true), (mask, false)] {
        let path = root.join(p);
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        if f { photo.save(&path).unwrap() } else { m.save(&path).unwrap() }
    }
}

fn pix3d_fixture(root: &Path) {
    let rec = |img: &str, cat: &str, model: &str, truncated: bool| {
        format!(
            r#"{{"img": "{img}", "mask": "{}", "category": "{cat}", "model": "{model}", "bbox": [10, 5, 30, 15],
               "img_size": [40, 20], "truncated": {truncated}, "occluded": false, "slightly_occluded": false,
               "rot_mat": [[1,0,0],[0,1,0],[0,0,1]], "trans_mat": [0, 0, 2.5], "focal_length": 35.0,
               "cam_position": [0, 0, 2.5], "inplane_rotation": 0.1}}"#,
            img.replace("img/", "mask/").replace(".jpg", ".png")
        )
    };
    let json = format!(
        "[{}, {}, {}, {}, {}]",
        rec("img/chair/0002.jpg", "chair", "model/chair/IKEA_A/model.obj", false),
        rec("img/chair/0001.png", "chair", "model/chair/IKEA_A/model.obj", true),
        rec("img/sofa/0001.png", "sofa", "model/sofa/IKEA_B/model.obj", false),
        rec("img/sofa/0002.png", "sofa", "../outside/model.obj", false),
        r#"{"img": "img/sofa/0003.png", "mask": "mask/sofa/0003.png", "category": "sofa", "model": "model/sofa/IKEA_B/model.obj", "bbox": [5, 5, 5, 9]}"#,
    );
    write(&root.join("pix3d.json"), &json);
    for (img, mask) in [
        ("img/chair/0002.jpg", "mask/chair/0002.png"),
        ("img/chair/0001.png", "mask/chair/0001.png"),
        ("img/sofa/0001.png", "mask/sofa/0001.png"),
    ] {
        pix3d_photo(root, img, mask);
    }
    write(&root.join("model/chair/IKEA_A/model.obj"), &bar_with_front_knob(2, 1.0));
    write(&root.join("model/sofa/IKEA_B/model.obj"), &bar_with_front_knob(0, 1.0));
}

#[test]
fn pix3d_lists_frames_and_builds() {
    let root = tmp("pix3d");
    pix3d_fixture(&root);
    let s = Pix3dSource::open(&root, false, None).unwrap();
    let ids: Vec<&str> = s.models().iter().map(|m| m.id.as_str()).collect();
    assert_eq!(ids, ["pix3d#model/chair/IKEA_A/model.obj", "pix3d#model/sofa/IKEA_B/model.obj"]);
    assert_eq!((s.models()[0].name.as_str(), s.models()[0].category.as_str()), ("IKEA_A", "chair"));
    let w = s.listing_warnings().join("\n");
    assert!(w.contains("1 photographs marked truncated or occluded"), "{w}");
    assert!(w.contains("leaves the dataset folder") && w.contains("no valid bbox"), "{w}");
    // The truncated photograph is left out by default, kept when asked.
    assert_eq!(s.published_views(0, 24, 128).unwrap().len(), 1);
    let all = Pix3dSource::open(&root, true, None).unwrap();
    let views = all.published_views(0, 24, 128).unwrap();
    assert_eq!(
        views.iter().map(|v| v.origin.as_str()).collect::<Vec<_>>(),
        ["img/chair/0001.png", "img/chair/0002.jpg"]
    );
    assert_eq!(views[0].source_camera["focal_length"], 35.0);
    assert_eq!(views[0].source_camera["truncated"], true);

    // Framing: masked, cropped to the 20×10 bbox, longer side 93 of 128 → 93×47 at (17, 40).
    let out = root.join("cache");
    let report = build_cache(
        &s,
        &BuildOptions { out_dir: out.clone(), params: params(24), limit: None },
        &|_| {},
    )
    .unwrap();
    assert_eq!((report.built.len(), report.failed.len()), (2, 0), "{:?}", report.failed);
    let dir = out.join(model_dir_name("pix3d#model/sofa/IKEA_B/model.obj"));
    let v = image::open(dir.join("views/00.png")).unwrap().to_rgb8();
    let greenish = |p: [u8; 3]| p[1] > 150 && p[0] < 60 && p[2] < 60;
    let mut bbox = (u32::MAX, u32::MAX, 0, 0);
    for (x, y, p) in v.enumerate_pixels() {
        assert!(
            !(p.0[0] > 150 && p.0[1] < 100),
            "the unmasked red photo shows at ({x}, {y}): {:?}",
            p.0
        );
        if greenish(p.0) {
            bbox = (bbox.0.min(x), bbox.1.min(y), bbox.2.max(x), bbox.3.max(y));
        }
    }
    assert_eq!(bbox, (17, 40, 109, 86), "the object's placement");
    assert_eq!(v.get_pixel(5, 5).0, [255, 255, 255]);
    let cams = read_cameras(&dir).unwrap();
    assert_eq!(cams.views[0].source_camera.as_ref().unwrap()["rot_mat"][1][1], 1);
    // Pix3D meshes are taken as facing +z: the sofa's bar (front +x in the file) stays along x.
    let mut mesh = s.load(1).unwrap().mesh;
    mesh.normalize("t").unwrap();
    assert!(centroid(&mesh.used_vertices())[0] > 0.1);
    let turned = Pix3dSource::open(&root, false, Some(Front::PosX)).unwrap();
    let mut mesh = turned.load(1).unwrap().mesh;
    mesh.normalize("t").unwrap();
    assert!(centroid(&mesh.used_vertices())[2] > 0.1);
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn missing_or_broken_layouts_are_clear_errors() {
    let root = tmp("published-errors");
    assert!(ShapeNetSource::open(&root.join("nope"), None, None).is_err());
    let (core, _) = shapenet_fixture(&root);
    assert!(ShapeNetSource::open(&core, Some(&root.join("nope")), None).is_err());
    let err = Pix3dSource::open(&root, false, None).err().unwrap().to_string();
    assert!(err.contains("pix3d.json"), "{err}");
    write(&root.join("pix3d.json"), "{ not json");
    let err = Pix3dSource::open(&root, false, None).err().unwrap().to_string();
    assert!(err.contains("pix3d.json"), "{err}");
    let _ = std::fs::remove_dir_all(&root);
}

/// The committed point-cloud fixtures (written by NumPy: `fixtures/pointclouds/make.py`).
fn pcl_fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/pointclouds")
}

#[test]
fn published_point_clouds_with_renderings_build_without_meshes() {
    let root = tmp("shapenet-pcl");
    let pcl = pcl_fixture();
    let rend = root.join("ShapeNetRendering");
    for m in ["pclchair", "f8chair", "bechair", "badshape", "nopcl"] {
        let dir = rend.join("03001627").join(m).join("rendering");
        for v in 0..2 {
            r2n2_png(&dir.join(format!("{v:02}.png")));
        }
        write(&dir.join("renderings.txt"), "00.png\n01.png\n");
    }
    let src = ShapeNetSource::open_point_clouds(&pcl, &rend, None).unwrap();
    let ids: Vec<&str> = src.models().iter().map(|m| m.id.as_str()).collect();
    assert_eq!(
        ids,
        [
            "shapenet#03001627/badshape",
            "shapenet#03001627/bechair",
            "shapenet#03001627/f8chair",
            "shapenet#03001627/pclchair"
        ]
    );
    assert!(src.publishes_points() && src.publishes_views());
    assert_eq!(src.cache_name(), "shapenet-pcl-r2n2");
    let w = src.listing_warnings().join("\n");
    assert!(w.contains("no pointcloud_16k.npy") && w.contains("03001627/nopcl"), "{w}");
    assert!(w.contains("no 3D-R2N2 renderings") && w.contains("03001627/norender"), "{w}");
    assert!(src.load(3).is_err(), "a published cloud has no mesh");
    assert!(src.models()[3].origin.ends_with("03001627/pclchair/pointcloud_16k.npy"));

    // The reader: float32 C order, float64 Fortran order and big-endian float32 of one cloud
    // read alike, turned from v1's front (+x) to +z: (x, y, z) → (-z, y, x).
    let raw = src.published_points(3).unwrap().points;
    assert_eq!(raw.len(), 300);
    for i in [1, 2] {
        assert_eq!(src.published_points(i).unwrap().points, raw, "{}", ids[i]);
    }
    let unturned = ShapeNetSource::open_point_clouds(&pcl, &rend, Some(Front::PosZ)).unwrap();
    let file = unturned.published_points(3).unwrap().points;
    for (p, q) in raw.iter().zip(&file) {
        assert_eq!(*p, [-q[2], q[1], q[0]]);
    }
    let err = src.published_points(0).unwrap_err().to_string();
    assert!(err.contains("badshape") && err.contains("expected (N, 3)"), "{err}");

    // The cache: points are the normalised cloud in FPS order, identical for the three copies;
    // the views are the renderings.
    let out = root.join("cache");
    let opts = BuildOptions {
        out_dir: out.clone(),
        params: BuildParams { points: 256, ..params(24) },
        limit: None,
    };
    let report = build_cache(&src, &opts, &|_| {}).unwrap();
    assert_eq!(report.built.len(), 3, "{:?}", report.failed);
    assert_eq!(report.failed.len(), 1);
    assert!(report.failed[0].id.ends_with("badshape"));
    let ds = Dataset::open(&out).unwrap();
    let all: Vec<(String, Vec<[f32; 3]>)> = {
        let train = ds.train(0.0).unwrap();
        let test = ds.test();
        let mut v: Vec<(String, Vec<[f32; 3]>)> = (0..train.len())
            .map(|i| (train.items()[i].id().to_owned(), train.points(i, 256).unwrap()))
            .chain(
                (0..test.len())
                    .map(|i| (test.items()[i].id().to_owned(), test.points(i, 256).unwrap())),
            )
            .collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    };
    assert_eq!(all.len(), 3);
    let pts = &all[0].1;
    assert!(all.iter().all(|(_, p)| p == pts), "the three storage layouts give one cloud");
    // Normalised like a mesh: the cloud's bbox centred, longest side 1 (z, the bar); the FPS
    // points keep the extremes and the knob's pull towards +z.
    let e = extent(pts);
    assert!(e[2] > 0.97 && e[2] <= 1.0 + 1e-6 && e[0] < 0.7, "extent {e:?}");
    assert!(centroid(pts)[2] > 0.05, "faces +z: {:?}", centroid(pts));
    // Each stored point is a published point, moved by the recorded normalisation.
    let meta = densepcr_model::data::cache::read_meta(
        &out.join(model_dir_name("shapenet#03001627/pclchair")),
    )
    .unwrap();
    assert_eq!((meta.num_vertices, meta.num_faces), (0, 0));
    let (c, s) = (meta.normalization_center, meta.normalization_scale);
    for p in pts.iter().take(32) {
        let hit = raw.iter().any(|q| (0..3).all(|k| ((q[k] - c[k]) * s - p[k]).abs() < 1e-6));
        assert!(hit, "{p:?} is not a published point");
    }
    // Nested FPS: the first point is the file's first; each next one is the farthest from
    // those before it (checked against a brute-force FPS of the normalised cloud).
    let norm: Vec<[f32; 3]> = raw.iter().map(|q| [0, 1, 2].map(|k| (q[k] - c[k]) * s)).collect();
    let d2 = |a: &[f32; 3], b: &[f32; 3]| (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f32>();
    let mut chosen = vec![norm[0]];
    let mut near: Vec<f32> = norm.iter().map(|q| d2(q, &norm[0])).collect();
    while chosen.len() < 64 {
        let (i, _) =
            near.iter().enumerate().fold((0, -1.0), |b, (i, &d)| if d > b.1 { (i, d) } else { b });
        chosen.push(norm[i]);
        for (j, q) in norm.iter().enumerate() {
            near[j] = near[j].min(d2(q, &norm[i]));
        }
    }
    for (k, (a, b)) in chosen.iter().zip(pts).enumerate() {
        assert!(d2(a, b) < 1e-10, "FPS point {k}: {a:?} vs {b:?}");
    }
    let cams = read_cameras(&out.join(model_dir_name("shapenet#03001627/pclchair"))).unwrap();
    assert_eq!(cams.views.len(), 2);
    assert_eq!(cams.views[1].origin.as_deref(), Some("03001627/pclchair/rendering/01.png"));
    // Resumable, and asking for more points than a cloud has fails that model with a reason.
    let again = build_cache(&src, &opts, &|_| {}).unwrap();
    assert_eq!((again.built.len(), again.skipped), (0, 3));
    let many = BuildOptions {
        out_dir: root.join("many"),
        params: BuildParams { points: 1024, ..params(2) },
        limit: None,
    };
    let r = build_cache(&src, &many, &|_| {}).unwrap();
    assert_eq!(r.built.len(), 0);
    assert!(
        r.failed.iter().any(|f| f.error.contains("300 points, fewer than the 1024")),
        "{:?}",
        r.failed
    );
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn npy_point_files_that_are_not_clouds_are_refused() {
    use densepcr_model::data::npy::read_npy_points;
    let bad = pcl_fixture().join("bad");
    let err = read_npy_points(&bad.join("ints.npy")).unwrap_err().to_string();
    assert!(err.contains("expected float32 or float64"), "{err}");
    let err = read_npy_points(&bad.join("nan.npy")).unwrap_err().to_string();
    assert!(err.contains("point 2 is not finite"), "{err}");
    // Truncated: the header's claim is checked against the file's size.
    let root = tmp("npy-cut");
    let bytes = std::fs::read(pcl_fixture().join("03001627/pclchair/pointcloud_16k.npy")).unwrap();
    let cut = root.join("cut.npy");
    std::fs::write(&cut, &bytes[..bytes.len() - 100]).unwrap();
    let err = read_npy_points(&cut).unwrap_err().to_string();
    assert!(
        err.contains("the header claims 300 points of 12 bytes, the file holds 3500 bytes of data"),
        "{err}"
    );
    std::fs::write(&cut, b"not a numpy file at all").unwrap();
    assert!(read_npy_points(&cut).is_err());
    assert!(read_npy_points(&root.join("missing.npy")).is_err());
    let _ = std::fs::remove_dir_all(&root);
}
