//! Losses against independent references: Chamfer (f64 brute force, finite differences),
//! approxmatch (a scalar f64 transcription of the torch reference, finite differences of the
//! matched cost), exact EMD (brute-force permutations), the certified auction.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::needless_range_loop)]

mod common;

use common::{Rng, cube, shape_like};
use densepcr_model::Point;
use densepcr_model::loss::emd_approx::{
    ApproxOptions, approx_match_with, approxmatch_emd_with, approxmatch_emd_with_grad_with,
};
use densepcr_model::loss::{
    AuctionOptions, approx_match, approxmatch_emd, approxmatch_emd_with_grad, chamfer_metric,
    chamfer_squared, chamfer_squared_with_grad, emd_auction, emd_brute_force, emd_exact,
    match_cost, match_cost_grad, nn_pairs,
};
use proptest::prelude::*;

fn d2_64(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
}

fn to64(p: &[Point]) -> Vec<[f64; 3]> {
    p.iter().map(|q| q.map(|x| x as f64)).collect()
}

/// f64 brute-force Chamfer: (squared loss, metric).
fn chamfer_ref(a: &[[f64; 3]], b: &[[f64; 3]]) -> (f64, f64) {
    let fwd: Vec<f64> =
        a.iter().map(|p| b.iter().map(|q| d2_64(p, q)).fold(f64::INFINITY, f64::min)).collect();
    let bwd: Vec<f64> =
        b.iter().map(|q| a.iter().map(|p| d2_64(p, q)).fold(f64::INFINITY, f64::min)).collect();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let sq: Vec<f64> = fwd.iter().map(|d| d.sqrt()).collect();
    let sqb: Vec<f64> = bwd.iter().map(|d| d.sqrt()).collect();
    (mean(&fwd) + mean(&bwd), mean(&sq) + mean(&sqb))
}

#[test]
fn chamfer_matches_brute_force() {
    let mut rng = Rng::new(21);
    for &(n, m) in &[(1, 1), (1, 50), (37, 5), (1000, 700), (3000, 3000)] {
        let a = shape_like(&mut rng, n);
        let b = cube(&mut rng, m, 0.6);
        let (sq, met) = chamfer_ref(&to64(&a), &to64(&b));
        let got_sq = chamfer_squared(&a, &b).unwrap() as f64;
        let got_met = chamfer_metric(&a, &b).unwrap() as f64;
        assert!((got_sq - sq).abs() <= 1e-6 * sq, "n {n} m {m}: {got_sq} vs {sq}");
        assert!((got_met - met).abs() <= 1e-6 * met, "n {n} m {m}: {got_met} vs {met}");
        // The nearest neighbours themselves (no ties in random clouds).
        let nn = nn_pairs(&a, &b).unwrap();
        for (i, p) in a.iter().enumerate().step_by(7) {
            let best = (0..m)
                .min_by(|&x, &y| {
                    densepcr_model::ops::sq_dist(p, &b[x])
                        .total_cmp(&densepcr_model::ops::sq_dist(p, &b[y]))
                })
                .unwrap();
            assert_eq!(
                densepcr_model::ops::sq_dist(p, &b[nn.ab_idx[i] as usize]),
                densepcr_model::ops::sq_dist(p, &b[best])
            );
        }
    }
}

#[test]
fn chamfer_gradient_finite_differences() {
    let mut rng = Rng::new(22);
    let a = cube(&mut rng, 20, 0.5);
    let b = cube(&mut rng, 15, 0.5);
    let g = chamfer_squared_with_grad(&a, &b).unwrap();
    let (a64, b64) = (to64(&a), to64(&b));
    let h = 1e-6;
    let mut worst = 0.0f64;
    for which in 0..2 {
        let n = if which == 0 { a.len() } else { b.len() };
        for i in 0..n {
            for c in 0..3 {
                let (mut ap, mut bp, mut am, mut bm) =
                    (a64.clone(), b64.clone(), a64.clone(), b64.clone());
                if which == 0 {
                    ap[i][c] += h;
                    am[i][c] -= h;
                } else {
                    bp[i][c] += h;
                    bm[i][c] -= h;
                }
                let fd = (chamfer_ref(&ap, &bp).0 - chamfer_ref(&am, &bm).0) / (2.0 * h);
                let an = if which == 0 { g.grad_a[i][c] } else { g.grad_b[i][c] } as f64;
                worst = worst.max((fd - an).abs());
            }
        }
    }
    assert!(worst < 1e-5, "max |fd - analytic| = {worst}");
}

