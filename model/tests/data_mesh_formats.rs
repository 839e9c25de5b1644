//! STL, PLY and glTF meshes read against files another implementation wrote (PyPI trimesh:
//! `tests/fixtures/meshes/make.py`): the same triangles, winding included, as the OBJ it wrote
//! of the same shape (for glTF, of the same scene with its node transforms applied); and the
//! folder source reading them.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

use densepcr_model::data::meshfile::{load_gltf, load_ply, load_stl};
use densepcr_model::data::mesh::TriMesh;
use densepcr_model::data::obj::{DirReader, load_obj};
use densepcr_model::data::{FolderSource, MeshSource};

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/meshes")
}

fn read(name: &str) -> Vec<u8> {
    std::fs::read(fixtures().join(name)).unwrap()
}

/// Asserts that two meshes hold the same triangles, each with the same winding, whatever their
/// vertex numbering and face order (corners within 1e-5: glTF node transforms are applied in
/// f32 by us and in f64 by trimesh).
fn assert_same_triangles(got: &TriMesh, want: &TriMesh, what: &str) {
    let tri = |m: &TriMesh, f: &densepcr_model::data::Face| f.v.map(|i| m.positions[i as usize]);
    let close = |a: [f32; 3], b: [f32; 3]| (0..3).all(|k| (a[k] - b[k]).abs() < 1e-5);
    assert_eq!(got.faces.len(), want.faces.len(), "{what}: triangle count");
    let mut used = vec![false; got.faces.len()];
    for f in &want.faces {
        let w = tri(want, f);
        let hit = got.faces.iter().enumerate().position(|(j, g)| {
            let g = tri(got, g);
            !used[j] && (0..3).any(|r| (0..3).all(|k| close(g[(k + r) % 3], w[k])))
        });
        let j = hit.unwrap_or_else(|| panic!("{what}: no triangle {w:?} (same winding)"));
        used[j] = true;
    }
}

fn reference() -> TriMesh {
    let mut w = Vec::new();
    load_obj(&mut DirReader::new(&fixtures()), "shape.obj", &mut w).unwrap()
}

#[test]
fn stl_and_ply_from_trimesh_hold_the_obj_triangles() {
    let want = reference();
    assert_eq!(want.faces.len(), 16);
    let area = want.area();
    assert!((area - 10.172604).abs() < 1e-5, "trimesh's area of the shape: {area}");
    for (name, mesh) in [
        ("shape-binary.stl", load_stl(&read("shape-binary.stl"), "shape-binary.stl").unwrap()),
        ("shape-ascii.stl", load_stl(&read("shape-ascii.stl"), "shape-ascii.stl").unwrap()),
        ("shape-binary.ply", load_ply(&read("shape-binary.ply"), "shape-binary.ply").unwrap()),
        ("shape-ascii.ply", load_ply(&read("shape-ascii.ply"), "shape-ascii.ply").unwrap()),
    ] {
        assert_same_triangles(&mesh, &want, name);
        assert!((mesh.area() - area).abs() < 1e-6, "{name}");
        // Shared vertices: STL stores each triangle's corners; stl_io merges equal ones.
        assert_eq!(mesh.positions.len(), 12, "{name}");
    }
}

#[test]
fn ply_polygons_are_fanned_and_any_numeric_type_is_read() {
    let ply = "ply\nformat ascii 1.0\nelement vertex 5\nproperty double x\nproperty double y\nproperty double z\n\
property uchar red\nelement face 2\nproperty list uchar ushort vertex_indices\nend_header\n\
0 0 0 1\n1 0 0 2\n1 1 0 3\n0 1 0 4\n0.5 0.5 1 5\n4 0 1 2 3\n3 0 1 4\n";
    let m = load_ply(ply.as_bytes(), "quad.ply").unwrap();
    let faces: Vec<[u32; 3]> = m.faces.iter().map(|f| f.v).collect();
    assert_eq!(faces, [[0, 1, 2], [0, 2, 3], [0, 1, 4]]);
    assert_eq!(m.positions[4], [0.5, 0.5, 1.0]);
}

#[test]
fn broken_stl_and_ply_are_refused_with_the_path_and_the_reason() {
    let err = |e: densepcr_model::data::DataError| e.to_string();
    // A point cloud PLY: vertices, no faces.
    let cloud = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n";
    let e = err(load_ply(cloud.as_bytes(), "scan.ply").unwrap_err());
    assert!(e.contains("scan.ply") && e.contains("no `face` element"), "{e}");
    // A face pointing past the vertices.
    let dangling = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n";
    let e = err(load_ply(dangling.as_bytes(), "d.ply").unwrap_err());
    assert!(e.contains("d.ply") && e.contains("missing vertex"), "{e}");
    assert!(err(load_ply(b"not a ply", "x.ply").unwrap_err()).contains("x.ply: PLY"));
    // A binary STL whose header claims 50 million triangles: refused before anything is reserved.
    let mut stl = read("shape-binary.stl");
    stl[80..84].copy_from_slice(&50_000_000u32.to_le_bytes());
    let e = err(load_stl(&stl, "big.stl").unwrap_err());
    assert!(e.contains("big.stl") && e.contains("claims 50000000 triangles"), "{e}");
    // Cut mid-triangle.
    let stl = read("shape-binary.stl");
    assert!(load_stl(&stl[..stl.len() - 10], "cut.stl").is_err());
}

