//! Quick single-shot timings (wall and thread CPU) of the point ops, for iterating without
//! criterion. `#[ignore]`d: `cargo test --release -p densepcr-model --test perf_smoke -- --ignored --nocapture`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::time::Instant;

use common::{Rng, shape_like};
use densepcr_model::Point;
use densepcr_model::loss::{
    ApproxOptions, approxmatch_emd, approxmatch_emd_with_grad, approxmatch_emd_with_grad_with,
    chamfer_squared, chamfer_squared_with_grad,
};
use densepcr_model::ops::{ball_query, farthest_point_sample};

fn cpu_ns() -> u64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|x| x.parse().ok()))
        .unwrap_or(0)
}

fn time<T>(name: &str, reps: usize, mut f: impl FnMut() -> T) {
    if let Ok(only) = std::env::var("PERF_ONLY")
        && !name.contains(only.as_str())
    {
        return;
    }
    let _ = f();
    let mut best = f64::INFINITY;
    let mut best_cpu = f64::INFINITY;
    for _ in 0..reps {
        let (t, c) = (Instant::now(), cpu_ns());
        std::hint::black_box(f());
        best = best.min(t.elapsed().as_secs_f64() * 1e3);
        best_cpu = best_cpu.min((cpu_ns() - c) as f64 * 1e-6);
    }
    println!(
        "{name:<40} best of {reps}: {best:8.3} ms wall, {best_cpu:8.3} ms cpu (calling thread)"
    );
}

fn pair(n: usize) -> (Vec<Point>, Vec<Point>) {
    let mut rng = Rng::new(7);
    let a = shape_like(&mut rng, n);
    let b = shape_like(&mut rng, n)
        .iter()
        .map(|p| [p[0] * 1.05 + 0.02, p[1] * 1.05 - 0.01, p[2] * 1.05 + 0.015])
        .collect();
    (a, b)
}

#[test]
#[ignore]
fn perf_smoke() {
    let (c4, _) = pair(4096);
    let (c1, _) = pair(1024);
    time("ball_query 4096 r0.05 k8", 50, || ball_query(&c4, &c4, 0.05, 8).unwrap());
    time("fps 1024", 10, || farthest_point_sample(&c1, 1024).unwrap());
    time("fps 4096", 5, || farthest_point_sample(&c4, 4096).unwrap());
    let (a16, b16) = pair(16384);
    time("chamfer_sq 16384²", 10, || chamfer_squared(&a16, &b16).unwrap());
    time("chamfer_sq+grad 16384²", 10, || chamfer_squared_with_grad(&a16, &b16).unwrap());
    let (a1, b1) = pair(1024);
    time("approxmatch 1024", 5, || approxmatch_emd(&a1, &b1).unwrap());
    time("approxmatch+grad 1024", 5, || approxmatch_emd_with_grad(&a1, &b1).unwrap());
    let one = ApproxOptions { threads: 1, ..ApproxOptions::default() };
    let mut rng = Rng::new(99);
    let b1n: Vec<Point> = b1.iter().map(|p| p.map(|x| x + 0.005 * rng.normal() as f32)).collect();
    time("approxmatch+grad 1024 (noisy b)", 5, || approxmatch_emd_with_grad(&a1, &b1n).unwrap());
    time("approxmatch+grad 1024 (1 thread)", 5, || {
        approxmatch_emd_with_grad_with(&a1, &b1, &one).unwrap()
    });
}