/// A scalar f64 transcription of `approxmatch_emd(..., d2="diff")` in densepcr_ref.py.
fn approxmatch_ref(x: &[[f64; 3]], y: &[[f64; 3]]) -> (f64, Vec<Vec<f64>>) {
    let (n, m) = (x.len(), y.len());
    let (ml, mr) = if n >= m { (1.0, n as f64 / m as f64) } else { (m as f64 / n as f64, 1.0) };
    let d2: Vec<Vec<f64>> = x.iter().map(|p| y.iter().map(|q| d2_64(p, q)).collect()).collect();
    let mut rem_l = vec![ml; n];
    let mut rem_r = vec![mr; m];
    let mut mt = vec![vec![0.0; m]; n];
    let mut cost = 0.0;
    for j in (-2..=7).rev() {
        let level = if j == -2 { 0.0 } else { -(4f64.powi(j)) };
        let e: Vec<Vec<f64>> =
            d2.iter().map(|r| r.iter().map(|&d| (level * d).exp()).collect()).collect();
        let ratio_l: Vec<f64> = (0..n)
            .map(|k| rem_l[k] / ((0..m).map(|l| e[k][l] * rem_r[l]).sum::<f64>() + 1e-9))
            .collect();
        let mut ratio_r = vec![0.0; m];
        for l in 0..m {
            let sumr = rem_r[l] * (0..n).map(|k| e[k][l] * ratio_l[k]).sum::<f64>();
            ratio_r[l] = (rem_r[l] / (sumr + 1e-9)).min(1.0) * rem_r[l];
            rem_r[l] = (rem_r[l] - sumr).max(0.0);
        }
        for k in 0..n {
            let mut s = 0.0;
            for l in 0..m {
                let w = e[k][l] * ratio_l[k] * ratio_r[l];
                mt[k][l] += w;
                s += w;
                cost += w * d2[k][l].sqrt();
            }
            rem_l[k] = (rem_l[k] - s).max(0.0);
        }
    }
    (cost, mt)
}

#[test]
fn approxmatch_matches_reference_transcription() {
    let mut rng = Rng::new(23);
    for &(n, m, s) in
        &[(1, 1, 0.3), (50, 50, 0.3), (40, 60, 0.2), (60, 40, 0.2), (17, 33, 1.0), (200, 200, 0.05)]
    {
        let a = cube(&mut rng, n, s);
        let b = cube(&mut rng, m, s);
        let (want, wmt) = approxmatch_ref(&to64(&a), &to64(&b));
        for opts in [
            ApproxOptions { threads: 1, max_cache_bytes: 0, simd: true },
            ApproxOptions { threads: 2, max_cache_bytes: usize::MAX, simd: true },
        ] {
            let got = approxmatch_emd_with(&a, &b, &opts).unwrap() as f64;
            assert!(
                (got - want).abs() <= 2e-5 * want.abs().max(1e-6),
                "n {n} m {m}: {got} vs {want}"
            );
            let mt = approx_match_with(&a, &b, &opts).unwrap();
            let worst = (0..n)
                .flat_map(|k| (0..m).map(move |l| (k, l)))
                .map(|(k, l)| (mt.data[k * m + l] as f64 - wmt[k][l]).abs())
                .fold(0.0, f64::max);
            // f32 vs f64: at level -4^7 a 1e-7 error in d2 moves exp() by 0.16 %, hence the looser bound.
            assert!(worst < 2e-4, "n {n} m {m}: match differs by {worst}");
        }
    }
}

