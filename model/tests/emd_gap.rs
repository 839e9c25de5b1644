//! Measures the auction EMD against the exact Hungarian (and its own certificate) at several
//! sizes. `#[ignore]`d (slow in debug): run with
//! `cargo test --release -p densepcr-model --test emd_gap -- --ignored --nocapture`
//! (`EMD_GAP_SIZES=256,1024,...`, `EMD_GAP_EXACT_MAX=4096`; `emd_gap_16384_exact` runs the exact
//! solver at 16384 points, ~4-5 minutes).
//!
//! Measured 2026-12-13 on the shared 2-vCPU dev machine (Intel Xeon, other jobs running, so the
//! times are ±30 %), default `AuctionOptions` (certified target 1 %), unit-box shape-like clouds
//! (sphere shell + box surface; b = a-like cloud ×1.05, shifted, σ 0.005 noise):
//!
//! | n | auction ms | EMD×100 auction | EMD×100 exact | actual gap | certified gap |
//! |---|---|---|---|---|---|
//! | 256 | 1.7–2.1 | 9.67478 / 10.19083 | 9.67293 / 10.18780 | 1.9e-4 / 3.0e-4 | 8.9e-3 / 7.6e-3 |
//! | 1024 | 20.7–21.1 | 5.45852 / 5.37944 | 5.45664 / 5.37766 | 3.4e-4 / 3.3e-4 | 7.7e-3 / 7.8e-3 |
//! | 2048 | 43–50 | 3.65064 / 3.71319 | 3.64937 / 3.71173 | 3.5e-4 / 3.9e-4 | 9.2e-3 / 8.7e-3 |
//! | 4096 | 94–123 | 2.73935 / 2.84337 | 2.73809 / 2.84226 | 4.6e-4 / 3.9e-4 | 9.6e-3 / 8.7e-3 |
//! | 16384 | 810–910 | 2.06511 (seed 11) | 2.063781 (259 s) | 6.4e-4 | 8.7e-3 |
//!
//! 2026-12-17, AMD EPYC 2 vCPU, with the dense f32 bids at n ≤ 1024 (the two tests of this file
//! running side by side): n = 1024 seeds 11 / 12: 17.1 / 14.7 ms, 24051 / 28278 bids, EMD×100
//! 5.45745 / 5.37878, certified 6.0e-3 / 6.3e-3, actual 1.5e-4 / 2.1e-4 (exact 5.45664 / 5.37766).
//!
//! With `rel_gap = 0.002`: certified 1.2–1.6e-3, actual 3.0e-5 at 16384 (seed 11), 1.1–1.3 s.
//! The POT fixture (l1024 unit clouds): auction 5.1403 vs POT exact 5.1395 ×100 (actual gap 1.6e-4,
//! certified 8.7e-3, 18460 bids).

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::time::Instant;

use common::{Rng, shape_like};
use densepcr_model::Point;
use densepcr_model::loss::{AuctionOptions, emd_auction, emd_exact};
use densepcr_model::metrics::renormalise_unit_box;

/// CPU time of the calling thread (ns), from /proc/thread-self/schedstat: robust on a shared machine.
pub fn thread_cpu_ns() -> u64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|x| x.parse().ok()))
        .unwrap_or(0)
}

fn pair(seed: u64, n: usize) -> (Vec<Point>, Vec<Point>) {
    let mut rng = Rng::new(seed);
    let a = shape_like(&mut rng, n);
    let b: Vec<Point> = shape_like(&mut rng, n)
        .iter()
        .map(|p| {
            [
                p[0] * 1.05 + 0.02 + 0.005 * rng.normal() as f32,
                p[1] * 1.05 - 0.01 + 0.005 * rng.normal() as f32,
                p[2] * 1.05 + 0.015 + 0.005 * rng.normal() as f32,
            ]
        })
        .collect();
    (renormalise_unit_box(&a).unwrap(), renormalise_unit_box(&b).unwrap())
}

