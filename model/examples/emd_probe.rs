#![allow(clippy::unwrap_used)]
use densepcr_model::Point;
use densepcr_model::loss::{AuctionOptions, emd_auction};
use densepcr_model::metrics::renormalise_unit_box;
include!("/tmp/shape.rs");
fn main() {
    let n: usize = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(16384);
    let gt = shape(1, n, 1.0, [0.0; 3], 0.0);
    // A blob: Gaussian, like an undertrained prediction.
    let mut r = Rng(77);
    let blob: Vec<Point> = (0..n).map(|_| [r.normal() as f32 * 0.25, r.normal() as f32 * 0.2, r.normal() as f32 * 0.22]).collect();
    let (a, b) = (renormalise_unit_box(&gt).unwrap(), renormalise_unit_box(&blob).unwrap());
    for eps0 in [2.0, 10.0, 50.0, 200.0] {
        for scale in [6.0, 10.0] {
            let opts = AuctionOptions { eps0_factor: eps0, eps_scale: scale, ..AuctionOptions::default() };
            let t = std::time::Instant::now();
            let res = emd_auction(&a, &b, &opts).unwrap();
            println!("eps0 {eps0} scale {scale}: {:.0} ms phases {} bids {} {:?} gap {:.4} mean {:.5}", t.elapsed().as_secs_f64() * 1e3, res.phases, res.bids, res.phase_bids, res.certified_gap(), res.mean());
        }
    }
}
