//! Why a fit stopped: every result carries one [`FitStatus`], not a bare bool.

use std::fmt;

/// The reason a fit's winning start stopped iterating.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "python", derive(serde::Serialize, serde::Deserialize))]
pub enum FitStatus {
    /// The gradient test passed: no parameter direction explains more than `tol` of the residual.
    Converged,
    /// The iteration cap (`max_iter`) was reached first.
    MaxIterations,
    /// Three accepted steps in a row changed the cost by less than rounding: a large-residual
    /// minimum where Gauss–Newton crawls, or the limit of double precision.
    Stalled,
    /// No damped step lowered the cost (the damping ran past any useful value).
    NoDescent,
    /// The solution puts weighted keypoints at depth ≤ 0 (full perspective only): rejected.
    PointsBehindCamera,
}

impl FitStatus {
    /// The snake_case name used in Python and in results files.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Converged => "converged",
            Self::MaxIterations => "max_iterations",
            Self::Stalled => "stalled",
            Self::NoDescent => "no_descent",
            Self::PointsBehindCamera => "points_behind_camera",
        }
    }

    pub fn is_converged(self) -> bool {
        self == Self::Converged
    }
}

impl fmt::Display for FitStatus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}