#[test]
fn approxmatch_avx2_build_is_bit_identical() {
    // The AVX2 build of the loops must be the baseline build bit for bit (same operations, same
    // order): cost, gradient and match, cached and uncached, 1 and 2 workers, ragged sizes.
    let mut rng = Rng::new(31);
    for &(n, m) in &[(1usize, 1usize), (37, 53), (300, 300), (1024, 1024)] {
        let a = shape_like(&mut rng, n);
        let b = shape_like(&mut rng, m);
        for (threads, max_cache_bytes) in [(1, 0), (2, usize::MAX)] {
            let plain = ApproxOptions { threads, max_cache_bytes, simd: false };
            let simd = ApproxOptions { simd: true, ..plain };
            let (g0, g1) = (
                approxmatch_emd_with_grad_with(&a, &b, &plain).unwrap(),
                approxmatch_emd_with_grad_with(&a, &b, &simd).unwrap(),
            );
            assert_eq!(
                g0.cost.to_bits(),
                g1.cost.to_bits(),
                "n {n} m {m}: cost {} vs {}",
                g0.cost,
                g1.cost
            );
            assert!(
                g0.grad_a
                    .iter()
                    .flatten()
                    .zip(g1.grad_a.iter().flatten())
                    .all(|(x, y)| x.to_bits() == y.to_bits()),
                "n {n}: grad_a"
            );
            assert!(
                g0.grad_b
                    .iter()
                    .flatten()
                    .zip(g1.grad_b.iter().flatten())
                    .all(|(x, y)| x.to_bits() == y.to_bits()),
                "n {n}: grad_b"
            );
            if n <= 300 {
                let (m0, m1) = (
                    approx_match_with(&a, &b, &plain).unwrap(),
                    approx_match_with(&a, &b, &simd).unwrap(),
                );
                assert!(
                    m0.data.iter().zip(&m1.data).all(|(x, y)| x.to_bits() == y.to_bits()),
                    "n {n}: match"
                );
            }
        }
    }
}

#[test]
fn approxmatch_match_is_a_sub_coupling() {
    let mut rng = Rng::new(24);
    let a = shape_like(&mut rng, 300);
    let b = shape_like(&mut rng, 300);
    let mt = approx_match(&a, &b).unwrap();
    let m = b.len();
    for k in 0..a.len() {
        let row: f32 = mt.data[k * m..(k + 1) * m].iter().sum();
        assert!(row <= 1.0 + 1e-4, "row {k} mass {row}");
    }
    for l in 0..m {
        let col: f32 = (0..a.len()).map(|k| mt.data[k * m + l]).sum();
        assert!(col <= 1.0 + 1e-4, "column {l} mass {col}");
    }
    let total: f32 = mt.data.iter().sum();
    assert!(total > 0.95 * 300.0, "most mass is matched: {total}");
    let c1 = match_cost(&a, &b, &mt).unwrap();
    let c2 = approxmatch_emd(&a, &b).unwrap();
    assert!((c1 - c2).abs() <= 1e-5 * c2, "{c1} vs {c2}");
}

#[test]
fn approxmatch_gradient_finite_differences() {
    let mut rng = Rng::new(25);
    let a = cube(&mut rng, 24, 0.3);
    let b = cube(&mut rng, 18, 0.3);
    let mt = approx_match(&a, &b).unwrap();
    let (ga, gb) = match_cost_grad(&a, &b, &mt).unwrap();
    // The fused pass gives the same gradient as matchcostgrad on the stored match.
    let fused = approxmatch_emd_with_grad(&a, &b).unwrap();
    let fused1 = approxmatch_emd_with_grad_with(
        &a,
        &b,
        &ApproxOptions { threads: 1, max_cache_bytes: 0, simd: true },
    )
    .unwrap();
    for (x, y) in ga
        .iter()
        .flatten()
        .zip(fused.grad_a.iter().flatten())
        .chain(gb.iter().flatten().zip(fused.grad_b.iter().flatten()))
    {
        assert!((x - y).abs() < 1e-5, "{x} vs {y}");
    }
    assert_eq!(fused.grad_a.len(), fused1.grad_a.len());
    for (x, y) in fused.grad_a.iter().flatten().zip(fused1.grad_a.iter().flatten()) {
        assert!((x - y).abs() < 1e-5);
    }
    // Finite differences of Σ M_kl |a_k - b_l| with M held constant (the CUDA matchcostgrad).
    let (m, a64, b64) = (b.len(), to64(&a), to64(&b));
    let cost = |x: &[[f64; 3]], y: &[[f64; 3]]| {
        let mut c = 0.0;
        for k in 0..x.len() {
            for l in 0..y.len() {
                c += mt.data[k * m + l] as f64 * d2_64(&x[k], &y[l]).sqrt();
            }
        }
        c
    };
    let h = 1e-6;
    let mut worst = 0.0f64;
    for k in 0..a.len() {
        for c in 0..3 {
            let (mut p, mut q) = (a64.clone(), a64.clone());
            p[k][c] += h;
            q[k][c] -= h;
            worst =
                worst.max(((cost(&p, &b64) - cost(&q, &b64)) / (2.0 * h) - ga[k][c] as f64).abs());
        }
    }
    for l in 0..b.len() {
        for c in 0..3 {
            let (mut p, mut q) = (b64.clone(), b64.clone());
            p[l][c] += h;
            q[l][c] -= h;
            worst =
                worst.max(((cost(&a64, &p) - cost(&a64, &q)) / (2.0 * h) - gb[l][c] as f64).abs());
        }
    }
    assert!(worst < 1e-4, "max |fd - analytic| = {worst}");
}

