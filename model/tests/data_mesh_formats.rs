//! STL, PLY, OFF and glTF meshes read against files another implementation wrote (PyPI trimesh:
//! `tests/fixtures/meshes/make.py`): the same triangles, winding included, as the OBJ it wrote
//! of the same shape (for glTF, of the same scene with its node transforms applied), PLY colours
//! as trimesh wrote them; and the folder source reading them.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

use densepcr_model::data::mesh::TriMesh;
use densepcr_model::data::meshfile::{load_gltf, load_off, load_ply, load_stl};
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
        ("shape.off", load_off(&read("shape.off"), "shape.off").unwrap()),
        (
            "shape-vertex-colours.ply",
            load_ply(&read("shape-vertex-colours.ply"), "shape-vertex-colours.ply").unwrap(),
        ),
        (
            "shape-face-colours.ply",
            load_ply(&read("shape-face-colours.ply"), "shape-face-colours.ply").unwrap(),
        ),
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

/// A colour as the readers keep it: 5 bits a channel.
fn quantised(rgb: [u8; 3]) -> [f32; 3] {
    rgb.map(|c| (f32::from(c) / 255.0 * 31.0).round() / 31.0)
}

fn assert_colour(got: [f32; 3], want: [f32; 3], what: &str) {
    assert!((0..3).all(|k| (got[k] - want[k]).abs() < 1e-6), "{what}: {got:?}, want {want:?}");
}

#[test]
fn ply_vertex_and_face_colours_become_face_materials() {
    // Vertex colours (make.py: the box's 8 vertices orange, the tetrahedron's 4 teal): each
    // face takes the mean of its corners, which here all share one colour.
    let m = load_ply(&read("shape-vertex-colours.ply"), "v.ply").unwrap();
    assert_eq!(m.materials.len(), 2, "{:?}", m.materials);
    for (i, f) in m.faces.iter().enumerate() {
        let want = if f.v.iter().all(|&v| v < 8) { [255, 128, 0] } else { [0, 128, 128] };
        assert_colour(m.material_of(f).diffuse, quantised(want), &format!("face {i}"));
    }
    // Face colours: face i is (16 i, 255 - 16 i, 128); every file face is one triangle.
    let m = load_ply(&read("shape-face-colours.ply"), "f.ply").unwrap();
    assert_eq!(m.faces.len(), 16);
    assert_eq!(m.materials.len(), 16);
    for (i, f) in m.faces.iter().enumerate() {
        assert_colour(
            m.material_of(f).diffuse,
            quantised([16 * i as u8, 255 - 16 * i as u8, 128]),
            &format!("face {i}"),
        );
    }
    // Mixed: a face colour wins over its vertices'; a face whose corners lack colours and
    // which has none of its own gets the default grey.
    let ply = "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n\
property float red\nproperty float green\nproperty float blue\nelement face 2\nproperty list uchar int vertex_indices\n\
property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n\
0 0 0 0 0 1\n1 0 0 0 0 1\n0 1 0 0 0 1\n0 0 1 0 0 1\n3 0 1 2 255 0 0\n3 0 1 3 0 255 0\n";
    let m = load_ply(ply.as_bytes(), "mixed.ply").unwrap();
    assert_colour(m.material_of(&m.faces[0]).diffuse, [1.0, 0.0, 0.0], "face colour");
    assert_colour(m.material_of(&m.faces[1]).diffuse, [0.0, 1.0, 0.0], "face colour");
}

#[test]
fn off_headers_polygons_and_colours() {
    let want = reference();
    let off = String::from_utf8(read("shape.off")).unwrap();
    assert!(off.starts_with("OFF\n12 16 0\n"), "{}", &off[..20]);
    // ModelNet's fused first line, counts on the header's line, comments and blank lines,
    // COFF without colours: the same mesh.
    for (name, text) in [
        ("fused", off.replacen("OFF\n12 16 0\n", "OFF12 16 0\n", 1)),
        ("same line", off.replacen("OFF\n12 16 0\n", "OFF 12 16\n", 1)),
        (
            "comments",
            format!("# made by trimesh\n\n{}", off.replacen("OFF\n", "OFF # header\n\n", 1)),
        ),
        ("coff", off.replacen("OFF\n", "COFF\n", 1)),
    ] {
        let m = load_off(text.as_bytes(), name).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_same_triangles(&m, &want, name);
        assert!(m.materials.is_empty(), "{name}: no colours, no materials");
    }
    // The Princeton Shape Benchmark's example: a cube of quads with RGBA float face colours.
    let cube = "OFF\n# cube.off\n8 6 12\n 1.632993 0.000000 1.154701\n 0.000000 1.632993 1.154701\n\
-1.632993 0.000000 1.154701\n 0.000000 -1.632993 1.154701\n 1.632993 0.000000 -1.154701\n\
 0.000000 1.632993 -1.154701\n-1.632993 0.000000 -1.154701\n 0.000000 -1.632993 -1.154701\n\
4 0 1 2 3 1.000 0.000 0.000 0.75\n4 7 4 0 3 0.300 0.400 0.000 0.75\n4 4 5 1 0 0.200 0.500 0.100 0.75\n\
4 5 6 2 1 0.100 0.600 0.200 0.75\n4 3 2 6 7 0.000 0.700 0.300 0.75\n4 6 5 4 7 0.000 1.000 0.000 0.75\n";
    let m = load_off(cube.as_bytes(), "cube.off").unwrap();
    assert_eq!(m.faces.len(), 12, "six quads fanned");
    assert_eq!(m.faces[0].v, [0, 1, 2]);
    assert_eq!(m.faces[1].v, [0, 2, 3]);
    let q = |c: f32| (c * 31.0).round() / 31.0;
    let want_colours = [
        [1.0, 0.0, 0.0],
        [0.3, 0.4, 0.0],
        [0.2, 0.5, 0.1],
        [0.1, 0.6, 0.2],
        [0.0, 0.7, 0.3],
        [0.0, 1.0, 0.0],
    ];
    for (i, f) in m.faces.iter().enumerate() {
        let w: [f32; 3] = want_colours[i / 2];
        assert_colour(m.material_of(f).diffuse, w.map(q), &format!("cube triangle {i}"));
    }
    let area = m.area();
    // Side 2 · 1.632993 / √2 = 2.309401: six faces of 16 / 3.
    assert!((area - 32.0).abs() < 1e-3, "a cube of side 2.3094: {area}");
    // Integer face colours, and COFF vertex colours averaged over a face's corners.
    let tri = "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2 0 0 255\n";
    let m = load_off(tri.as_bytes(), "tri.off").unwrap();
    assert_colour(m.material_of(&m.faces[0]).diffuse, [0.0, 0.0, 1.0], "integer face colour");
    let coff = "COFF\n3 1 0\n0 0 0 255 0 0 255\n1 0 0 255 0 0 255\n0 1 0 0 0 255 255\n3 0 1 2\n";
    let m = load_off(coff.as_bytes(), "c.off").unwrap();
    assert_colour(
        m.material_of(&m.faces[0]).diffuse,
        [q(2.0 / 3.0), 0.0, q(1.0 / 3.0)],
        "COFF vertex colours",
    );
}

