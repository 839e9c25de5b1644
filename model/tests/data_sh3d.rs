//! Java `.properties` parsing (escapes, continuations, ISO-8859-1) and a tiny `.sh3f` library
//! built here: catalog fields, OBJ/MTL colours and textures from the zip, `modelRotation` and the
//! canonical frame (y up, front +z), and a broken model skipped by the build; a tiny Sweet Home
//! 3D jar's default catalog beside it, and Debian's real jar when it is installed.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{Cursor, Write};
use std::path::{Path, PathBuf};

use densepcr_model::data::cache::{BuildOptions, BuildParams, ModelOutcome, build_cache};
use densepcr_model::data::javaclass::utf8_constants;
use densepcr_model::data::properties::{Properties, decode_text};
use densepcr_model::data::sh3d::{
    CATALOG_FILE, DEFAULT_CATALOG_FILE, DEFAULT_CATALOG_LICENSE, OBJ_LOADER_CLASS, Sh3dSource,
    find_jar, jar_materials, parse_rotation,
};
use densepcr_model::data::{DataError, MeshSource};

#[test]
fn properties_follow_java_rules() {
    let text = concat!(
        "# comment\n",
        "! another comment\n",
        "key1=value1\n",
        "key2 = value with spaces   \n",
        "key3:colon\n",
        "key4 space separated\n",
        "   indented = yes\n",
        "esc\\:aped\\=key = a\\:b\\=c\n",
        "unicode=caf\\u00e9 \\u20ac\n",
        "multi=first \\\n",
        "      second \\\n",
        "    third\n",
        "backslash=C:\\\\path\\\\to\n",
        "tab=a\\tb\n",
        "empty=\n",
        "emptycolon:\n",
        "onlykey\n",
        "trailing\\\\\n",
        "next=1\r\n",
        "crlf=yes\r\n",
        "surrogate=\\uD83D\\uDE00\n",
        "# not a key=1\n",
        "dup=a\n",
        "dup=b\n",
        "cont=a\\\n",
        "# not a comment\n",
    );
    let p = Properties::parse(text).unwrap();
    assert_eq!(p.get("key1"), Some("value1"));
    assert_eq!(p.get("key2"), Some("value with spaces   "));
    assert_eq!(p.get("key3"), Some("colon"));
    assert_eq!(p.get("key4"), Some("space separated"));
    assert_eq!(p.get("indented"), Some("yes"));
    assert_eq!(p.get("esc:aped=key"), Some("a:b=c"));
    assert_eq!(p.get("unicode"), Some("café €"));
    assert_eq!(p.get("multi"), Some("first second third"));
    assert_eq!(p.get("backslash"), Some("C:\\path\\to"));
    assert_eq!(p.get("tab"), Some("a\tb"));
    assert_eq!(p.get("empty"), Some(""));
    assert_eq!(p.get("emptycolon"), Some(""));
    assert_eq!(p.get("onlykey"), Some(""));
    assert_eq!(p.get("trailing\\"), Some(""));
    assert_eq!(p.get("next"), Some("1"));
    assert_eq!(p.get("crlf"), Some("yes"));
    assert_eq!(p.get("surrogate"), Some("😀"));
    assert_eq!(p.get("# not a key"), None);
    assert_eq!(p.get("dup"), Some("b"));
    // A continued line's next line is never a comment.
    assert_eq!(p.get("cont"), Some("a# not a comment"));
    assert!(matches!(
        Properties::parse("bad=\\u12G4\n"),
        Err(DataError::Properties { line: 1, .. })
    ));
    assert!(Properties::parse("a=1\nbad=\\u12\n").is_err());
}

#[test]
fn properties_bytes_are_utf8_or_latin1() {
    let latin1 = b"license=Copyright \xa9 2008 Kator\n";
    assert_eq!(
        Properties::parse_bytes(latin1).unwrap().get("license"),
        Some("Copyright © 2008 Kator")
    );
    let utf8 = "name=Café\n".as_bytes();
    assert_eq!(Properties::parse_bytes(utf8).unwrap().get("name"), Some("Café"));
    assert_eq!(decode_text(b"\xe9"), "é");
}

