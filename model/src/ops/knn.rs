//! Nearest neighbours on a kiddo 6 k-d tree (squared Euclidean), for Chamfer, ICP and the EMD
//! candidate lists. The distances returned are recomputed from the two points with the same f32
//! expression as the CUDA `tf_nndistance` kernel, `(dx*dx + dy*dy) + dz*dz`, so they do not depend on
//! how kiddo evaluates them. Exact nearest neighbour up to f32 rounding of the tree's pruning bounds
//! (which can only matter for near-ties); ties may resolve to any of the tied indices.

use std::num::NonZeroUsize;

use kiddo::{ImmutableKdTree, SquaredEuclidean};

use crate::Point;
use crate::error::{PointError, check_cloud};

/// Squared Euclidean distance, `(dx*dx + dy*dy) + dz*dz` in f32 (the CUDA kernels' order).
#[inline(always)]
pub fn sq_dist(a: &Point, b: &Point) -> f32 {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    let dz = a[2] - b[2];
    dx * dx + dy * dy + dz * dz
}

/// A nearest-neighbour index over a borrowed cloud.
pub struct NnIndex<'a> {
    pts: &'a [Point],
    tree: ImmutableKdTree<f32, 3>,
}

impl<'a> NnIndex<'a> {
    /// Builds the tree. Errors on an empty or non-finite cloud.
    pub fn new(pts: &'a [Point]) -> Result<Self, PointError> {
        check_cloud(pts, "NnIndex points")?;
        let tree =
            ImmutableKdTree::new_from_slice(pts).map_err(|e| PointError::InvalidParameter {
                name: "NnIndex points",
                reason: format!("k-d tree construction failed: {e}"),
            })?;
        Ok(NnIndex { pts, tree })
    }

    /// The indexed cloud.
    pub fn points(&self) -> &'a [Point] {
        self.pts
    }

    /// Nearest point to `q`: `(index, squared distance)`.
    #[inline]
    pub fn nearest(&self, q: &Point) -> (u32, f32) {
        let r = self.tree.query(q).nearest_one::<SquaredEuclidean<f32>>().execute();
        let i = r.item;
        (i, sq_dist(q, &self.pts[i as usize]))
    }

    /// The `k` nearest points to `q` (fewer if the cloud is smaller), nearest first:
    /// `(index, squared distance)`.
    pub fn nearest_k(&self, q: &Point, k: usize) -> Vec<(u32, f32)> {
        let Some(k) = NonZeroUsize::new(k.min(self.pts.len())) else {
            return Vec::new();
        };
        let mut v: Vec<(u32, f32)> = self
            .tree
            .query(q)
            .nearest_n::<SquaredEuclidean<f32>>(k)
            .execute()
            .into_iter()
            .map(|r| (r.item, sq_dist(q, &self.pts[r.item as usize])))
            .collect();
        v.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        v
    }
}

/// For every point of `query`, its nearest point in `reference`: `(indices, squared distances)`.
pub fn nearest_neighbours(
    query: &[Point],
    reference: &[Point],
) -> Result<(Vec<u32>, Vec<f32>), PointError> {
    crate::error::check_finite(query, "nearest_neighbours query")?;
    let index = NnIndex::new(reference)?;
    Ok(query.iter().map(|q| index.nearest(q)).unzip())
}
