//! Ball query and FPS against brute-force references: random and adversarial clouds, proptest.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{Rng, cube, shape_like};
use densepcr_model::Point;
use densepcr_model::ops::{
    ball_query, ball_query_brute_force, cuda_ball_hit, farthest_point_sample,
    farthest_point_sample_brute_force,
};
use proptest::prelude::*;

fn check_ball(xyz: &[Point], centres: &[Point], r: f32, k: usize) {
    let fast = ball_query(xyz, centres, r, k).unwrap();
    let slow = ball_query_brute_force(xyz, centres, r, k).unwrap();
    assert_eq!(fast.count, slow.count, "counts differ (r = {r}, k = {k})");
    assert_eq!(fast.idx, slow.idx, "indices differ (r = {r}, k = {k})");
}

/// An independent statement of the semantics, written from the kernel text, not from the crate.
fn literal_cuda(xyz: &[Point], c: &Point, r: f32, k: usize) -> (Vec<u32>, u32) {
    let mut idx = vec![0u32; k];
    let mut cnt = 0usize;
    for (i, p) in xyz.iter().enumerate() {
        if cnt == k {
            break;
        }
        let (x2, y2, z2) = (c[0], c[1], c[2]);
        let (x1, y1, z1) = (p[0], p[1], p[2]);
        let d = ((x2 - x1) * (x2 - x1) + (y2 - y1) * (y2 - y1) + (z2 - z1) * (z2 - z1))
            .sqrt()
            .max(1e-20f32);
        if d < r {
            if cnt == 0 {
                idx.iter_mut().for_each(|v| *v = i as u32);
            }
            idx[cnt] = i as u32;
            cnt += 1;
        }
    }
    (idx, cnt as u32)
}

#[test]
fn brute_force_matches_literal_kernel() {
    let mut rng = Rng::new(1);
    let xyz = cube(&mut rng, 300, 0.5);
    let centres = cube(&mut rng, 50, 0.6);
    let bq = ball_query_brute_force(&xyz, &centres, 0.2, 8).unwrap();
    for (j, c) in centres.iter().enumerate() {
        let (idx, cnt) = literal_cuda(&xyz, c, 0.2, 8);
        assert_eq!(bq.row(j), &idx[..]);
        assert_eq!(bq.count[j], cnt);
    }
}

#[test]
fn ball_random_clouds() {
    let mut rng = Rng::new(2);
    for &(n, m, r, k) in &[
        (1, 1, 0.1, 1),
        (10, 10, 0.3, 4),
        (1000, 1000, 0.1, 8),
        (4096, 4096, 0.05, 8),
        (2000, 500, 0.07, 32),
        (500, 2000, 0.2, 3),
    ] {
        let xyz = shape_like(&mut rng, n);
        let centres = shape_like(&mut rng, m);
        check_ball(&xyz, &xyz, r, k);
        check_ball(&xyz, &centres, r, k);
        let cub = cube(&mut rng, n, 0.5);
        check_ball(&cub, &cub, r, k);
    }
}

#[test]
fn ball_duplicates() {
    let mut rng = Rng::new(3);
    let base = cube(&mut rng, 20, 0.5);
    // Every point five times, interleaved, plus a fully degenerate cloud.
    let xyz: Vec<Point> = (0..100).map(|i| base[i % 20]).collect();
    check_ball(&xyz, &xyz, 0.1, 8);
    check_ball(&xyz, &base, 0.1, 3);
    let same = vec![[0.25f32, -0.5, 1.0]; 50];
    check_ball(&same, &same, 0.01, 8);
    let bq = ball_query(&same, &same[..1], 0.01, 8).unwrap();
    assert_eq!(bq.row(0), &[0, 1, 2, 3, 4, 5, 6, 7]);
    assert_eq!(bq.count[0], 8);
}

#[test]
fn ball_all_within_radius() {
    let mut rng = Rng::new(4);
    let xyz = cube(&mut rng, 3000, 0.01);
    check_ball(&xyz, &xyz, 1.0, 8);
    check_ball(&xyz, &xyz, f32::INFINITY, 16);
    let bq = ball_query(&xyz, &xyz[..10], 1.0, 8).unwrap();
    for j in 0..10 {
        assert_eq!(bq.row(j), &[0, 1, 2, 3, 4, 5, 6, 7], "first 8 in index order");
    }
}

/// Points whose f32 distance to the centre is exactly `r`, one ulp below, one ulp above.
/// Neighbourhoods above 512 candidates take the per-centre early-stopping path: exercise it with
/// partial hits, large k, and centres inside and outside the cloud.
#[test]
fn ball_dense_neighbourhoods() {
    let mut rng = Rng::new(10);
    let xyz = cube(&mut rng, 5000, 0.5);
    let centres = cube(&mut rng, 300, 0.7);
    for &r in &[0.2f32, 0.35, 0.6] {
        for &k in &[1usize, 8, 64, 700] {
            check_ball(&xyz, &xyz[..400], r, k);
            check_ball(&xyz, &centres, r, k);
        }
    }
}