#[test]
#[ignore]
fn emd_gap_table() {
    let sizes: Vec<usize> = std::env::var("EMD_GAP_SIZES")
        .ok()
        .map(|s| s.split(',').filter_map(|x| x.trim().parse().ok()).collect())
        .unwrap_or_else(|| vec![256, 1024, 2048, 4096, 16384]);
    let exact_max: usize =
        std::env::var("EMD_GAP_EXACT_MAX").ok().and_then(|s| s.parse().ok()).unwrap_or(4096);
    println!(
        "| n | seed | rel_gap target | auction ms | phases | bids | auction mean×100 | certified gap | exact ms | exact mean×100 | actual gap |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for &n in &sizes {
        for seed in [11u64, 12] {
            let (a, b) = pair(seed, n);
            for rel_gap in [0.01, 0.002] {
                let opts = AuctionOptions { rel_gap, ..AuctionOptions::default() };
                let t = Instant::now();
                let r = emd_auction(&a, &b, &opts).unwrap();
                let ta = t.elapsed().as_secs_f64() * 1e3;
                let (te, em, actual) = if n <= exact_max && rel_gap == 0.01 {
                    let t = Instant::now();
                    let e = emd_exact(&a, &b).unwrap();
                    let te = t.elapsed().as_secs_f64() * 1e3;
                    (
                        format!("{te:.0}"),
                        format!("{:.5}", 100.0 * e.mean()),
                        format!("{:.2e}", (r.total - e.total) / e.total),
                    )
                } else {
                    ("-".into(), "-".into(), "-".into())
                };
                println!(
                    "| {n} | {seed} | {rel_gap} | {ta:.1} | {} | {} | {:.5} | {:.2e} | {te} | {em} | {actual} |",
                    r.phases,
                    r.bids,
                    100.0 * r.mean(),
                    r.certified_gap()
                );
            }
        }
    }
}

#[test]
#[ignore]
fn emd_tune() {
    let n: usize = std::env::var("EMD_TUNE_N").ok().and_then(|s| s.parse().ok()).unwrap_or(1024);
    let (a, b) = pair(11, n);
    for eps0 in [2.0, 3.0, 6.0, 10.0] {
        for scale in [6.0, 8.0, 10.0] {
            let opts =
                AuctionOptions { eps0_factor: eps0, eps_scale: scale, ..AuctionOptions::default() };
            let t = Instant::now();
            let r = emd_auction(&a, &b, &opts).unwrap();
            println!(
                "n {n} eps0 {eps0} scale {scale}: {:.1} ms, phases {}, bids {} {:?}, gap {:.2e}",
                t.elapsed().as_secs_f64() * 1e3,
                r.phases,
                r.bids,
                r.phase_bids,
                r.certified_gap()
            );
        }
    }
}

#[test]
#[ignore]
fn emd_timing() {
    for n in [1024usize, 16384] {
        let (a, b) = pair(11, n);
        for _ in 0..2 {
            let t = Instant::now();
            let c0 = thread_cpu_ns();
            let r = emd_auction(&a, &b, &AuctionOptions::default()).unwrap();
            let cpu = (thread_cpu_ns() - c0) as f64 * 1e-6;
            println!(
                "n {n}: {:.1} ms wall, {cpu:.1} ms cpu, phases {}, bids {} {:?}, gap {:.2e}",
                t.elapsed().as_secs_f64() * 1e3,
                r.phases,
                r.bids,
                r.phase_bids,
                r.certified_gap()
            );
        }
    }
}

/// The exact EMD at 16384 points (Hungarian, O(n) memory, several minutes) against the auction.
#[test]
#[ignore]
fn emd_gap_16384_exact() {
    let seed: u64 = std::env::var("EMD_GAP_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(11);
    let (a, b) = pair(seed, 16384);
    let t = Instant::now();
    let e = emd_exact(&a, &b).unwrap();
    let te = t.elapsed().as_secs_f64();
    for rel_gap in [0.01, 0.002] {
        let r =
            emd_auction(&a, &b, &AuctionOptions { rel_gap, ..AuctionOptions::default() }).unwrap();
        println!(
            "16384 seed {seed}: exact mean×100 {:.6} ({te:.0} s); auction(rel_gap {rel_gap}) mean×100 {:.6}, certified {:.2e}, actual {:.2e}",
            100.0 * e.mean(),
            100.0 * r.mean(),
            r.certified_gap(),
            (r.total - e.total) / e.total
        );
    }
}
