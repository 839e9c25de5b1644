//! Typed errors for the point ops, losses and metrics.

/// Why a point op refused its input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PointError {
    /// A cloud that must hold at least one point is empty.
    #[error("{what}: the point cloud is empty")]
    Empty {
        /// Which argument.
        what: &'static str,
    },
    /// A coordinate is NaN or infinite.
    #[error("{what}: non-finite coordinate at point {index}")]
    NonFinite {
        /// Which argument.
        what: &'static str,
        /// Index of the first offending point.
        index: usize,
    },
    /// Two sizes that must agree do not.
    #[error("{what}: expected {expected}, got {got}")]
    SizeMismatch {
        /// What was compared.
        what: &'static str,
        /// The size required.
        expected: usize,
        /// The size given.
        got: usize,
    },
    /// A scalar parameter is out of its domain.
    #[error("invalid parameter `{name}`: {reason}")]
    InvalidParameter {
        /// Parameter name.
        name: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// The input is larger than the op supports (indices are `u32`, or a dense matrix would be too big).
    #[error("{what}: {got} exceeds the supported maximum {max}")]
    TooLarge {
        /// What is too large.
        what: &'static str,
        /// The size given.
        got: usize,
        /// The largest size accepted.
        max: usize,
    },
}

/// Fails on an empty cloud.
pub(crate) fn check_nonempty(pts: &[crate::Point], what: &'static str) -> Result<(), PointError> {
    if pts.is_empty() {
        return Err(PointError::Empty { what });
    }
    Ok(())
}

/// Fails on the first non-finite coordinate.
pub(crate) fn check_finite(pts: &[crate::Point], what: &'static str) -> Result<(), PointError> {
    match pts.iter().position(|p| !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite())) {
        Some(index) => Err(PointError::NonFinite { what, index }),
        None => Ok(()),
    }
}

/// Fails when the cloud has more points than `u32` indices can address.
pub(crate) fn check_u32_len(pts: &[crate::Point], what: &'static str) -> Result<(), PointError> {
    if pts.len() > u32::MAX as usize {
        return Err(PointError::TooLarge { what, got: pts.len(), max: u32::MAX as usize });
    }
    Ok(())
}

/// Non-empty, finite and `u32`-indexable.
pub(crate) fn check_cloud(pts: &[crate::Point], what: &'static str) -> Result<(), PointError> {
    check_nonempty(pts, what)?;
    check_u32_len(pts, what)?;
    check_finite(pts, what)
}