#[test]
fn ball_points_exactly_at_radius() {
    let mut rng = Rng::new(5);
    let r = 0.1f32;
    let centre: Point = [0.123, -0.456, 0.789];
    let mut xyz = Vec::new();
    let (mut at, mut below, mut above) = (0, 0, 0);
    for _ in 0..20_000 {
        let u = [rng.normal(), rng.normal(), rng.normal()];
        let s = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
        let mut p: Point = [0, 1, 2].map(|a| (centre[a] as f64 + u[a] / s * r as f64) as f32);
        // Nudge one coordinate ulp by ulp and keep the first positions at/below/above r.
        for step in -3i32..=3 {
            let mut q = p;
            q[0] = f32::from_bits((p[0].to_bits() as i32 + step) as u32);
            let dx = centre[0] - q[0];
            let dy = centre[1] - q[1];
            let dz = centre[2] - q[2];
            let d = (dx * dx + dy * dy + dz * dz).sqrt();
            if d == r {
                at += 1;
                xyz.push(q);
            } else if d == f32::from_bits(r.to_bits() - 1) {
                below += 1;
                xyz.push(q);
            } else if d == f32::from_bits(r.to_bits() + 1) {
                above += 1;
                xyz.push(q);
            }
        }
        p[1] += 0.0;
    }
    assert!(
        at > 50 && below > 50 && above > 50,
        "boundary cases: at {at}, below {below}, above {above}"
    );
    let mut cloud = xyz.clone();
    cloud.push(centre);
    for i in (1..cloud.len()).rev() {
        let j = rng.below(i + 1);
        cloud.swap(i, j);
    }
    let hits = cloud.iter().filter(|p| cuda_ball_hit(&centre, p, r)).count();
    assert_eq!(hits, below + 1, "exactly the ulp-below points and the centre are hits");
    for &k in &[1usize, 8, 64, 4096] {
        check_ball(&cloud, &[centre], r, k);
        check_ball(&cloud, &cloud[..200], r, k);
    }
}

#[test]
fn ball_isolated_points_only_hit_themselves() {
    // A lattice with spacing 0.2 and r = 0.1: every ball holds just its centre.
    let mut xyz = Vec::new();
    for x in 0..8 {
        for y in 0..8 {
            for z in 0..8 {
                xyz.push([x as f32 * 0.2, y as f32 * 0.2, z as f32 * 0.2]);
            }
        }
    }
    let bq = ball_query(&xyz, &xyz, 0.1, 8).unwrap();
    for i in 0..xyz.len() {
        assert_eq!(bq.count[i], 1);
        assert!(bq.row(i).iter().all(|&v| v == i as u32), "padded with the first (only) hit");
    }
    check_ball(&xyz, &xyz, 0.1, 8);
    // r equal to the spacing: exact-distance neighbours are on the boundary.
    check_ball(&xyz, &xyz, 0.2, 8);
    check_ball(&xyz, &xyz, 0.2000001, 8);
}

#[test]
fn ball_centres_not_in_cloud() {
    let mut rng = Rng::new(6);
    let xyz = shape_like(&mut rng, 2000);
    let mut centres = cube(&mut rng, 500, 1.0);
    centres.push([100.0, 100.0, 100.0]);
    centres.push([-100.0, 0.0, 0.0]);
    centres.push([0.0, 0.75, 0.0]);
    check_ball(&xyz, &centres, 0.05, 8);
    check_ball(&xyz, &centres, 0.3, 8);
    let bq = ball_query(&xyz, &centres, 0.05, 8).unwrap();
    let far = centres.len() - 3;
    assert_eq!(bq.count[far], 0);
    assert!(bq.row(far).iter().all(|&v| v == 0), "an empty ball gives zeros, as the TF op");
}

/// Many centres, so the runs of centres are split into several parallel tasks (≥ 256 centres
/// each) on a 3-thread pool: inside and outside the grid, sparse and dense balls.
#[test]
fn ball_query_over_threads_is_the_brute_force() {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap();
    pool.install(|| {
        let mut rng = Rng::new(11);
        let xyz = shape_like(&mut rng, 3000);
        let mut centres = xyz.clone();
        centres.extend(cube(&mut rng, 1200, 1.5));
        centres.push([50.0, 0.0, 0.0]);
        for r in [0.05f32, 0.1, 0.6] {
            check_ball(&xyz, &centres, r, 8);
        }
    });
}

#[test]
fn ball_odd_radii_and_offsets() {
    let mut rng = Rng::new(7);
    let xyz = cube(&mut rng, 1500, 0.5);
    for &r in &[0.0f32, -1.0, 1e-21, 1e-6, 0.001, 0.5, 2.0, 1e30] {
        check_ball(&xyz, &xyz[..300], r, 8);
    }
    // Far from the origin the f32 coordinates are coarse: the grid must still agree exactly.
    let shifted: Vec<Point> =
        xyz.iter().map(|p| [p[0] + 1000.0, p[1] - 2000.0, p[2] * 0.01 + 3000.0]).collect();
    check_ball(&shifted, &shifted, 0.05, 8);
    check_ball(&shifted, &shifted, 0.0005, 8);
    // A thin, very long cloud (many cells along one axis).
    let line: Vec<Point> =
        (0..3000).map(|i| [i as f32 * 0.37, (i % 7) as f32 * 1e-3, 0.0]).collect();
    check_ball(&line, &line, 0.5, 8);
    check_ball(&line, &line, 1e-4, 4);
}