#[test]
fn broken_off_is_refused_with_the_path_and_the_reason() {
    let err = |text: &[u8]| load_off(text, "m.off").unwrap_err().to_string();
    for (text, says) in [
        (&b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 9\n"[..], "face 0 refers to vertex 9 of 3"),
        (b"OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", "Expected face definition"),
        (b"OFF\n3 1 0\n0 0 0\n1 0 0\n", "Expected vertex definition"),
        (b"OFF\n3 1 0\n0 0 0\n1 0 nan\n0 1 0\n3 0 1 2\n", "not finite"),
        (b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2 0.5 2.0 0.1\n", "color"),
        (b"NOFF\n3 1 0\n0 0 0 0 0 1\n", "`NOFF` files"),
        (b"OFF BINARY\n", "binary OFF is not read"),
        (b"ply\nformat ascii 1.0\n", "not an OFF header"),
        (b"# only a comment\n", "empty file"),
        (b"OFF\n\xff\xfe", "not text"),
    ] {
        let e = err(text);
        assert!(e.starts_with("m.off: OFF") || e.contains("m.off"), "{e}");
        assert!(e.contains(says), "{says:?} not in {e:?}");
    }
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
    copy("shape.off", Path::new("scans/e.OFF"));
    let src = FolderSource::open(&d).unwrap();
    let got: Vec<(&str, &str)> =
        src.models().iter().map(|m| (m.id.as_str(), m.category.as_str())).collect();
    assert_eq!(
        got,
        [
            ("boxes/a.STL", "boxes"),
            ("boxes/d.glb", "boxes"),
            ("c.obj", "uncategorized"),
            ("scans/b.ply", "scans"),
            ("scans/e.OFF", "scans")
        ]
    );
    assert!(src.listing_warnings().is_empty());
    let want = reference();
    for i in 0..5 {
        let m = src.load(i).unwrap();
        assert_same_triangles(&m.mesh, &want, &src.models()[i].id);
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_z_up_folder_is_turned_to_y_up() {
    use densepcr_model::data::{Axis, Orientation};
    let d = std::env::temp_dir().join(format!("densepcr-meshup-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    std::fs::copy(fixtures().join("shape.off"), d.join("s.off")).unwrap();
    let mut src = FolderSource::open(&d).unwrap();
    let want = reference();
    // z up, front -y (Blender's, the default): (x, y, z) → (x, z, -y).
    src.orientation = Orientation::new(Axis::PosZ, None).unwrap();
    let m = src.load(0).unwrap().mesh;
    let turned = TriMesh {
        positions: want.positions.iter().map(|p| [p[0], p[2], -p[1]]).collect(),
        ..want.clone()
    };
    assert_same_triangles(&m, &turned, "up +z");
    // z up, front +x (ROS REP 103): +x to +z, +z to +y, so +y to +x: (x, y, z) → (y, z, x).
    src.orientation = Orientation::new(Axis::PosZ, Some(Axis::PosX)).unwrap();
    let m = src.load(0).unwrap().mesh;
    let turned = TriMesh {
        positions: want.positions.iter().map(|p| [p[1], p[2], p[0]]).collect(),
        ..want.clone()
    };
    assert_same_triangles(&m, &turned, "up +z front +x");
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
                (Some(t), Some(uv)) => t.sample(
                    (uv[0][0] + uv[1][0] + uv[2][0]) / 3.0,
                    (uv[0][1] + uv[1][1] + uv[2][1]) / 3.0,
                ),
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
    let obj = load_obj(&mut DirReader::new(&fixtures().join("textured")), "textured.obj", &mut w)
        .unwrap();
    assert!(w.is_empty(), "{w:?}");
    assert_same_triangles(&glb, &obj, "textured.glb");
    // Red, yellow, green: texels (0, 0), (1, 1), (1, 0) of the 2 × 2 image (make.py), so the
    // v flip between glTF (v = 0 at the top) and OBJ (at the bottom) is right.
    let want = vec![[255, 0, 0], [255, 255, 0], [0, 255, 0]];
    assert_eq!(face_colours(&obj), want, "OBJ");
    assert_eq!(face_colours(&glb), want, "GLB");
}
