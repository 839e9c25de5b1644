//! Losses on plain `&[[f32; 3]]` slices, one cloud pair per call (batch handled by the caller).
//!
//! Hand-written: no crate offers `tf_nndistance`'s Chamfer with its gradient, Fan et al.'s
//! approxmatch/matchcost schedule, or an EMD with a certified optimality gap in bounded memory.
//!
//! - [`chamfer`](mod@chamfer): squared Chamfer (training loss) + exact gradient, and the non-squared metric.
//! - [`emd_approx`](mod@emd_approx): approxmatch + matchcost exactly as the CUDA kernel schedule, + gradient.
//! - [`emd_exact`](mod@emd_exact): exact assignment (Hungarian / shortest augmenting path) and a brute force.
//! - [`emd_auction`](mod@emd_auction): ε-scaling auction on a price-annotated k-d tree with a dual (certified) gap.

pub mod chamfer;
pub mod emd_approx;
pub mod emd_auction;
pub mod emd_exact;

pub use chamfer::{
    ChamferGrad, NnPairs, chamfer_metric, chamfer_squared, chamfer_squared_with_grad, nn_pairs,
    nn_pairs_with_threads,
};
pub use emd_approx::{
    ApproxMatch, ApproxOptions, EmdGrad, approx_match, approx_match_with, approxmatch_emd,
    approxmatch_emd_with, approxmatch_emd_with_grad, approxmatch_emd_with_grad_with, match_cost,
    match_cost_grad,
};
pub use emd_auction::{AuctionEmd, AuctionOptions, emd_auction};
pub use emd_exact::{ExactEmd, assignment_cost, cost64, emd_brute_force, emd_exact};

/// How many worker threads the multi-threaded losses use by default: the machine's parallelism,
/// capped at 2 (the target machines have 2 cores, shared).
pub fn default_threads() -> usize {
    std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1).clamp(1, 2)
}