#[test]
fn ball_rejects_bad_input() {
    let xyz = vec![[0.0f32; 3]; 4];
    assert!(ball_query(&xyz, &xyz, 0.1, 0).is_err());
    assert!(ball_query(&xyz, &xyz, f32::NAN, 8).is_err());
    assert!(ball_query(&[], &xyz, 0.1, 8).is_err());
    assert!(ball_query(&[[f32::NAN, 0.0, 0.0]], &xyz, 0.1, 8).is_err());
    assert!(ball_query(&xyz, &[[0.0, f32::INFINITY, 0.0]], 0.1, 8).is_err());
    assert_eq!(ball_query(&xyz, &[], 0.1, 8).unwrap().idx.len(), 0);
}

fn lattice_point() -> impl Strategy<Value = Point> {
    // Quarter-step lattice: many pair distances are exactly 0.25, 0.5, ... (boundary hits).
    (-4i32..=4, -4i32..=4, -4i32..=4)
        .prop_map(|(x, y, z)| [x as f32 * 0.25, y as f32 * 0.25, z as f32 * 0.25])
}

fn free_point() -> impl Strategy<Value = Point> {
    (-1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0).prop_map(|(x, y, z)| [x, y, z])
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn prop_ball_lattice(xyz in prop::collection::vec(lattice_point(), 1..150),
                         centres in prop::collection::vec(lattice_point(), 0..40),
                         r in prop::sample::select(vec![0.25f32, 0.5, 0.353_553_4, std::f32::consts::FRAC_1_SQRT_2, 1.0, 0.1]),
                         k in 1usize..12) {
        let fast = ball_query(&xyz, &centres, r, k).unwrap();
        let slow = ball_query_brute_force(&xyz, &centres, r, k).unwrap();
        prop_assert_eq!(fast, slow);
    }

    #[test]
    fn prop_ball_free(xyz in prop::collection::vec(free_point(), 1..300),
                      centres in prop::collection::vec(free_point(), 0..50),
                      r in 0.0f32..1.5,
                      k in 1usize..20) {
        let fast = ball_query(&xyz, &centres, r, k).unwrap();
        let slow = ball_query_brute_force(&xyz, &centres, r, k).unwrap();
        prop_assert_eq!(fast, slow);
    }

    #[test]
    fn prop_fps(xyz in prop::collection::vec(prop_oneof![lattice_point(), free_point()], 1..200),
                extra in 0usize..5) {
        let m = (xyz.len() + extra).min(xyz.len() + 2);
        prop_assert_eq!(farthest_point_sample(&xyz, m).unwrap(), farthest_point_sample_brute_force(&xyz, m).unwrap());
    }
}

#[test]
fn fps_matches_brute_force() {
    let mut rng = Rng::new(8);
    for &n in &[1usize, 2, 7, 8, 9, 15, 16, 17, 100, 1000, 2049] {
        let xyz = shape_like(&mut rng, n);
        for &m in &[1usize, n / 2 + 1, n, n + 3] {
            assert_eq!(
                farthest_point_sample(&xyz, m).unwrap(),
                farthest_point_sample_brute_force(&xyz, m).unwrap(),
                "n {n} m {m}"
            );
        }
    }
    assert!(farthest_point_sample(&[], 0).unwrap().is_empty());
    assert!(farthest_point_sample(&[], 1).is_err());
}

#[test]
fn fps_ties_go_to_first_index() {
    // All points identical: every step ties at 0, so index 0 repeats.
    let same = vec![[1.0f32, 2.0, 3.0]; 37];
    assert_eq!(farthest_point_sample(&same, 5).unwrap(), vec![0; 5]);
    // Two clusters of duplicates: the first copy of the far cluster wins, then the first unused.
    let mut xyz = vec![[0.0f32; 3]; 20];
    for p in xyz.iter_mut().skip(10) {
        *p = [1.0, 0.0, 0.0];
    }
    assert_eq!(farthest_point_sample(&xyz, 3).unwrap(), vec![0, 10, 0]);
    // A symmetric lattice (many exact ties): compare with the brute force.
    let mut lat = Vec::new();
    for x in 0..6 {
        for y in 0..6 {
            for z in 0..6 {
                lat.push([x as f32, y as f32, z as f32]);
            }
        }
    }
    assert_eq!(
        farthest_point_sample(&lat, lat.len()).unwrap(),
        farthest_point_sample_brute_force(&lat, lat.len()).unwrap()
    );
    // A permutation when m = N and points are distinct.
    let mut rng = Rng::new(9);
    let xyz = cube(&mut rng, 777, 1.0);
    let mut s = farthest_point_sample(&xyz, 777).unwrap();
    s.sort_unstable();
    assert_eq!(s, (0..777).collect::<Vec<u32>>());
}