#[test]
fn exact_emd_matches_brute_force() {
    let mut rng = Rng::new(26);
    for n in 1..=7 {
        for _ in 0..20 {
            let a = cube(&mut rng, n, 1.0);
            let b = cube(&mut rng, n, 1.0);
            let bf = emd_brute_force(&a, &b).unwrap();
            let ex = emd_exact(&a, &b).unwrap();
            assert!(
                (bf.total - ex.total).abs() <= 1e-12 * bf.total.max(1.0),
                "n {n}: {} vs {}",
                ex.total,
                bf.total
            );
            let au = emd_auction(&a, &b, &AuctionOptions::default()).unwrap();
            assert!(
                au.total <= bf.total * (1.0 + au.certified_gap()) + 1e-12,
                "auction within its certificate"
            );
            assert!(au.lower_bound <= bf.total + 1e-12, "certificate lower bound");
            assert!(au.certified_gap() <= 0.01);
        }
    }
}

#[test]
fn exact_emd_with_duplicates_and_ties() {
    // Two copies of the same cloud, reordered: EMD 0. A lattice: many equal-cost optima.
    let mut rng = Rng::new(27);
    let a = cube(&mut rng, 300, 1.0);
    let mut b = a.clone();
    for i in (1..b.len()).rev() {
        let j = rng.below(i + 1);
        b.swap(i, j);
    }
    assert!(emd_exact(&a, &b).unwrap().total < 1e-12);
    let au = emd_auction(&a, &b, &AuctionOptions::default()).unwrap();
    assert!(au.total <= 1e-9, "auction on identical clouds: {}", au.total);
    let lat: Vec<Point> = (0..6).map(|i| [i as f32, 0.0, 0.0]).collect();
    let shifted: Vec<Point> = (0..6).map(|i| [i as f32 + 0.5, 0.0, 0.0]).collect();
    let bf = emd_brute_force(&lat, &shifted).unwrap();
    assert!((bf.total - 3.0).abs() < 1e-12);
    assert!((emd_exact(&lat, &shifted).unwrap().total - 3.0).abs() < 1e-12);
    let dup = vec![[0.5f32, 0.5, 0.5]; 5];
    let bf = emd_brute_force(&dup, &lat[..5]).unwrap();
    assert!((emd_exact(&dup, &lat[..5]).unwrap().total - bf.total).abs() < 1e-12);
}

#[test]
fn auction_tight_gap_reaches_exact() {
    let mut rng = Rng::new(28);
    for &n in &[10usize, 100, 400] {
        let a = shape_like(&mut rng, n);
        let b = cube(&mut rng, n, 0.5);
        let ex = emd_exact(&a, &b).unwrap();
        for rel_gap in [0.01, 1e-3, 1e-5] {
            let au = emd_auction(
                &a,
                &b,
                &AuctionOptions { rel_gap, max_phases: 60, ..AuctionOptions::default() },
            )
            .unwrap();
            let actual = (au.total - ex.total) / ex.total;
            assert!(actual >= -1e-12, "never below the optimum");
            assert!(
                au.certified_gap() <= rel_gap,
                "n {n}: certified {} > {rel_gap}",
                au.certified_gap()
            );
            assert!(actual <= au.certified_gap() + 1e-12, "n {n}: the certificate holds");
            assert!(au.lower_bound <= ex.total * (1.0 + 1e-12));
        }
    }
}

