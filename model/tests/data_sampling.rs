//! Surface sampling and FPS order: counts, nested prefixes, normalisation, determinism.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use densepcr_model::data::cache::{BuildParams, process_mesh};
use densepcr_model::data::procedural::{box_mesh, procedural_model};
use densepcr_model::data::sample::{fps_order, sample_surface};
use densepcr_model::ops::farthest_point_sample;

fn bbox(p: &[[f32; 3]]) -> ([f32; 3], [f32; 3]) {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for q in p {
        for k in 0..3 {
            lo[k] = lo[k].min(q[k]);
            hi[k] = hi[k].max(q[k]);
        }
    }
    (lo, hi)
}

#[test]
fn samples_lie_on_the_surface_by_area() {
    // A flat 2 × 1 box (x × y) of depth 1: faces ±z have area 2, ±x area 1, ±y area 2.
    let mesh = box_mesh([0.0; 3], [2.0, 1.0, 1.0], [0.5; 3]);
    let s = sample_surface(&mesh, 40_000, 7).unwrap();
    assert_eq!(s.len(), 40_000);
    let on = |p: &[f32; 3], k: usize, v: f32| (p[k] - v).abs() < 1e-5;
    let xs = s.iter().filter(|p| on(p, 0, 1.0) || on(p, 0, -1.0)).count() as f64 / s.len() as f64;
    let zs = s.iter().filter(|p| on(p, 2, 0.5) || on(p, 2, -0.5)).count() as f64 / s.len() as f64;
    // Areas: ±x 2·1 = 2, ±y 2·2 = 4, ±z 2·2 = 4 of 10.
    assert!((xs - 0.2).abs() < 0.015, "x faces {xs}");
    assert!((zs - 0.4).abs() < 0.015, "z faces {zs}");
    assert!(
        s.iter().all(|p| p[0].abs() <= 1.0 + 1e-5
            && p[1].abs() <= 0.5 + 1e-5
            && p[2].abs() <= 0.5 + 1e-5)
    );
    assert_eq!(sample_surface(&mesh, 100, 7).unwrap(), sample_surface(&mesh, 100, 7).unwrap());
    assert_ne!(sample_surface(&mesh, 100, 7).unwrap(), sample_surface(&mesh, 100, 8).unwrap());
}

#[test]
fn fps_order_gives_nested_prefixes() {
    let (_, mesh) = procedural_model(0, 5);
    let samples = sample_surface(&mesh, 20_000, 1).unwrap();
    let p4096 = fps_order(&samples, 4096).unwrap();
    let p1024 = fps_order(&samples, 1024).unwrap();
    assert_eq!(p4096.len(), 4096);
    assert_eq!(&p4096[..1024], &p1024[..], "the 1024 level is the prefix of the 4096 level");
    // The stored order is itself an FPS order: FPS over it picks 0, 1, 2, … .
    let idx = farthest_point_sample(&p4096, 1024).unwrap();
    assert!(idx.iter().enumerate().all(|(i, &j)| i as u32 == j), "not in FPS order");
    assert!(fps_order(&samples[..100], 101).is_err());
}

#[test]
fn full_size_points_are_normalised_and_deterministic() {
    // The real sizes: 16384 of 100k samples.
    let (info, mesh) = procedural_model(0, 2);
    let params = BuildParams { views: 1, supersample: 1, ..BuildParams::default() };
    assert_eq!((params.points, params.surface_samples), (16384, 100_000));
    let out = process_mesh(&info.id, mesh.clone(), &params).unwrap();
    assert_eq!(out.points.len(), 16384);
    // The mesh is normalised exactly: bbox centred at the origin, longest side 1.
    let (lo, hi) = out.mesh.bbox().unwrap();
    let ext: Vec<f32> = (0..3).map(|k| hi[k] - lo[k]).collect();
    assert!((ext.iter().copied().fold(0.0, f32::max) - 1.0).abs() < 1e-6, "{ext:?}");
    for k in 0..3 {
        assert!((lo[k] + hi[k]).abs() < 1e-6);
    }
    // The points fill that box up to sampling error (FPS reaches the extremes first).
    let (plo, phi) = bbox(&out.points);
    for k in 0..3 {
        assert!(plo[k] >= lo[k] - 1e-6 && phi[k] <= hi[k] + 1e-6);
        assert!(
            (plo[k] - lo[k]).abs() < 0.02 && (phi[k] - hi[k]).abs() < 0.02,
            "axis {k}: {plo:?} {phi:?}"
        );
    }
    let again = process_mesh(&info.id, mesh, &params).unwrap();
    assert_eq!(out.points, again.points, "same seed, same points");
}
