//! Metrics: unit-box renormalisation, Horn's best-fit rotation, ICP, per-category means, and the
//! full evaluation on the torch fixture's clouds (parity with its Chamfer metric and POT EMD).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::needless_range_loop)]

mod common;

use common::{Fixture, Rng, rel, shape_like};
use densepcr_model::Point;
use densepcr_model::metrics::{
    CloudMetrics, EmdSolver, EvalOptions, IcpMode, IcpOptions, RigidTransform, best_fit_transform,
    chamfer_x100, evaluate, fscore, icp, icp_align, jacobi_eigen_sym4, mean_over_categories,
    per_category_means, percentile, renormalise_box, renormalise_unit_box,
};

fn random_rotation(rng: &mut Rng, max_angle: f64) -> [[f64; 3]; 3] {
    let axis = [rng.normal(), rng.normal(), rng.normal()];
    let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
    let [x, y, z] = axis.map(|v| v / n);
    let th = rng.range(-max_angle, max_angle);
    let (s, c) = th.sin_cos();
    let t = 1.0 - c;
    [
        [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
        [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
        [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
    ]
}

fn det3(r: &[[f64; 3]; 3]) -> f64 {
    r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
        - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
        + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0])
}

#[test]
fn renormalise_box_geometry() {
    let mut rng = Rng::new(31);
    let pc: Vec<Point> = shape_like(&mut rng, 500)
        .iter()
        .map(|p| [p[0] * 3.0 + 7.0, p[1] * 0.5 - 2.0, p[2] * 2.0])
        .collect();
    for side in [1.0f32, 2.0] {
        let u = renormalise_box(&pc, side).unwrap();
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for p in &u {
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        let ext: Vec<f32> = (0..3).map(|a| hi[a] - lo[a]).collect();
        let longest = ext.iter().copied().fold(0.0f32, f32::max);
        assert!((longest - side).abs() < 1e-6 * side, "longest side {longest}");
        for a in 0..3 {
            assert!((lo[a] + hi[a]).abs() < 1e-6, "axis {a} centred");
        }
    }
    assert!(renormalise_unit_box(&[[1.0, 2.0, 3.0]]).is_err(), "a single point has no box");
    assert!(renormalise_unit_box(&[]).is_err());
}

#[test]
fn jacobi_eigen_decomposition() {
    let mut rng = Rng::new(32);
    for _ in 0..50 {
        let mut a = [[0.0f64; 4]; 4];
        for i in 0..4 {
            for j in i..4 {
                let v = rng.normal();
                a[i][j] = v;
                a[j][i] = v;
            }
        }
        let (vals, vecs) = jacobi_eigen_sym4(a);
        for k in 0..4 {
            for i in 0..4 {
                let av: f64 = (0..4).map(|j| a[i][j] * vecs[j][k]).sum();
                assert!((av - vals[k] * vecs[i][k]).abs() < 1e-10, "A v = λ v");
            }
            for l in 0..4 {
                let dot: f64 = (0..4).map(|i| vecs[i][k] * vecs[i][l]).sum();
                assert!((dot - if k == l { 1.0 } else { 0.0 }).abs() < 1e-10, "orthonormal");
            }
        }
    }
}

#[test]
fn horn_recovers_rigid_motion() {
    let mut rng = Rng::new(33);
    for trial in 0..20 {
        let r = random_rotation(&mut rng, std::f64::consts::PI);
        let t = [rng.normal(), rng.normal(), rng.normal()];
        let motion = RigidTransform { rotation: r, translation: t };
        let n = 3 + trial * 10;
        let src: Vec<[f64; 3]> =
            (0..n).map(|_| [rng.normal(), rng.normal(), rng.normal()]).collect();
        let dst: Vec<[f64; 3]> = src.iter().map(|p| motion.apply64(*p)).collect();
        let fit = best_fit_transform(&src, &dst).unwrap();
        for i in 0..3 {
            for j in 0..3 {
                assert!((fit.rotation[i][j] - r[i][j]).abs() < 1e-9, "rotation");
            }
            assert!((fit.translation[i] - t[i]).abs() < 1e-9, "translation");
        }
    }
}

#[test]
fn horn_is_least_squares_and_proper() {
    let mut rng = Rng::new(34);
    let src: Vec<[f64; 3]> = (0..40).map(|_| [rng.normal(), rng.normal(), rng.normal()]).collect();
    // Noisy target, and a mirrored target (the best proper rotation, never a reflection).
    let r = random_rotation(&mut rng, 1.0);
    let noisy: Vec<[f64; 3]> = src
        .iter()
        .map(|p| {
            let q = RigidTransform { rotation: r, translation: [0.3, -0.2, 0.1] }.apply64(*p);
            [q[0] + 0.05 * rng.normal(), q[1] + 0.05 * rng.normal(), q[2] + 0.05 * rng.normal()]
        })
        .collect();
    let mirrored: Vec<[f64; 3]> = src.iter().map(|p| [-p[0], p[1], p[2]]).collect();
    for dst in [&noisy, &mirrored] {
        let fit = best_fit_transform(&src, dst).unwrap();
        assert!((det3(&fit.rotation) - 1.0).abs() < 1e-9, "proper rotation");
        let resid = |m: &RigidTransform| {
            src.iter()
                .zip(dst.iter())
                .map(|(p, q)| {
                    let x = m.apply64(*p);
                    (x[0] - q[0]).powi(2) + (x[1] - q[1]).powi(2) + (x[2] - q[2]).powi(2)
                })
                .sum::<f64>()
        };
        let best = resid(&fit);
        // No nearby proper motion does better.
        for _ in 0..200 {
            let dr = random_rotation(&mut rng, 0.05);
            let mut rot = [[0.0; 3]; 3];
            for i in 0..3 {
                for j in 0..3 {
                    rot[i][j] = (0..3).map(|k| dr[i][k] * fit.rotation[k][j]).sum();
                }
            }
            // Best translation for that rotation: centroid difference.
            let n = src.len() as f64;
            let cs = (0..3).map(|a| src.iter().map(|p| p[a]).sum::<f64>() / n).collect::<Vec<_>>();
            let cd = (0..3).map(|a| dst.iter().map(|p| p[a]).sum::<f64>() / n).collect::<Vec<_>>();
            let t = [0, 1, 2].map(|i| cd[i] - (0..3).map(|k| rot[i][k] * cs[k]).sum::<f64>());
            let other = resid(&RigidTransform { rotation: rot, translation: t });
            assert!(other >= best - 1e-9, "perturbed rotation does better: {other} < {best}");
        }
    }
}

#[test]
fn icp_recovers_small_motion() {
    let mut rng = Rng::new(35);
    let gt = renormalise_unit_box(&shape_like(&mut rng, 2048)).unwrap();
    let r = random_rotation(&mut rng, 0.15);
    let motion = RigidTransform { rotation: r, translation: [0.03, -0.02, 0.01] };
    let mut pred = motion.apply_all(&gt);
    for i in (1..pred.len()).rev() {
        let j = rng.below(i + 1);
        pred.swap(i, j);
    }
    let before = chamfer_x100(&gt, &pred).unwrap();
    let aligned = icp_align(&gt, &pred, &IcpOptions::default()).unwrap();
    let after = chamfer_x100(&gt, &aligned).unwrap();
    assert!(after < 1e-3 && after < before / 100.0, "ICP: chamfer×100 {before} -> {after}");
    let res = icp(&pred, &gt, &IcpOptions::default()).unwrap();
    assert!(res.iterations >= 2 && res.mean_error < 1e-4, "{res:?}");
}

#[test]
fn category_means() {
    let m = |c, e| CloudMetrics { chamfer_x100: c, emd_x100: e, f1: 0.0, f2: 0.0 };
    let recs = [("chair", m(1.0, 2.0)), ("plane", m(3.0, 4.0)), ("chair", m(3.0, 6.0))];
    let per = per_category_means(recs.iter().map(|(k, v)| (*k, *v)));
    assert_eq!(per.len(), 2);
    assert_eq!(per["chair"].count, 2);
    assert!(
        (per["chair"].chamfer_x100 - 2.0).abs() < 1e-12
            && (per["chair"].emd_x100 - 4.0).abs() < 1e-12
    );
    let all = mean_over_categories(&per);
    assert_eq!(all.count, 3);
    assert!((all.chamfer_x100 - 2.5).abs() < 1e-12 && (all.emd_x100 - 4.0).abs() < 1e-12);
}

#[test]
fn parity_evaluate_on_fixture_clouds() {
    let fx = Fixture::load("losses.safetensors");
    let a = fx.clouds("l1024.a").remove(0);
    let b = fx.clouds("l1024.b").remove(0);
    let want_cd = fx.scalar_f64("l1024.chamfer_metric_x100_f64");
    let want_emd = 100.0 * fx.scalar_f64("l1024.emd_exact_unit");
    let exact =
        evaluate(&a, &b, &EvalOptions { emd: Some(EmdSolver::Exact), ..EvalOptions::default() })
            .unwrap();
    assert!(rel(exact.chamfer_x100, want_cd) < 1e-6, "CD×100 {} vs {want_cd}", exact.chamfer_x100);
    assert!(rel(exact.emd_x100, want_emd) < 1e-9, "EMD×100 {} vs {want_emd}", exact.emd_x100);
    let auction = evaluate(&a, &b, &EvalOptions::default()).unwrap();
    assert!(
        auction.emd_x100 >= want_emd * (1.0 - 1e-9) && auction.emd_x100 <= want_emd * 1.01,
        "auction EMD×100 {}",
        auction.emd_x100
    );
    // With ICP the prediction can only get closer (on these clouds it does).
    let icp = evaluate(
        &a,
        &b,
        &EvalOptions { icp: Some(IcpMode::Align(IcpOptions::default())), ..EvalOptions::default() },
    )
    .unwrap();
    assert!(
        icp.chamfer_x100 <= exact.chamfer_x100 * 1.001,
        "ICP CD×100 {} vs {}",
        icp.chamfer_x100,
        exact.chamfer_x100
    );
    let lit = evaluate(
        &a,
        &b,
        &EvalOptions {
            icp: Some(IcpMode::Lmnet3dLiteral(IcpOptions::default())),
            emd: None,
            ..EvalOptions::default()
        },
    )
    .unwrap();
    assert!(lit.chamfer_x100.is_finite() && lit.emd_x100.is_nan());
}

/// F-score against a brute-force count over every pair (Tatarchenko et al.'s definition), on
/// clouds of unequal size with points at, inside and beyond τ.
#[test]
fn fscore_matches_brute_force() {
    let mut s = 7u64;
    let mut r = || {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((s >> 40) as f32 / (1u64 << 24) as f32) - 0.5
    };
    let gt: Vec<[f32; 3]> = (0..700).map(|_| [r(), r(), r()]).collect();
    let pred: Vec<[f32; 3]> = (0..500).map(|_| [r(), r(), r()]).collect();
    let within = |p: &[f32; 3], set: &[[f32; 3]], tau: f32| {
        set.iter().any(|q| (0..3).map(|a| (p[a] - q[a]).powi(2)).sum::<f32>() <= tau * tau)
    };
    for tau in [0.01f32, 0.02, 0.05, 0.2] {
        let precision =
            pred.iter().filter(|p| within(p, &gt, tau)).count() as f64 / pred.len() as f64;
        let recall = gt.iter().filter(|p| within(p, &pred, tau)).count() as f64 / gt.len() as f64;
        let want = if precision + recall > 0.0 {
            2.0 * precision * recall / (precision + recall)
        } else {
            0.0
        };
        let got = fscore(&gt, &pred, tau).unwrap();
        assert!((got - want).abs() < 1e-12, "τ {tau}: {got} vs brute force {want}");
    }
    assert_eq!(fscore(&gt, &gt, 1e-6).unwrap(), 1.0);
    let far: Vec<[f32; 3]> = gt.iter().map(|p| [p[0] + 10.0, p[1], p[2]]).collect();
    assert_eq!(fscore(&gt, &far, 0.1).unwrap(), 0.0);
    // evaluate() reports F@1% and F@2% of the renormalised pair.
    let m = evaluate(&gt, &pred, &EvalOptions { emd: None, ..EvalOptions::default() }).unwrap();
    let (g, p) = (renormalise_unit_box(&gt).unwrap(), renormalise_unit_box(&pred).unwrap());
    assert!(
        (m.f1 - fscore(&g, &p, 0.01).unwrap()).abs() < 1e-12
            && (m.f2 - fscore(&g, &p, 0.02).unwrap()).abs() < 1e-12
    );
}

#[test]
fn percentiles_by_nearest_rank() {
    let v = [5.0, 1.0, 3.0, 2.0, 4.0];
    assert_eq!(percentile(&v, 50.0), Some(3.0));
    assert_eq!(percentile(&v, 100.0), Some(5.0));
    assert_eq!(percentile(&v, 0.0), Some(1.0));
    assert_eq!(percentile(&[], 50.0), None);
}