#[test]
fn auction_dense_and_tree_bids_are_both_certified() {
    // The dense-matrix bids (n <= dense_max_points) and the tree bids must each end inside their
    // certificate of the exact optimum; odd sizes exercise the scan's tail, duplicates its ties.
    let mut rng = Rng::new(29);
    for &n in &[2usize, 9, 101, 400] {
        let a = shape_like(&mut rng, n);
        let mut b = cube(&mut rng, n, 0.5);
        for i in (0..n).step_by(7) {
            b[i] = b[0];
        }
        let ex = emd_exact(&a, &b).unwrap();
        for rel_gap in [0.01, 1e-4] {
            for dense_max_points in [0, 1024] {
                let opts = AuctionOptions {
                    rel_gap,
                    max_phases: 60,
                    dense_max_points,
                    ..AuctionOptions::default()
                };
                let au = emd_auction(&a, &b, &opts).unwrap();
                let actual = (au.total - ex.total) / ex.total;
                assert!(actual >= -1e-12, "n {n} dense {dense_max_points}: below the optimum");
                assert!(
                    au.certified_gap() <= rel_gap,
                    "n {n} dense {dense_max_points}: certified {} > {rel_gap}",
                    au.certified_gap()
                );
                assert!(
                    actual <= au.certified_gap() + 1e-12,
                    "n {n} dense {dense_max_points}: certificate broken"
                );
                assert!(au.lower_bound <= ex.total * (1.0 + 1e-12));
                let mut seen = vec![false; n];
                for &j in &au.assignment {
                    assert!(!std::mem::replace(&mut seen[j as usize], true), "not a bijection");
                }
            }
        }
    }
}

#[test]
fn loss_errors() {
    let a = vec![[0.0f32; 3]; 3];
    assert!(chamfer_squared(&[], &a).is_err());
    assert!(chamfer_squared(&a, &[[f32::NAN, 0.0, 0.0]]).is_err());
    assert!(approxmatch_emd(&a, &[]).is_err());
    assert!(emd_exact(&a, &a[..2]).is_err());
    assert!(emd_auction(&a, &a[..2], &AuctionOptions::default()).is_err());
    assert!(
        emd_auction(&a, &a, &AuctionOptions { eps_scale: 1.0, ..AuctionOptions::default() })
            .is_err()
    );
    assert!(emd_brute_force(&[[0.0; 3]; 10], &[[0.0; 3]; 10]).is_err());
    let mt = approx_match(&a, &a).unwrap();
    assert!(match_cost(&a, &a[..2], &mt).is_err());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn prop_exact_emd_is_optimal(pts in prop::collection::vec(((-1.0f32..1.0), (-1.0f32..1.0), (-1.0f32..1.0)), 2..14)) {
        let n = pts.len() / 2;
        let a: Vec<Point> = pts[..n].iter().map(|&(x, y, z)| [x, y, z]).collect();
        let b: Vec<Point> = pts[n..2 * n].iter().map(|&(x, y, z)| [x, y, z]).collect();
        let bf = emd_brute_force(&a, &b).unwrap();
        let ex = emd_exact(&a, &b).unwrap();
        prop_assert!((bf.total - ex.total).abs() <= 1e-12 * bf.total.max(1.0));
        let mut s = ex.assignment.clone();
        s.sort_unstable();
        prop_assert_eq!(s, (0..n as u32).collect::<Vec<_>>());
    }
}

#[test]
fn exp_f32_accuracy() {
    use densepcr_model::loss::emd_approx::exp_f32;
    assert_eq!(exp_f32(0.0), 1.0, "level 0 must give exactly 1");
    assert_eq!(exp_f32(-87.31), 0.0, "near-subnormal results flush to 0");
    assert_eq!(exp_f32(-1e30), 0.0);
    let mut worst = 0.0f64;
    let mut x = -87.29f32;
    while x < 88.0 {
        let want = (x as f64).exp();
        let got = exp_f32(x) as f64;
        let ulp = (want as f32).to_bits();
        let ulp = (f32::from_bits(ulp + 1) as f64 - f32::from_bits(ulp) as f64).abs();
        worst = worst.max((got - want).abs() / ulp);
        x += 0.000_731;
    }
    eprintln!("exp_f32: max error {worst:.3} ulp on [-87.3, 88]");
    assert!(worst <= 2.0, "max error {worst} ulp");
}
