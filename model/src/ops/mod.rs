//! Point ops of PointNet++ / DensePCR on plain `&[[f32; 3]]` slices, one cloud per call.
//!
//! Hand-written: no crate gives the CUDA semantics these must reproduce bit for bit
//! (`tf_grouping_g.cu` ball query: strict, non-squared, first-k in index order, padded with the
//! first hit; `tf_sampling_g.cu` FPS: start at 0, ties to the first index).

pub mod ball_query;
pub mod fps;
pub mod knn;

pub use ball_query::{BallQuery, ball_query, ball_query_brute_force, cuda_ball_hit};
pub use fps::{farthest_point_sample, farthest_point_sample_brute_force};
pub use knn::{NnIndex, nearest_neighbours, sq_dist};
