//! Parity of the point ops, losses and metrics with the PyTorch reference's fixtures
//! (`shared/torch_ref/fixtures/{dense_stage,losses}.safetensors`). Missing fixtures fail loudly.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{Fixture, rel};
use densepcr_model::loss::emd_approx::{
    ApproxOptions, approxmatch_emd_with, approxmatch_emd_with_grad_with,
};
use densepcr_model::loss::{
    AuctionOptions, chamfer_metric, chamfer_squared, emd_auction, emd_exact,
};
use densepcr_model::metrics::renormalise_unit_box;
use densepcr_model::ops::{ball_query, farthest_point_sample};

#[test]
fn parity_ball_query_dense_stage() {
    let fx = Fixture::load("dense_stage.safetensors");
    let clouds = fx.clouds("input.points");
    let (ishape, idx) = fx.i32("ball.idx");
    let (_, count) = fx.i32("ball.count");
    assert_eq!(ishape, vec![2, 1024, 8]);
    for (b, cloud) in clouds.iter().enumerate() {
        let bq = ball_query(cloud, cloud, 0.1, 8).unwrap();
        let want: Vec<u32> =
            idx[b * 1024 * 8..(b + 1) * 1024 * 8].iter().map(|&v| v as u32).collect();
        let want_c: Vec<u32> = count[b * 1024..(b + 1) * 1024].iter().map(|&v| v as u32).collect();
        assert_eq!(bq.count, want_c, "ball.count, batch {b}");
        assert_eq!(bq.idx, want, "ball.idx, batch {b}");
    }
}

#[test]
fn parity_fps_dense_stage() {
    let fx = Fixture::load("dense_stage.safetensors");
    let clouds = fx.clouds("input.points");
    let (shape, idx) = fx.i32("fps.idx");
    assert_eq!(shape, vec![2, 1024]);
    for (b, cloud) in clouds.iter().enumerate() {
        let got = farthest_point_sample(cloud, 1024).unwrap();
        let want: Vec<u32> = idx[b * 1024..(b + 1) * 1024].iter().map(|&v| v as u32).collect();
        assert_eq!(got, want, "fps.idx, batch {b}");
    }
}

fn pair(fx: &Fixture, n: usize, unit: bool) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
    let sfx = if unit { "_unit" } else { "" };
    let a = fx.clouds(&format!("l{n}.a{sfx}")).remove(0);
    let b = fx.clouds(&format!("l{n}.b{sfx}")).remove(0);
    (a, b)
}

#[test]
fn parity_renormalise_unit_box() {
    let fx = Fixture::load("losses.safetensors");
    for n in [1024, 4096] {
        for which in ["a", "b"] {
            let raw = fx.clouds(&format!("l{n}.{which}")).remove(0);
            let want = fx.clouds(&format!("l{n}.{which}_unit")).remove(0);
            let got = renormalise_unit_box(&raw).unwrap();
            let worst = got
                .iter()
                .flatten()
                .zip(want.iter().flatten())
                .map(|(x, y)| (x - y).abs())
                .fold(0.0f32, f32::max);
            assert!(worst <= 1e-7, "l{n}.{which}_unit: max |diff| {worst}");
        }
    }
}

#[test]
fn parity_chamfer_sq_and_metric() {
    let fx = Fixture::load("losses.safetensors");
    for n in [1024, 4096] {
        let (a, b) = pair(&fx, n, false);
        let got = chamfer_squared(&a, &b).unwrap() as f64;
        let want = fx.scalar_f32(&format!("l{n}.chamfer_sq")) as f64;
        let want64 = fx.scalar_f64(&format!("l{n}.chamfer_sq_f64"));
        assert!(rel(got, want) < 1e-6, "l{n}.chamfer_sq: {got} vs {want}");
        assert!(rel(got, want64) < 1e-6, "l{n}.chamfer_sq_f64: {got} vs {want64}");
        let (au, bu) = pair(&fx, n, true);
        let got = 100.0 * chamfer_metric(&au, &bu).unwrap() as f64;
        let want = fx.scalar_f32(&format!("l{n}.chamfer_metric_x100")) as f64;
        let want64 = fx.scalar_f64(&format!("l{n}.chamfer_metric_x100_f64"));
        assert!(rel(got, want) < 1e-6, "l{n}.chamfer_metric_x100: {got} vs {want}");
        assert!(rel(got, want64) < 1e-6, "l{n}.chamfer_metric_x100_f64: {got} vs {want64}");
    }
}

