//! Point-op, loss and metric benchmarks on shape-like clouds (sphere shell + box surface).
//! `cargo bench -p densepcr-model --bench points -- --quick`
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use densepcr_model::Point;
use densepcr_model::loss::{
    AuctionOptions, approxmatch_emd, approxmatch_emd_with_grad, chamfer_squared,
    chamfer_squared_with_grad, emd_auction,
};
use densepcr_model::metrics::renormalise_unit_box;
use densepcr_model::ops::{ball_query, farthest_point_sample};

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let u1 = self.next().max(1e-300);
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * self.next()).cos()
    }
}

/// Sphere shell + box surface in random order, optionally scaled/shifted with noise.
fn shape(seed: u64, n: usize, scale: f64, shift: [f64; 3], noise: f64) -> Vec<Point> {
    let mut r = Rng(seed);
    let ns = n * 5 / 8;
    let mut v: Vec<[f64; 3]> = Vec::with_capacity(n);
    for _ in 0..ns {
        let u = [r.normal(), r.normal(), r.normal()];
        let s = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt().max(1e-12);
        v.push([u[0] / s * 0.45, u[1] / s * 0.45 + 0.1, u[2] / s * 0.45]);
    }
    let size = [0.6, 0.12, 0.5];
    for _ in ns..n {
        let mut p = [r.next() - 0.5, r.next() - 0.5, r.next() - 0.5];
        let axis = ((r.next() * 3.0) as usize).min(2);
        p[axis] = if r.next() < 0.5 { -0.5 } else { 0.5 };
        v.push([p[0] * size[0], p[1] * size[1] - 0.42, p[2] * size[2]]);
    }
    for i in (1..n).rev() {
        let j = ((r.next() * (i + 1) as f64) as usize).min(i);
        v.swap(i, j);
    }
    v.iter()
        .map(|p| [0, 1, 2].map(|a| (p[a] * scale + shift[a] + noise * r.normal()) as f32))
        .collect()
}

fn pair(n: usize) -> (Vec<Point>, Vec<Point>) {
    (shape(1, n, 1.0, [0.0; 3], 0.0), shape(2, n, 1.05, [0.02, -0.01, 0.015], 0.005))
}

fn benches(c: &mut Criterion) {
    let cloud4096 = shape(3, 4096, 1.0, [0.0; 3], 0.0);
    c.bench_function("ball_query 4096 r0.05 k8", |bch| {
        bch.iter(|| ball_query(black_box(&cloud4096), &cloud4096, 0.05, 8).unwrap())
    });
    let cloud1024 = shape(4, 1024, 1.0, [0.0; 3], 0.0);
    c.bench_function("ball_query 1024 r0.1 k8", |bch| {
        bch.iter(|| ball_query(black_box(&cloud1024), &cloud1024, 0.1, 8).unwrap())
    });
    c.bench_function("fps 1024", |bch| {
        bch.iter(|| farthest_point_sample(black_box(&cloud1024), 1024).unwrap())
    });
    c.bench_function("fps 4096", |bch| {
        bch.iter(|| farthest_point_sample(black_box(&cloud4096), 4096).unwrap())
    });

    let (a16, b16) = pair(16384);
    c.bench_function("chamfer_sq 16384x16384", |bch| {
        bch.iter(|| chamfer_squared(black_box(&a16), &b16).unwrap())
    });
    c.bench_function("chamfer_sq+grad 16384x16384", |bch| {
        bch.iter(|| chamfer_squared_with_grad(black_box(&a16), &b16).unwrap())
    });

    let (a1, b1) = pair(1024);
    c.bench_function("approxmatch 1024 (cost)", |bch| {
        bch.iter(|| approxmatch_emd(black_box(&a1), &b1).unwrap())
    });
    c.bench_function("approxmatch 1024 (cost+grad)", |bch| {
        bch.iter(|| approxmatch_emd_with_grad(black_box(&a1), &b1).unwrap())
    });

    let (au, bu) = (renormalise_unit_box(&a1).unwrap(), renormalise_unit_box(&b1).unwrap());
    let opts = AuctionOptions::default();
    c.bench_function("eval emd auction 1024 (1% certified)", |bch| {
        bch.iter(|| emd_auction(black_box(&au), &bu, &opts).unwrap())
    });
    let (au16, bu16) = (renormalise_unit_box(&a16).unwrap(), renormalise_unit_box(&b16).unwrap());
    let mut g = c.benchmark_group("slow");
    g.sample_size(10).measurement_time(Duration::from_secs(10));
    g.bench_function("eval emd auction 16384 (1% certified)", |bch| {
        bch.iter(|| emd_auction(black_box(&au16), &bu16, &opts).unwrap())
    });
    g.finish();
}

criterion_group!(points, benches);
criterion_main!(points);