#[test]
fn a_folder_of_stl_and_ply_meshes_is_a_source() {
    let d = std::env::temp_dir().join(format!("densepcr-meshfmt-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(d.join("boxes")).unwrap();
    std::fs::create_dir_all(d.join("scans")).unwrap();
    let copy = |from: &str, to: &Path| std::fs::copy(fixtures().join(from), d.join(to)).unwrap();
    copy("shape-binary.stl", Path::new("boxes/a.STL"));
    copy("shape-ascii.ply", Path::new("scans/b.ply"));
    copy("shape.obj", Path::new("c.obj"));
    copy("shape.glb", Path::new("boxes/d.glb"));
    let src = FolderSource::open(&d).unwrap();
    let got: Vec<(&str, &str)> = src.models().iter().map(|m| (m.id.as_str(), m.category.as_str())).collect();
    assert_eq!(
        got,
        [("boxes/a.STL", "boxes"), ("boxes/d.glb", "boxes"), ("c.obj", "uncategorized"), ("scans/b.ply", "scans")]
    );
    assert!(src.listing_warnings().is_empty());
    let want = reference();
    for i in 0..4 {
        let m = src.load(i).unwrap();
        assert_same_triangles(&m.mesh, &want, &src.models()[i].id);
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn gltf_scenes_are_placed_by_their_node_transforms() {
    let mut w = Vec::new();
    let glb = load_gltf(&fixtures().join("shape.glb"), "shape.glb", &mut w).unwrap();
    assert_same_triangles(&glb, &reference(), "shape.glb");
    let gltf = load_gltf(&fixtures().join("scene-gltf/model.gltf"), "model.gltf", &mut w).unwrap();
    let mut flat = Vec::new();
    let want = load_obj(&mut DirReader::new(&fixtures()), "scene.obj", &mut flat).unwrap();
    assert_same_triangles(&gltf, &want, "scene-gltf/model.gltf");
    assert!((gltf.area() - want.area()).abs() < 1e-4);
    assert!(w.is_empty(), "{w:?}");
    // A buffer that is not there: the path and glTF's reason.
    let d = std::env::temp_dir().join(format!("densepcr-gltf-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    std::fs::copy(fixtures().join("scene-gltf/model.gltf"), d.join("m.gltf")).unwrap();
    let e = load_gltf(&d.join("m.gltf"), "m.gltf", &mut w).unwrap_err().to_string();
    assert!(e.starts_with("m.gltf: glTF:"), "{e}");
    let _ = std::fs::remove_dir_all(&d);
}

/// The colour a face shows: its material's texture at the face's texture-coordinate centroid
/// (every corner of these fixtures' faces sits on one texel's centre), else its diffuse colour.
fn face_colours(m: &TriMesh) -> Vec<[u8; 3]> {
    m.faces
        .iter()
        .map(|f| {
            let mat = m.material_of(f);
            let c = match (mat.texture.as_deref(), f.uv) {
                (Some(t), Some(uv)) => t.sample((uv[0][0] + uv[1][0] + uv[2][0]) / 3.0, (uv[0][1] + uv[1][1] + uv[2][1]) / 3.0),
                _ => mat.diffuse,
            };
            c.map(|x| (x * 255.0).round() as u8)
        })
        .collect()
}

#[test]
fn gltf_base_colour_textures_are_read_as_the_obj_of_the_same_mesh() {
    let mut w = Vec::new();
    let glb = load_gltf(&fixtures().join("textured.glb"), "textured.glb", &mut w).unwrap();
    let obj = load_obj(&mut DirReader::new(&fixtures().join("textured")), "textured.obj", &mut w).unwrap();
    assert!(w.is_empty(), "{w:?}");
    assert_same_triangles(&glb, &obj, "textured.glb");
    // Red, yellow, green: texels (0, 0), (1, 1), (1, 0) of the 2 × 2 image (make.py), so the
    // v flip between glTF (v = 0 at the top) and OBJ (at the bottom) is right.
    let want = vec![[255, 0, 0], [255, 255, 0], [0, 255, 0]];
    assert_eq!(face_colours(&obj), want, "OBJ");
    assert_eq!(face_colours(&glb), want, "GLB");
}