#[test]
fn parity_approxmatch_cost() {
    let fx = Fixture::load("losses.safetensors");
    for n in [1024, 4096] {
        for unit in [false, true] {
            let (a, b) = pair(&fx, n, unit);
            let key = format!("l{n}.approxmatch_cost{}", if unit { "_unit" } else { "" });
            let want = fx.scalar_f32(&key) as f64;
            let want64 = fx.scalar_f64(&format!("{key}_f64"));
            let opts = ApproxOptions::default();
            let got = approxmatch_emd_with(&a, &b, &opts).unwrap() as f64;
            eprintln!(
                "{key}: ours {got:.7}, torch f32 {want:.7} (rel {:.2e}), f64 {want64:.7} (rel {:.2e})",
                rel(got, want),
                rel(got, want64)
            );
            assert!(rel(got, want) < 1e-5, "{key}: {got} vs {want}");
            assert!(rel(got, want64) < 1e-5, "{key}_f64: {got} vs {want64}");
            if n == 1024 {
                // The fused gradient pass and the uncached (recompute) path give the same cost.
                let g = approxmatch_emd_with_grad_with(&a, &b, &opts).unwrap();
                assert!(rel(g.cost as f64, got) < 1e-6);
                let nocache = ApproxOptions { threads: 1, max_cache_bytes: 0, simd: true };
                let c2 = approxmatch_emd_with(&a, &b, &nocache).unwrap() as f64;
                assert!(rel(c2, got) < 1e-6, "uncached {c2} vs cached {got}");
            }
        }
    }
}

#[test]
fn parity_emd_exact_pot() {
    let fx = Fixture::load("losses.safetensors");
    let (au, bu) = pair(&fx, 1024, true);
    let want = fx.scalar_f64("l1024.emd_exact_unit");
    let exact = emd_exact(&au, &bu).unwrap();
    eprintln!("emd_exact_unit: ours {:.12}, POT {want:.12}", exact.mean());
    assert!(rel(exact.mean(), want) < 1e-9, "exact EMD (unit) {} vs POT {want}", exact.mean());
    let (_, m) = fx.i32("l1024.emd_exact_match_unit");
    let pot: Vec<u32> = m.iter().map(|&v| v as u32).collect();
    let same = pot.iter().zip(&exact.assignment).filter(|(x, y)| x == y).count();
    eprintln!("assignment agrees with POT's on {same}/1024 points");
    assert_eq!(exact.assignment, pot, "the optimal bijection is unique here; ours must be POT's");
    let (a, b) = pair(&fx, 1024, false);
    let raw = emd_exact(&a, &b).unwrap();
    let want_raw = fx.scalar_f64("l1024.emd_exact");
    assert!(rel(raw.mean(), want_raw) < 1e-9, "exact EMD (raw) {} vs POT {want_raw}", raw.mean());
}

#[test]
fn parity_emd_auction_within_certified_gap() {
    let fx = Fixture::load("losses.safetensors");
    let want = fx.scalar_f64("l1024.emd_exact_unit");
    let (au, bu) = pair(&fx, 1024, true);
    let opts = AuctionOptions::default();
    let r = emd_auction(&au, &bu, &opts).unwrap();
    let gap = r.certified_gap();
    let actual = (r.mean() - want) / want;
    eprintln!(
        "auction 1024: mean {:.6} vs exact {want:.6}: actual gap {actual:.3e}, certified {gap:.3e}, phases {}, bids {}",
        r.mean(),
        r.phases,
        r.bids
    );
    assert!(gap <= opts.rel_gap, "certified gap {gap}");
    assert!(r.lower_bound / 1024.0 <= want * (1.0 + 1e-9), "the lower bound is a lower bound");
    assert!(actual >= -1e-9 && actual <= gap + 1e-9, "the certificate holds against POT");
    let mut sorted = r.assignment.clone();
    sorted.sort_unstable();
    assert_eq!(sorted, (0..1024).collect::<Vec<u32>>(), "a bijection");
}
