//! A procedural set generated from a seed (no files): boxes, cylinders, cones, spheres, tori,
//! and chairs and tables made of boxes, each part with its own colour. For unit tests and CI.
//! Model `i` of seed `s` has id `procedural#<s>#<i>` and depends on nothing else.

use super::error::DataError;
use super::mesh::{Face, Material, TriMesh};
use super::rng::{Rng, derive_seed};
use super::source::{LoadedModel, MeshSource, ModelInfo};

/// The shape kinds, which are also the categories.
pub const KINDS: &[&str] = &["box", "cylinder", "cone", "sphere", "torus", "chair", "table"];

fn single(material: Material) -> TriMesh {
    TriMesh { materials: vec![material], ..Default::default() }
}

/// An axis-aligned box (12 triangles, outward winding) of one colour.
pub fn box_mesh(center: [f32; 3], size: [f32; 3], colour: [f32; 3]) -> TriMesh {
    let mut m = single(Material::colour("box", colour));
    let h = [size[0] * 0.5, size[1] * 0.5, size[2] * 0.5];
    for i in 0..8u32 {
        let s = |bit: u32| if i & bit != 0 { 1.0 } else { -1.0 };
        m.positions.push([
            center[0] + s(1) * h[0],
            center[1] + s(2) * h[1],
            center[2] + s(4) * h[2],
        ]);
    }
    // Quads as (a, b, c, d) counter-clockwise seen from outside.
    let quads =
        [[0, 4, 6, 2], [1, 3, 7, 5], [0, 1, 5, 4], [2, 6, 7, 3], [0, 2, 3, 1], [4, 5, 7, 6]];
    for q in quads {
        m.faces.push(Face { v: [q[0], q[1], q[2]], uv: None, material: 0 });
        m.faces.push(Face { v: [q[0], q[2], q[3]], uv: None, material: 0 });
    }
    m
}

/// A y-axis solid of revolution from a profile of (radius, y) rings, capped where radius > 0 at
/// the ends.
fn lathe(profile: &[(f32, f32)], segments: u32, colour: [f32; 3], name: &str) -> TriMesh {
    let mut m = single(Material::colour(name, colour));
    let n = segments.max(3);
    for &(r, y) in profile {
        for s in 0..n {
            let a = std::f32::consts::TAU * s as f32 / n as f32;
            m.positions.push([r * a.cos(), y, -r * a.sin()]);
        }
    }
    for ring in 0..profile.len().saturating_sub(1) as u32 {
        for s in 0..n {
            let a = ring * n + s;
            let b = ring * n + (s + 1) % n;
            let c = a + n;
            let d = b + n;
            m.faces.push(Face { v: [a, b, d], uv: None, material: 0 });
            m.faces.push(Face { v: [a, d, c], uv: None, material: 0 });
        }
    }
    let mut cap = |ring: u32, y: f32, up: bool| {
        let c = m.positions.len() as u32;
        m.positions.push([0.0, y, 0.0]);
        for s in 0..n {
            let a = ring * n + s;
            let b = ring * n + (s + 1) % n;
            let v = if up { [c, a, b] } else { [c, b, a] };
            m.faces.push(Face { v, uv: None, material: 0 });
        }
    };
    if let (Some(&(r0, y0)), Some(&(r1, y1))) = (profile.first(), profile.last()) {
        let last = profile.len() as u32 - 1;
        if r0 > 0.0 {
            cap(0, y0, false);
        }
        if r1 > 0.0 {
            cap(last, y1, true);
        }
    }
    m
}

/// A capped cylinder along y, centred at the origin.
pub fn cylinder_mesh(radius: f32, height: f32, segments: u32, colour: [f32; 3]) -> TriMesh {
    lathe(&[(radius, -height * 0.5), (radius, height * 0.5)], segments, colour, "cylinder")
}

/// A cone along y (apex up), centred at the origin.
pub fn cone_mesh(radius: f32, height: f32, segments: u32, colour: [f32; 3]) -> TriMesh {
    lathe(&[(radius, -height * 0.5), (0.0, height * 0.5)], segments, colour, "cone")
}

/// A UV sphere.
pub fn sphere_mesh(radius: f32, segments: u32, colour: [f32; 3]) -> TriMesh {
    let rings = (segments / 2).max(3);
    let profile: Vec<(f32, f32)> = (0..=rings)
        .map(|i| {
            let t = std::f32::consts::PI * i as f32 / rings as f32;
            (radius * t.sin(), -radius * t.cos())
        })
        .collect();
    lathe(&profile, segments, colour, "sphere")
}

/// A torus around the y axis (lying flat).
pub fn torus_mesh(major: f32, minor: f32, segments: u32, colour: [f32; 3]) -> TriMesh {
    let mut m = single(Material::colour("torus", colour));
    let n = segments.max(3);
    let k = (segments / 2).max(3);
    for i in 0..n {
        let a = std::f32::consts::TAU * i as f32 / n as f32;
        for j in 0..k {
            let b = std::f32::consts::TAU * j as f32 / k as f32;
            let r = major + minor * b.cos();
            m.positions.push([r * a.cos(), minor * b.sin(), -r * a.sin()]);
        }
    }
    for i in 0..n {
        for j in 0..k {
            let a = i * k + j;
            let b = ((i + 1) % n) * k + j;
            let c = i * k + (j + 1) % k;
            let d = ((i + 1) % n) * k + (j + 1) % k;
            m.faces.push(Face { v: [a, b, d], uv: None, material: 0 });
            m.faces.push(Face { v: [a, d, c], uv: None, material: 0 });
        }
    }
    m
}

