//! Shared helpers of the point-op tests: a seeded RNG, shape-like clouds, fixture loading.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use densepcr_model::Point;

/// SplitMix64: small, seeded, good enough for test clouds.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed ^ 0x9E37_79B9_7F4A_7C15)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
    pub fn normal(&mut self) -> f64 {
        let u1 = self.unit().max(1e-300);
        let u2 = self.unit();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

/// Uniform in the cube [-s, s]^3.
pub fn cube(rng: &mut Rng, n: usize, s: f64) -> Vec<Point> {
    (0..n).map(|_| [0; 3].map(|_| rng.range(-s, s) as f32)).collect()
}

/// A sphere shell plus a box surface in random index order (like the torch fixtures' clouds).
pub fn shape_like(rng: &mut Rng, n: usize) -> Vec<Point> {
    let ns = n * 5 / 8;
    let mut pts = Vec::with_capacity(n);
    for _ in 0..ns {
        let v = [rng.normal(), rng.normal(), rng.normal()];
        let r = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt().max(1e-12);
        pts.push([
            (v[0] / r * 0.45) as f32,
            (v[1] / r * 0.45 + 0.1) as f32,
            (v[2] / r * 0.45) as f32,
        ]);
    }
    let size = [0.6, 0.12, 0.5];
    let centre = [0.0, -0.42, 0.0];
    for _ in ns..n {
        let mut p = [0; 3].map(|_| rng.range(-0.5, 0.5));
        let axis = rng.below(3);
        p[axis] = if rng.unit() < 0.5 { -0.5 } else { 0.5 };
        pts.push([0, 1, 2].map(|a| (p[a] * size[a] + centre[a]) as f32));
    }
    for i in (1..n).rev() {
        let j = rng.below(i + 1);
        pts.swap(i, j);
    }
    pts
}

/// The torch reference's fixture folder, `../../shared/torch_ref/fixtures/` from this crate.
pub fn fixture_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/torch_ref/fixtures")
}

/// Reads a fixture file; panics with a clear message when the folder or file is missing.
pub fn fixture_bytes(name: &str) -> Vec<u8> {
    let dir = fixture_dir();
    assert!(
        dir.is_dir(),
        "torch_ref fixture folder {} not found: the repository must be cloned next to `shared/` \
         (shared/torch_ref/fixtures holds the parity fixtures); refusing to skip the parity tests",
        dir.display()
    );
    let path = dir.join(name);
    std::fs::read(&path).unwrap_or_else(|e| panic!("cannot read fixture {}: {e}", path.display()))
}

/// A loaded safetensors file.
pub struct Fixture {
    bytes: Vec<u8>,
}

impl Fixture {
    pub fn load(name: &str) -> Fixture {
        Fixture { bytes: fixture_bytes(name) }
    }

    fn view(&self, name: &str) -> (safetensors::Dtype, Vec<usize>, Vec<u8>) {
        let st = safetensors::SafeTensors::deserialize(&self.bytes).expect("valid safetensors");
        let t = st.tensor(name).unwrap_or_else(|e| panic!("tensor {name}: {e}"));
        (t.dtype(), t.shape().to_vec(), t.data().to_vec())
    }

    pub fn f32(&self, name: &str) -> (Vec<usize>, Vec<f32>) {
        let (dt, shape, data) = self.view(name);
        assert_eq!(dt, safetensors::Dtype::F32, "{name} dtype");
        (
            shape,
            data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
        )
    }

    pub fn f64(&self, name: &str) -> (Vec<usize>, Vec<f64>) {
        let (dt, shape, data) = self.view(name);
        assert_eq!(dt, safetensors::Dtype::F64, "{name} dtype");
        (shape, data.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect())
    }

    pub fn i32(&self, name: &str) -> (Vec<usize>, Vec<i32>) {
        let (dt, shape, data) = self.view(name);
        assert_eq!(dt, safetensors::Dtype::I32, "{name} dtype");
        (
            shape,
            data.chunks_exact(4).map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
        )
    }

    /// A `[B, N, 3]` f32 tensor as B clouds.
    pub fn clouds(&self, name: &str) -> Vec<Vec<Point>> {
        let (shape, v) = self.f32(name);
        assert_eq!(shape.len(), 3, "{name} shape {shape:?}");
        assert_eq!(shape[2], 3);
        v.chunks_exact(shape[1] * 3)
            .map(|c| c.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect())
            .collect()
    }

    /// A `[1]` scalar.
    pub fn scalar_f32(&self, name: &str) -> f32 {
        let (_, v) = self.f32(name);
        assert_eq!(v.len(), 1);
        v[0]
    }

    pub fn scalar_f64(&self, name: &str) -> f64 {
        let (_, v) = self.f64(name);
        assert_eq!(v.len(), 1);
        v[0]
    }
}

pub fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-300)
}
