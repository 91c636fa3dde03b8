//! The schedule both fits share: where a fit starts (the prior weight λ, the robust threshold, the
//! planar test), when a start is good enough to stop, which start wins (every start scored by one
//! objective, the truncated cost at a common prior weight λ), when the runner-up is reported as an
//! alternative (a rival cost and a distinct rotation), and how the automatic prior is polished.

use nalgebra::Matrix3;

use crate::observations::{
    FitOptions, Observations, Prior, Robust, AUTO_PRIOR_START, AUTO_ROBUST_SCALE,
};
use crate::rotation::rotation_error_deg;
use crate::status::FitStatus;

/// Gradient tolerance of a solve that is followed by a polish at a re-estimated prior.
pub(crate) const NEAR_TOL: f64 = 1e-4;

/// Re-estimations of the automatic prior at the end of a fit (see [`Prior::Auto`]).
pub(crate) const PRIOR_PASSES: usize = 3;

/// Shapes thinner than this (smallest over middle axis of their weighted keypoints) are treated as
/// planar: their depth reversal fits weak-perspective keypoints (nearly) as well as the truth, so
/// both solutions are always refined and reported.
pub const PLANAR_THICKNESS: f64 = 0.1;

/// A second start is refined, and reported, when its cost is within this factor of the first's.
pub(crate) const RIVAL_RATIO: f64 = 4.0;

/// Two solutions closer than this (degrees) are one: a second start that converged back to the
/// winner is not reported as an alternative.
pub const DISTINCT_DEG: f64 = 1.0;

/// A floor under the rival test (relative to the weight sum): two exact fits are rivals.
const RIVAL_FLOOR: f64 = 1e-14;

/// A fit whose RMS residual is below 1% of the keypoint spread explains the keypoints: further
/// starts are for escaping wrong local minima, whose residuals are far larger.
pub(crate) fn good_fit(normalised_cost: f64, weight_sum: f64) -> bool {
    (2.0 * normalised_cost / weight_sum).sqrt() < 0.01
}

/// `cost` is within [`RIVAL_RATIO`] of `reference` (normalised costs of one fit's weights).
pub(crate) fn within_rival(cost: f64, reference: f64, weight_sum: f64) -> bool {
    cost < RIVAL_RATIO * reference + RIVAL_FLOOR * weight_sum
}

/// Two starts whose costs `a`, `b` are rivals: within [`RIVAL_RATIO`] of each other, or any two
/// of a planar shape (whose mirror pose fits as well as the truth).
pub(crate) fn rivals(planar: bool, a: f64, b: f64, weight_sum: f64) -> bool {
    planar || within_rival(a.max(b), a.min(b), weight_sum)
}

/// Two solutions' rotations are more than [`DISTINCT_DEG`] apart.
pub(crate) fn distinct(a: &Matrix3<f64>, b: &Matrix3<f64>) -> bool {
    rotation_error_deg(a, b) > DISTINCT_DEG
}

/// A finished start: its score at the common λ (for ranking), its own objective, why it stopped.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Scored {
    pub score: f64,
    pub cost: f64,
    pub status: FitStatus,
    pub iterations: usize,
    pub lam: f64,
}

/// The starts seen so far: the winner and the runner-up, ranked at the first start's λ.
#[derive(Debug, Default, Clone, Copy)]
pub(crate) struct Ranking {
    pub best: Option<Scored>,
    pub runner_up: Option<Scored>,
    common_lam: Option<f64>,
}

impl Ranking {
    /// The λ every start is scored at: the first start's own.
    pub fn common_lam(&mut self, own: f64) -> f64 {
        *self.common_lam.get_or_insert(own)
    }

    /// Rank a finished start; true when it is the new winner (ties keep the earlier start).
    pub fn offer(&mut self, this: Scored) -> bool {
        if self.best.is_none_or(|b| this.score < b.score) {
            self.runner_up = self.best;
            self.best = Some(this);
            true
        } else {
            self.runner_up = Some(this);
            false
        }
    }
}

/// Whether the weighted mean shape is thin enough for the planar ambiguity.
pub(crate) fn is_planar(obs: &Observations) -> bool {
    obs.axes.thickness() < PLANAR_THICKNESS
}

/// The starting prior weight, normalised.
pub(crate) fn initial_lam(opts: &FitOptions, spread: f64) -> f64 {
    match opts.lam {
        Prior::Fixed(lam) => lam / (spread * spread),
        Prior::Auto => AUTO_PRIOR_START * AUTO_PRIOR_START,
    }
}

/// The squared inlier threshold on `d_j ‖r_j‖²`, normalised (unit keypoint spread).
pub(crate) fn inlier_threshold(opts: &FitOptions, spread: f64) -> Option<f64> {
    match opts.robust {
        Robust::Off => None,
        Robust::Scale(c) => Some((c / spread).powi(2)),
        Robust::Auto => Some(AUTO_ROBUST_SCALE * AUTO_ROBUST_SCALE),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scored(score: f64) -> Scored {
        Scored {
            score,
            cost: score,
            status: FitStatus::Converged,
            iterations: 1,
            lam: 0.0,
        }
    }

    #[test]
    fn the_ranking_keeps_the_best_and_the_last_runner_up() {
        let mut r = Ranking::default();
        assert!(r.offer(scored(3.0)));
        assert!(!r.offer(scored(3.0))); // a tie keeps the earlier start
        assert!(r.offer(scored(1.0)));
        assert_eq!(r.best.unwrap().score, 1.0);
        assert_eq!(r.runner_up.unwrap().score, 3.0);
        assert_eq!(r.common_lam(2.0), 2.0);
        assert_eq!(r.common_lam(5.0), 2.0);
    }

    #[test]
    fn rivals_are_within_the_ratio_or_planar() {
        assert!(rivals(false, 1.0, 3.9, 1.0) && rivals(false, 3.9, 1.0, 1.0));
        assert!(!rivals(false, 1.0, 4.1, 1.0) && rivals(true, 1.0, 100.0, 1.0));
        assert!(rivals(false, 0.0, 0.0, 1.0)); // two exact fits
        assert!(!distinct(&Matrix3::identity(), &Matrix3::identity()));
    }
}
