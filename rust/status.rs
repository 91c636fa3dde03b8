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
    /// Every stop reason, in declaration order (Python checks each has its `Status`).
    pub const ALL: [FitStatus; 5] = [
        Self::Converged,
        Self::MaxIterations,
        Self::Stalled,
        Self::NoDescent,
        Self::PointsBehindCamera,
    ];

    /// The reason's place in [`Self::ALL`]: the match has no wildcard, so a new variant does not
    /// compile (under `cargo test`) until it has a place, and the test below finds it missing
    /// from `ALL`.
    #[cfg(test)]
    const fn index(self) -> usize {
        match self {
            Self::Converged => 0,
            Self::MaxIterations => 1,
            Self::Stalled => 2,
            Self::NoDescent => 3,
            Self::PointsBehindCamera => 4,
        }
    }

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

#[cfg(test)]
mod tests {
    use super::FitStatus;

    #[test]
    fn all_holds_every_stop_reason_once_in_order() {
        for (i, s) in FitStatus::ALL.iter().enumerate() {
            assert_eq!(s.index(), i, "{s} is out of place in FitStatus::ALL");
        }
    }
}