#[test]
fn rotation_is_nine_numbers_row_major() {
    assert_eq!(
        parse_rotation("1 0 0 0 0 1 0 -1 0"),
        Some([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    );
    assert_eq!(parse_rotation("1 0 0"), None);
    assert_eq!(parse_rotation("1 0 0 0 x 1 0 -1 0"), None);
}

/// OBJ text of an axis-aligned box (8 vertices, 6 quads) with texture coordinates, after `base`
/// vertices already written.
fn obj_box(lo: [f32; 3], hi: [f32; 3], base: usize, material: &str) -> String {
    let mut s = String::new();
    for i in 0..8 {
        let x = if i & 1 != 0 { hi[0] } else { lo[0] };
        let y = if i & 2 != 0 { hi[1] } else { lo[1] };
        let z = if i & 4 != 0 { hi[2] } else { lo[2] };
        s.push_str(&format!("v {x} {y} {z}\n"));
    }
    s.push_str(&format!("usemtl {material}\n"));
    for q in [[0, 4, 6, 2], [1, 3, 7, 5], [0, 1, 5, 4], [2, 6, 7, 3], [0, 2, 3, 1], [4, 5, 7, 6]] {
        s.push_str(&format!(
            "f {}/1 {}/2 {}/3 {}/4\n",
            q[0] + base + 1,
            q[1] + base + 1,
            q[2] + base + 1,
            q[3] + base + 1
        ));
    }
    s
}

fn png_2x2() -> Vec<u8> {
    let img = image::RgbImage::from_fn(2, 2, |x, y| {
        image::Rgb(if (x + y) % 2 == 0 { [255, 0, 0] } else { [0, 0, 255] })
    });
    let mut buf = Cursor::new(Vec::new());
    img.write_to(&mut buf, image::ImageFormat::Png).unwrap();
    buf.into_inner()
}

/// A library with: #1 a z-up box 1 × 2 × 4 (x, y, z; tall along z) with a red front marker on
/// its -y side and `modelRotation` turning it y up / front +z; #2 a textured cube; #3 a broken
/// OBJ; #5 a model missing from the zip.
fn write_library(path: &Path) {
    let catalog: &[u8] = b"# test catalog\n\
id=Test#Lib\n\
name=Test library\n\
license=Creative Commons \\u00a9 test \xa9\n\
\n\
id#1=Test\\:Lib#tall\n\
name#1=Tall \\\n\
    box\n\
category#1=Living room\n\
creator#1=Ann \\u00c9lise\n\
model#1=/test/tall/tall.obj\n\
width#1=10\n\
depth#1=20\n\
height#1=40\n\
modelRotation#1=1 0 0 0 0 1 0 -1 0\n\
\n\
id#2=Test#textured\n\
name#2=Textured\n\
category#2=Kitchen\n\
creator#2=Bob\n\
license#2=CC0\n\
model#2=/test/tex/tex.obj\n\
\n\
id#3=Test#broken\n\
name#3=Broken\n\
category#3=Kitchen\n\
model#3=/test/broken/broken.obj\n\
\n\
id#5=Test#missing\n\
name#5=Missing\n\
model#5=/test/missing/missing.obj\n";
    let mut z = ZipOut::create(path);
    let mut add = |name: &str, data: &[u8]| z.add(name, data);
    add(CATALOG_FILE, catalog);
    // The z-up tall box: x 1, y 2 (depth), z 4 (height); the front is -y (Blender's convention),
    // marked by a thin red slab at y = -1.1…-1.0.
    let mut tall =
        String::from("# tall box\nmtllib tall.mtl\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\no body\n");
    tall.push_str(&obj_box([-0.5, -1.0, 0.0], [0.5, 1.0, 4.0], 0, "wood"));
    tall.push_str("o marker\n");
    tall.push_str(&obj_box([-0.2, -1.1, 1.0], [0.2, -1.0, 2.0], 8, "red"));
    add("test/tall/tall.obj", tall.as_bytes());
    add("test/tall/tall.mtl", b"newmtl wood\nKd 0.6 0.4 0.2\nd 1\n\nnewmtl red\nKd 1 0 0\n");
    add("test/tall/LICENSE.txt", b"by Ann");
    let mut tex = String::from("mtllib tex.mtl\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n");
    tex.push_str(&obj_box([0.0; 3], [1.0; 3], 0, "checker"));
    add("test/tex/tex.obj", tex.as_bytes());
    add("test/tex/tex.mtl", b"newmtl checker\nKd 0.5 0.5 0.5\nmap_Kd textures/Checker.PNG\n");
    add("test/tex/textures/checker.png", &png_2x2());
    add("test/broken/broken.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99\n");
    z.finish();
}

/// A zip archive written entry by entry (stored with the zip crate's default options).
struct ZipOut(zip::ZipWriter<std::fs::File>);

impl ZipOut {
    fn create(path: &Path) -> Self {
        ZipOut(zip::ZipWriter::new(std::fs::File::create(path).unwrap()))
    }

    fn add(&mut self, name: &str, data: &[u8]) {
        self.0.start_file(name, zip::write::SimpleFileOptions::default()).unwrap();
        self.0.write_all(data).unwrap();
    }

    fn finish(self) {
        self.0.finish().unwrap();
    }
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("densepcr-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn tiny_sh3f_catalog_and_canonical_frame() {
    let dir = tmp("sh3d-lib");
    let lib_dir = dir.join("furniture");
    std::fs::create_dir_all(&lib_dir).unwrap();
    write_library(&lib_dir.join("Test.sh3f"));
    let src = Sh3dSource::open(Some(&lib_dir)).unwrap();
    let models = src.models();
    assert_eq!(models.len(), 4, "{models:?}");
    let tall = &models[0];
    assert_eq!(tall.id, "Test:Lib#tall");
    assert_eq!(tall.name, "Tall box");
    assert_eq!(tall.category, "Living room");
    assert_eq!(tall.creator, "Ann Élise");
    assert_eq!(tall.license, "Creative Commons © test ©");
    assert_eq!(tall.source, "sh3d");
    assert_eq!(tall.license_files, vec!["test/tall/LICENSE.txt".to_owned()]);
    assert_eq!(tall.size_cm, Some([10.0, 40.0, 20.0]));
    assert_eq!(models[1].license, "CC0", "a per-entry licence wins over the library's");
    assert_eq!(models[3].id, "Test#missing");

    // After modelRotation: y up (height 4 → y), front (-y) → +z; then stretched to the catalog
    // size in cm: x 10, y 40, z 20.
    let m = src.load(0).unwrap();
    let (lo, hi) = m.mesh.bbox().unwrap();
    let ext = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    for (got, want) in ext.iter().zip([10.0, 40.0, 20.0]) {
        assert!((got - want).abs() < 1e-3, "extent {ext:?}");
    }
    let red = m.mesh.materials.iter().position(|mt| mt.name == "red").unwrap() as u32;
    let wood = m.mesh.materials.iter().find(|mt| mt.name == "wood").unwrap();
    assert_eq!(wood.diffuse, [0.6, 0.4, 0.2]);
    let marker: Vec<[f32; 3]> = m
        .mesh
        .faces
        .iter()
        .filter(|f| f.material == red)
        .flat_map(|f| f.v.map(|v| m.mesh.positions[v as usize]))
        .collect();
    assert!(!marker.is_empty());
    // The marker is in front (+z beyond the body) and at mid height.
    assert!(
        marker.iter().all(|p| p[2] > hi[2] - 1.0 - 1e-3),
        "marker not at the front (+z): {marker:?}"
    );
    let (ymin, ymax) = (lo[1], hi[1]);
    assert!(
        marker
            .iter()
            .all(|p| p[1] > ymin + 0.2 * (ymax - ymin) && p[1] < ymax - 0.4 * (ymax - ymin))
    );

    // Normalised: bbox centred, longest side 1.
    let mut mesh = m.mesh.clone();
    mesh.normalize("tall").unwrap();
    let (lo, hi) = mesh.bbox().unwrap();
    for k in 0..3 {
        assert!((lo[k] + hi[k]).abs() < 1e-5);
    }
    assert!(((hi[1] - lo[1]) - 1.0).abs() < 1e-6);

    // The texture is found case-insensitively in a sub-folder of the MTL's folder, with UVs.
    let t = src.load(1).unwrap();
    let mat = t.mesh.materials.iter().find(|mt| mt.name == "checker").unwrap();
    let tex = mat.texture.as_ref().expect("texture loaded");
    assert_eq!((tex.width, tex.height), (2, 2));
    assert!(t.mesh.faces.iter().all(|f| f.uv.is_some()));
    assert!(t.warnings.is_empty(), "{:?}", t.warnings);

    assert!(src.load(2).is_err(), "broken OBJ");
    assert!(matches!(src.load(3), Err(DataError::MissingFile { .. })));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_build_skips_broken_models_with_a_warning() {
    let dir = tmp("sh3d-build");
    let lib_dir = dir.join("furniture");
    std::fs::create_dir_all(&lib_dir).unwrap();
    write_library(&lib_dir.join("Test.sh3f"));
    let src = Sh3dSource::open(Some(&lib_dir)).unwrap();
    let params = BuildParams {
        views: 1,
        points: 256,
        surface_samples: 2000,
        supersample: 2,
        ..BuildParams::default()
    };
    let opts = BuildOptions { out_dir: dir.join("cache"), params, limit: None };
    let failures = std::sync::Mutex::new(Vec::new());
    let report = build_cache(&src, &opts, &|ev| {
        if let densepcr_model::data::BuildEvent::Finished {
            id,
            outcome: ModelOutcome::Failed { .. },
            ..
        } = ev
        {
            failures.lock().unwrap().push(id.to_string());
        }
    })
    .unwrap();
    assert_eq!(report.built.len(), 2);
    let mut failed: Vec<&str> = report.failed.iter().map(|f| f.id.as_str()).collect();
    failed.sort();
    assert_eq!(failed, ["Test#broken", "Test#missing"]);
    assert_eq!(failures.lock().unwrap().len(), 2);
    assert_eq!(report.manifest.models.len(), 2);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn missing_libraries_say_how_to_install_them() {
    let dir = tmp("sh3d-none");
    let err = Sh3dSource::open(Some(&dir)).err().expect("no libraries");
    let msg = err.to_string();
    assert!(msg.contains("apt-get install sweethome3d-furniture"), "{msg}");
    assert!(msg.contains("dpkg -x") && msg.contains("--sh3d-dir"), "{msg}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A class file whose constant pool holds `strings` as Utf8 entries, with a Long (two slots), a
/// Class, a String, a Methodref and a MethodHandle between them, as javac would mix them.
fn class_file(strings: &[&str]) -> Vec<u8> {
    let mut pool: Vec<u8> = Vec::new();
    let mut slots = 1u16;
    for s in strings {
        pool.push(1);
        pool.extend((s.len() as u16).to_be_bytes());
        pool.extend(s.as_bytes());
        pool.extend([5, 0, 0, 0, 0, 0, 0, 0, 42]); // Long: two slots
        pool.extend([7, 0, 1, 8, 0, 1, 10, 0, 1, 0, 2, 15, 6, 0, 1]);
        slots += 1 + 2 + 4;
    }
    let mut b = vec![0xca, 0xfe, 0xba, 0xbe, 0, 0, 0, 52];
    b.extend(slots.to_be_bytes());
    b.extend(pool);
    b.extend([0, 0x21, 0, 1, 0, 1]); // access, this, super: not read
    b
}

#[test]
fn class_constants_are_read_across_every_tag() {
    let mtl = "newmtl white\nKd 0.5 0.5 0.5\n";
    let class = class_file(&["newmtl", "java/lang/Object", mtl]);
    assert_eq!(utf8_constants(&class).unwrap(), ["newmtl", "java/lang/Object", mtl]);
    assert!(utf8_constants(b"PK\x03\x04 not a class").unwrap_err().contains("0xCAFEBABE"));
    assert!(utf8_constants(&class[..class.len() - 20]).unwrap_err().contains("cut short"));
    let mut bad = class.clone();
    bad[10] = 2; // no such tag
    assert!(utf8_constants(&bad).unwrap_err().contains("unknown constant-pool tag 2"));
}

/// A jar like Sweet Home 3D's: its OBJ loader's class holding the fallback materials (`white`,
/// `red`), and the default catalog (no `license=`) with #1 a box of 2 × 1 × 1 (its `white` from
/// its own MTL, which wins, and a `red` part from the fallback) stretched to 30 × 60 × 90 cm,
/// and #2 an id the test library has already.
fn write_jar(path: &Path) {
    let catalog: &[u8] = b"id=SweetHome3D#DefaultModels\n\
name=Default Models catalog\n\
\n\
id#1=eTeks#box\n\
name#1=Box\n\
category#1=Bedroom\n\
creator#1=eTeks\n\
model#1=/com/eteks/sweethome3d/io/resources/box.obj\n\
width#1=30\n\
depth#1=90\n\
height#1=60\n\
\n\
id#2=Test#textured\n\
name#2=Same id as the library's\n\
model#2=/com/eteks/sweethome3d/io/resources/box.obj\n\
\n\
id#3=eTeks#sameBox\n\
model#3=/com/eteks/sweethome3d/io/resources/BOX.obj\n\
height#3=60\n\
depth#3=90\n\
width#3=30\n\
\n\
id#4=eTeks#widerBox\n\
height#4=60\n\
width#4=60\n\
depth#4=90\n\
model#4=/com/eteks/sweethome3d/io/resources/box.obj\n";
    let mut z = ZipOut::create(path);
    let mut add = |name: &str, data: &[u8]| z.add(name, data);
    add("META-INF/MANIFEST.MF", b"Manifest-Version: 1.0\n");
    add(
        OBJ_LOADER_CLASS,
        &class_file(&[
            "newmtl",
            "newmtl white\nKd 0.5 0.5 0.5\n\nnewmtl red\nKd 1.0 0.1 0.0\nillum 1\n",
            "Kd",
        ]),
    );
    add(DEFAULT_CATALOG_FILE, catalog);
    let mut obj = String::from("mtllib box.mtl\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n");
    obj.push_str(&obj_box([0.0, 0.0, 0.0], [2.0, 0.5, 1.0], 0, "white"));
    obj.push_str(&obj_box([0.0, 0.5, 0.0], [2.0, 1.0, 1.0], 8, "red"));
    add("com/eteks/sweethome3d/io/resources/box.obj", obj.as_bytes());
    add("com/eteks/sweethome3d/io/resources/box.mtl", b"newmtl white\nKd 0.9 0.9 0.9\n");
    z.finish();
}

#[test]
fn the_jar_default_catalog_joins_the_libraries_with_its_own_cache() {
    let dir = tmp("sh3d-jar");
    let lib_dir = dir.join("furniture");
    std::fs::create_dir_all(&lib_dir).unwrap();
    write_library(&lib_dir.join("Test.sh3f"));
    let jar = dir.join("sweethome3d.jar");
    write_jar(&jar);

    let plain = Sh3dSource::open(Some(&lib_dir)).unwrap();
    assert_eq!(plain.cache_name(), "sh3d");
    let src = Sh3dSource::open_with_jar(Some(&lib_dir), &jar).unwrap();
    assert_eq!(src.cache_name(), "sh3d-default", "the two sets never share a cache");
    let models = src.models();
    assert_eq!(models.len(), 6, "the library's 4, then the jar's new ids: {models:?}");
    assert_eq!(models[5].id, "eTeks#widerBox", "the same file at another size is another shape");
    assert_eq!(models[..4], plain.models()[..], "the libraries come first, unchanged");
    let b = &models[4];
    assert_eq!(
        (b.id.as_str(), b.name.as_str(), b.category.as_str()),
        ("eTeks#box", "Box", "Bedroom")
    );
    assert_eq!(b.license, DEFAULT_CATALOG_LICENSE, "the jar's catalog names no licence");
    assert_eq!(b.source, "sh3d");
    assert_eq!(b.origin, "sweethome3d.jar:/com/eteks/sweethome3d/io/resources/box.obj");
    assert_eq!(b.size_cm, Some([30.0, 60.0, 90.0]));
    let warnings = src.listing_warnings();
    assert!(warnings.iter().any(|w| w.contains("duplicate id `Test#textured`")), "{warnings:?}");
    assert!(
        warnings
            .iter()
            .any(|w| w
                .contains("`eTeks#sameBox` skipped: the same model, size and turn as `eTeks#box`")),
        "{warnings:?}"
    );

    let m = src.load(4).unwrap();
    let (lo, hi) = m.mesh.bbox().unwrap();
    let ext = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    for (got, want) in ext.iter().zip([30.0, 60.0, 90.0]) {
        assert!((got - want).abs() < 1e-3, "extent {ext:?}");
    }
    // The colours the faces use: a library defines every material it lists, used or not.
    let mut used: Vec<(String, [f32; 3])> = m
        .mesh
        .faces
        .iter()
        .map(|f| &m.mesh.materials[f.material as usize])
        .map(|mt| (mt.name.clone(), mt.diffuse))
        .collect();
    used.dedup();
    assert_eq!(
        used,
        [("white".to_owned(), [0.9, 0.9, 0.9]), ("red".to_owned(), [1.0, 0.1, 0.0])],
        "the OBJ's own MTL wins over the fallback; `red` only the jar's OBJ loader defines"
    );
    assert_eq!(m.mesh.faces.len(), 24);
    let fallback_grey = m.mesh.materials.len() as u32 - 1;
    assert!(m.mesh.faces.iter().all(|f| f.material != fallback_grey), "every face has its colour");
    assert!(m.warnings.is_empty(), "{:?}", m.warnings);
    // The libraries' OBJ files keep their own materials only (the cache of `sh3d` is unchanged).
    let t = src.load(1).unwrap();
    assert!(t.mesh.materials.iter().all(|mt| mt.name != "red"));
    assert!(jar_materials(&jar).unwrap().starts_with("newmtl white\n"));

    // No libraries: the jar alone, said in a warning.
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let alone = Sh3dSource::open_with_jar(Some(&empty), &jar).unwrap();
    let ids: Vec<&str> = alone.models().iter().map(|m| m.id.as_str()).collect();
    assert_eq!(ids, ["eTeks#box", "Test#textured", "eTeks#widerBox"]);
    assert!(
        alone.listing_warnings()[0].contains("only the jar's default catalog"),
        "{:?}",
        alone.listing_warnings()
    );

    // A library given as the jar, or no jar at all, is an error that says what to do.
    let err = Sh3dSource::open_with_jar(Some(&lib_dir), &lib_dir.join("Test.sh3f"))
        .err()
        .expect("not a jar");
    assert!(matches!(err, DataError::NotSh3dJar { .. }), "{err}");
    assert!(err.to_string().contains("pass its folder"), "{err}");
    let err = find_jar(Some(&dir.join("nowhere.jar"))).expect_err("missing");
    assert!(matches!(err, DataError::Sh3dJarMissing { .. }));
    assert!(err.to_string().contains("apt-get download sweethome3d"), "{err}");
    assert_eq!(find_jar(Some(&jar)).unwrap(), jar);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Debian's `sweethome3d` jar (installed, or `dpkg -x` under ~/.cache/densepcr/sh3d/root, as
/// `.ci/run` does): its default catalog's 100 models load, with the catalog's categories.
#[test]
fn debian_jar_default_catalog_loads() {
    let Ok(jar) = find_jar(None) else {
        assert!(
            std::env::var_os("CI").is_none(),
            "no Sweet Home 3D jar ({}); .ci/run extracts it",
            find_jar(None).unwrap_err()
        );
        eprintln!("skipped: no Sweet Home 3D jar");
        return;
    };
    let dir = tmp("sh3d-jar-debian");
    let src = Sh3dSource::open_with_jar(Some(&dir), &jar).unwrap();
    let models = src.models();
    assert_eq!(
        models.len(),
        93,
        "Sweet Home 3D 7.0's default catalog: 100 entries, 8 of them one ball"
    );
    // The catalog's own `license=` (ISO-8859-1 ©), not the fallback.
    let license = "GNU GPL / CC-BY 3.0  © Emmanuel Puybaret / eTeks";
    assert!(
        models.iter().all(|m| m.id.starts_with("eTeks#") && m.license == license),
        "{:?}",
        models[0]
    );
    let bed = models.iter().find(|m| m.id == "eTeks#bed140x190").expect("the double bed");
    assert_eq!((bed.category.as_str(), bed.size_cm), ("Bedroom", Some([158.0, 70.0, 208.0])));
    // Sweet Home 3D's OBJ loader's own library: 134 materials (Java 3D's defaults).
    let mtl = jar_materials(&jar).unwrap();
    assert_eq!(mtl.matches("newmtl ").count(), 134);
    assert!(
        mtl.contains("newmtl dkdkgrey\nKa 0.0000 0.0000 0.0000\nKd 0.0122 0.0122 0.0122\n"),
        "{}",
        &mtl[..200]
    );
    let piano = models.iter().position(|m| m.id == "eTeks#piano").unwrap();
    let p = src.load(piano).unwrap();
    let grey = p.mesh.materials.len() as u32 - 1;
    assert!(
        p.mesh.faces.iter().all(|f| f.material != grey),
        "the piano's `usemtl` names all resolve"
    );
    let dkdkgrey = p
        .mesh
        .faces
        .iter()
        .map(|f| &p.mesh.materials[f.material as usize])
        .find(|mt| mt.name == "dkdkgrey");
    assert_eq!(dkdkgrey.map(|mt| mt.diffuse), Some([0.0122, 0.0122, 0.0122]));
    let mut failed = Vec::new();
    let mut uncoloured = Vec::new();
    let dups = src
        .listing_warnings()
        .iter()
        .filter(|w| w.contains("the same model, size and turn as `eTeks#lightSource`"))
        .count();
    assert_eq!(dups, 7, "seven more light sources are the same ball: {:?}", src.listing_warnings());
    for (i, info) in models.iter().enumerate() {
        match src.load(i) {
            Ok(m) => {
                let grey = m.mesh.materials.len() as u32 - 1;
                if m.mesh.faces.iter().any(|f| f.material == grey) {
                    uncoloured.push(info.id.clone());
                }
                let (lo, hi) = m.mesh.bbox().expect("a mesh with vertices");
                let size = info.size_cm.unwrap();
                for k in 0..3 {
                    let ext = hi[k] - lo[k];
                    assert!(
                        ext < 1e-3 || (ext - size[k]).abs() < 1e-2 * size[k],
                        "{}: extent {k} {ext} vs {size:?}",
                        info.id
                    );
                }
            }
            Err(e) => failed.push(format!("{}: {e}", info.id)),
        }
    }
    assert!(failed.is_empty(), "{failed:?}");
    // Faces before any `usemtl` keep the default grey, as Sweet Home 3D's own default appearance
    // does: the light-source ball, the wardrobe's hinges, the spotlight's.
    assert_eq!(
        uncoloured,
        ["eTeks#wardrobe", "eTeks#lightSource", "eTeks#spotlight"],
        "faces without a material"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