fn colour(rng: &mut Rng) -> [f32; 3] {
    [0.1 + 0.85 * rng.f32(), 0.1 + 0.85 * rng.f32(), 0.1 + 0.85 * rng.f32()]
}

/// Model `index` of the procedural set of `seed`: its listing and its mesh.
pub fn procedural_model(seed: u64, index: usize) -> (ModelInfo, TriMesh) {
    let id = format!("procedural#{seed}#{index}");
    let mut rng = Rng::new(derive_seed(&[b"procedural", id.as_bytes()]));
    let kind = KINDS[rng.below(KINDS.len())];
    let segs = 16 + rng.below(24) as u32;
    let mut r = |lo: f32, hi: f32| lo + (hi - lo) * rng.f32();
    let mesh = match kind {
        "box" => {
            let s = [r(0.3, 1.0), r(0.3, 1.0), r(0.3, 1.0)];
            let c = [r(0.1, 0.95), r(0.1, 0.95), r(0.1, 0.95)];
            box_mesh([0.0; 3], s, c)
        }
        "cylinder" => {
            let (rad, h) = (r(0.15, 0.5), r(0.3, 1.0));
            let c = [r(0.1, 0.95), r(0.1, 0.95), r(0.1, 0.95)];
            cylinder_mesh(rad, h, segs, c)
        }
        "cone" => {
            let (rad, h) = (r(0.2, 0.5), r(0.3, 1.0));
            let c = [r(0.1, 0.95), r(0.1, 0.95), r(0.1, 0.95)];
            cone_mesh(rad, h, segs, c)
        }
        "sphere" => {
            let c = [r(0.1, 0.95), r(0.1, 0.95), r(0.1, 0.95)];
            sphere_mesh(0.5, segs, c)
        }
        "torus" => {
            let (maj, min) = (r(0.3, 0.5), r(0.05, 0.2));
            let c = [r(0.1, 0.95), r(0.1, 0.95), r(0.1, 0.95)];
            torus_mesh(maj, min, segs, c)
        }
        "chair" => {
            let (w, d, seat_h, back_h) = (r(0.4, 0.6), r(0.4, 0.6), r(0.4, 0.5), r(0.35, 0.6));
            let (leg, t) = (r(0.03, 0.06), r(0.03, 0.08));
            let mut rng2 = Rng::new(derive_seed(&[b"procedural-colours", id.as_bytes()]));
            let (frame, seat) = (colour(&mut rng2), colour(&mut rng2));
            let mut m = TriMesh::default();
            m.append(&box_mesh([0.0, seat_h, 0.0], [w, t, d], seat));
            for (sx, sz) in [(-1.0f32, -1.0f32), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
                let c = [sx * (w * 0.5 - leg * 0.5), seat_h * 0.5, sz * (d * 0.5 - leg * 0.5)];
                m.append(&box_mesh(c, [leg, seat_h, leg], frame));
            }
            // The backrest is at the back (-z): the chair faces +z.
            m.append(&box_mesh(
                [0.0, seat_h + back_h * 0.5, -d * 0.5 + t * 0.5],
                [w, back_h, t],
                seat,
            ));
            m
        }
        _ => {
            let (w, d, h) = (r(0.6, 1.0), r(0.4, 0.8), r(0.4, 0.8));
            let (leg, t) = (r(0.03, 0.08), r(0.02, 0.06));
            let mut rng2 = Rng::new(derive_seed(&[b"procedural-colours", id.as_bytes()]));
            let (top, legs) = (colour(&mut rng2), colour(&mut rng2));
            let mut m = TriMesh::default();
            m.append(&box_mesh([0.0, h - t * 0.5, 0.0], [w, t, d], top));
            for (sx, sz) in [(-1.0f32, -1.0f32), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
                let c = [sx * (w * 0.5 - leg), (h - t) * 0.5, sz * (d * 0.5 - leg)];
                m.append(&box_mesh(c, [leg, h - t, leg], legs));
            }
            m
        }
    };
    let info = ModelInfo {
        id: id.clone(),
        name: format!("{kind} {index}"),
        category: kind.into(),
        creator: "densepcr procedural generator".into(),
        license: "CC0-1.0".into(),
        source: "procedural".into(),
        origin: format!("procedural seed={seed} index={index}"),
        license_files: Vec::new(),
        size_cm: None,
    };
    (info, mesh)
}

/// The first `count` procedural models of a seed.
pub struct ProceduralSource {
    seed: u64,
    infos: Vec<ModelInfo>,
}

impl ProceduralSource {
    /// Models `0..count` of `seed`.
    pub fn new(seed: u64, count: usize) -> Self {
        let infos = (0..count).map(|i| procedural_model(seed, i).0).collect();
        ProceduralSource { seed, infos }
    }
}

impl MeshSource for ProceduralSource {
    fn cache_name(&self) -> String {
        format!("procedural-{}", self.seed)
    }

    fn models(&self) -> &[ModelInfo] {
        &self.infos
    }

    fn load(&self, index: usize) -> Result<LoadedModel, DataError> {
        if index >= self.infos.len() {
            return Err(DataError::InvalidOption {
                name: "index",
                reason: format!("no model {index}"),
            });
        }
        Ok(LoadedModel { mesh: procedural_model(self.seed, index).1, warnings: Vec::new() })
    }
}
