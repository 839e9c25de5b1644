//! A folder of meshes as a source (ids, categories, skipped formats), and OBJ quirks met in
//! the real libraries (vertex data after the faces that use it, Latin-1 text).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use densepcr_model::data::obj::{DirReader, load_obj};
use densepcr_model::data::{FolderSource, MeshSource};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("densepcr-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

const TRI: &str = "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl blue\nf 1 2 3\n";

#[test]
fn folder_ids_and_categories() {
    let d = tmp("folder-src");
    std::fs::create_dir_all(d.join("chairs/ikea")).unwrap();
    std::fs::create_dir_all(d.join("tables")).unwrap();
    std::fs::write(d.join("chairs/ikea/a.obj"), TRI).unwrap();
    std::fs::write(d.join("chairs/ikea/m.mtl"), "newmtl blue\nKd 0 0 1\n").unwrap();
    std::fs::write(d.join("tables/t.OBJ"), TRI).unwrap();
    std::fs::write(d.join("top.obj"), TRI).unwrap();
    std::fs::write(d.join("tables/scan.fbx"), "OFF\n").unwrap();
    std::fs::write(d.join("notes.txt"), "x").unwrap();
    let src = FolderSource::open(&d).unwrap();
    let got: Vec<(&str, &str, &str)> = src
        .models()
        .iter()
        .map(|m| (m.id.as_str(), m.category.as_str(), m.name.as_str()))
        .collect();
    assert_eq!(
        got,
        [
            ("chairs/ikea/a.obj", "chairs", "a"),
            ("tables/t.OBJ", "tables", "t"),
            ("top.obj", "uncategorized", "top")
        ]
    );
    let w = src.listing_warnings();
    assert_eq!(w.len(), 1, "{w:?}");
    assert!(w[0].contains("tables/scan.fbx") && w[0].contains("skipped"), "{w:?}");
    let m = src.load(0).unwrap();
    assert_eq!(m.mesh.faces.len(), 1);
    assert_eq!(m.mesh.materials[m.mesh.faces[0].material as usize].diffuse, [0.0, 0.0, 1.0]);
    // No MTL next to it: a warning and the default material, not a failure.
    let t = src.load(1).unwrap();
    assert!(!t.warnings.is_empty());
    assert!(src.cache_name().starts_with("folder-"));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn vertex_data_after_the_faces_and_latin1() {
    let d = tmp("folder-quirks");
    // Object `a` uses vt 5..8, written after it under object `b` (as in Scopia's truck).
    let obj = "# \u{e9}\n\
mtllib m.mtl\n\
o a\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n\
usemtl caf\u{e9}\n\
f 1/5 2/6 3/7 4/8\n\
o b\nv 0 0 1\nv 1 0 1\nv 1 1 1\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n\
f 5/1 6/2 7/3\n";
    let latin1: Vec<u8> = obj.chars().map(|c| c as u32 as u8).collect();
    std::fs::write(d.join("q.obj"), latin1).unwrap();
    std::fs::write(d.join("m.mtl"), b"newmtl caf\xe9\nKd 0.5 0.25 1\n").unwrap();
    let mut warnings = Vec::new();
    let mesh = load_obj(&mut DirReader::new(&d), "q.obj", &mut warnings).unwrap();
    assert_eq!(mesh.faces.len(), 3);
    assert!(mesh.faces.iter().all(|f| f.uv.is_some()));
    assert!(warnings.iter().any(|w| w.contains("defined later")), "{warnings:?}");
    let cafe = mesh.materials.iter().find(|m| m.name == "café").expect("Latin-1 material name");
    assert_eq!(cafe.diffuse, [0.5, 0.25, 1.0]);
    assert_eq!(
        mesh.faces[0].material as usize,
        mesh.materials.iter().position(|m| m.name == "café").unwrap()
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn textures_with_foreign_absolute_paths_are_found_by_file_name() {
    let d = tmp("folder-tex");
    std::fs::write(
        d.join("t.obj"),
        "mtllib t.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl w\nf 1/1 2/2 3/3\n",
    )
    .unwrap();
    std::fs::write(
        d.join("t.mtl"),
        "newmtl w\nKd 0.8 0.8 0.8\nmap_Kd C:\\Documents and Settings\\me\\Desktop\\Wood.png\n",
    )
    .unwrap();
    let img = image::RgbImage::from_pixel(4, 4, image::Rgb([10, 200, 30]));
    img.save(d.join("Wood.png")).unwrap();
    let mut warnings = Vec::new();
    let mesh = load_obj(&mut DirReader::new(&d), "t.obj", &mut warnings).unwrap();
    let tex = mesh.materials[0].texture.as_ref().expect("found by its file name");
    assert_eq!(&tex.rgb[..3], &[10, 200, 30]);
    assert!(warnings.is_empty(), "{warnings:?}");
    let _ = std::fs::remove_dir_all(&d);
}
