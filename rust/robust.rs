//! Robust re-weighting shared by both fits: graduated non-convexity (GNC) for the truncated
//! quadratic loss, and the noise estimates behind the automatic prior and inlier threshold.
//!
//! GNC (Yang, Antonante, Tzoumas, Carlone, RA-L 2020) minimises `Σ_j min(d_j ‖r_j‖², c²)` through a
//! sequence of surrogates that start convex (every keypoint counts) and end at the truncated
//! quadratic, each minimised by weighted least squares from the previous solution: a keypoint's
//! weight falls from 1 to 0 as its residual crosses the threshold, so confident wrong keypoints
//! are dropped without a combinatorial search.

use crate::lm::{minimize, LeastSquares, LmOutcome, LmScratch};

/// χ²(2 dof) quantile 0.999: a 2D Gaussian residual exceeds `3.72 σ` once in a thousand (σ̂ from
/// ~10 residuals is itself uncertain, so the stricter 0.99 quantile would drop good keypoints).
const INLIER_CHI2: f64 = 13.82;
/// Median of χ²(2 dof), `2 ln 2`: turns a median squared residual into σ².
const CHI2_MEDIAN: f64 = std::f64::consts::LN_2 * 2.0;
/// A tightened threshold never goes below 4% of the keypoint spread (normalised units).
const MIN_TIGHT_SCALE: f64 = 0.04;
/// Growth of the GNC control parameter per round (the paper's 1.4).
const GNC_GROWTH: f64 = 1.4;
const GNC_MAX_ROUNDS: usize = 40;
/// Least-squares iterations per GNC round: each surrogate only needs to be tracked, not solved.
const ROUND_ITERATIONS: usize = 4;
/// The fewest keypoints a re-weighted fit keeps (the pose needs 4).
pub(crate) const MIN_INLIERS: usize = 4;

/// Weight of a keypoint of squared (weighted) residual `r2` under the GNC surrogate of the
/// truncated quadratic with threshold `c2` and control `mu` (→ ∞ gives the truncated quadratic).
fn tls_weight(r2: f64, c2: f64, mu: f64) -> f64 {
    if r2 >= (mu + 1.0) / mu * c2 {
        0.0
    } else if r2 <= mu / (mu + 1.0) * c2 {
        1.0
    } else {
        ((c2 / r2).sqrt() * (mu * (mu + 1.0)).sqrt() - mu).clamp(0.0, 1.0)
    }
}

/// Weighted squared residuals `d_j ‖r_j‖²` (NaN for keypoints of weight 0) into `out`.
pub(crate) fn weighted_residuals<P: LeastSquares>(
    problem: &P,
    d: &[f64],
    st: &P::State,
    out: &mut Vec<f64>,
) {
    out.clear();
    out.extend(d.iter().enumerate().map(|(j, &dj)| {
        if dj > 0.0 {
            dj * problem.residual_sq(st, j)
        } else {
            f64::NAN
        }
    }));
}

/// A noise-adaptive threshold: `c'² = 13.82 σ̂²` (the 99.9% quantile of χ²(2)) with σ̂² from the
/// median weighted squared residual `r2` of the keypoints `eff` keeps, never below
/// [`MIN_TIGHT_SCALE`]; `Some(c'²)` only where it is well below the current `c2`.
pub(crate) fn tightened_threshold(
    r2: &[f64],
    eff: &[f64],
    c2: f64,
    sorted: &mut Vec<f64>,
) -> Option<f64> {
    sorted.clear();
    sorted.extend(
        r2.iter()
            .zip(eff)
            .filter(|(v, &e)| e > 0.0 && !v.is_nan())
            .map(|(v, _)| *v),
    );
    if sorted.len() < MIN_INLIERS {
        return None;
    }
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    let median = if n % 2 == 1 {
        sorted[n / 2]
    } else {
        0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
    };
    let tight = (INLIER_CHI2 * median / CHI2_MEDIAN).max(MIN_TIGHT_SCALE * MIN_TIGHT_SCALE);
    (tight < 0.8 * c2).then_some(tight)
}

/// The objective the starts are ranked and reported on: the truncated quadratic
/// `½ Σ_j min(d_j ‖r_j‖², ĉ²) + prior` with a threshold, the plain cost on `eff` without one.
pub(crate) fn truncated_cost<P: LeastSquares>(
    problem: &P,
    d: &[f64],
    eff: &[f64],
    st: &P::State,
    c2: Option<f64>,
    r2: &mut Vec<f64>,
) -> f64 {
    let Some(c2) = c2 else {
        return problem.cost(eff, st).unwrap_or(f64::INFINITY);
    };
    weighted_residuals(problem, d, st, r2);
    0.5 * r2
        .iter()
        .filter(|v| !v.is_nan())
        .map(|v| v.min(c2))
        .sum::<f64>()
        + problem.prior_cost(st)
}

/// Unbiased noise variance `Σ d_j ‖r_j‖² / (2 n − params)` over the keypoints of positive weight,
/// or `None` without a residual degree of freedom.
pub(crate) fn mean_noise_var(r2: &[f64], params: usize) -> Option<f64> {
    let n = r2.iter().filter(|v| !v.is_nan()).count();
    let sum: f64 = r2.iter().filter(|v| !v.is_nan()).sum();
    (2 * n > params).then(|| sum / (2 * n - params) as f64)
}

/// The automatic prior's last stage: set λ to the noise variance of the residuals under weights
/// `eff` and re-minimise, up to `passes` times while the estimate falls by half or more. Returns
/// the iterations spent and the last outcome.
#[allow(clippy::too_many_arguments)]
pub(crate) fn polish_prior<P: LeastSquares>(
    problem: &mut P,
    eff: &[f64],
    st: &mut P::State,
    trial: &mut P::State,
    lm: &mut LmScratch,
    r2: &mut Vec<f64>,
    passes: usize,
    budget: usize,
    tol: f64,
) -> GncOutcome {
    let params = problem.num_params();
    let (mut used, mut last) = (0, None);
    for _ in 0..passes {
        weighted_residuals(problem, eff, st, r2);
        let Some(var) = mean_noise_var(r2, params) else {
            break;
        };
        let falls = var < 0.5 * problem.lam();
        problem.set_lam(var);
        let out = minimize(
            problem,
            eff,
            st,
            trial,
            lm,
            budget.saturating_sub(used),
            tol,
        );
        used += out.iterations;
        last = Some(out);
        if !falls {
            break;
        }
    }
    if last.is_none() {
        // No residual degree of freedom: λ stays, and the (loose) earlier solve is finished to tol.
        let out = minimize(problem, eff, st, trial, lm, budget, tol);
        used += out.iterations;
        last = Some(out);
    }
    GncOutcome {
        iterations: used,
        last,
    }
}

/// What a GNC run did.
#[derive(Debug, Clone, Copy)]
pub(crate) struct GncOutcome {
    pub iterations: usize,
    pub last: Option<LmOutcome>,
}

impl GncOutcome {
    /// Count this stage's iterations into `used`, and let its last solve, if any, be `out`.
    pub fn fold_into(self, out: &mut LmOutcome, used: &mut usize) {
        *used += self.iterations;
        if let Some(last) = self.last {
            *out = last;
        }
    }
}

/// Buffers of the re-weighting.
#[derive(Debug, Default, Clone)]
pub(crate) struct RobustScratch {
    pub r2: Vec<f64>,
    pub sorted: Vec<f64>,
}

/// GNC from `st` (a least-squares solution with weights `d`) to the truncated quadratic of
/// threshold `c2` on `d_j ‖r_j‖²`. Leaves the binary inlier weights (`d_j` or 0) in `eff`, with at
/// least [`MIN_INLIERS`] kept, and `st` refined on them; spends at most `budget` iterations.
#[allow(clippy::too_many_arguments)]
pub(crate) fn graduated_non_convexity<P: LeastSquares>(
    problem: &P,
    d: &[f64],
    eff: &mut Vec<f64>,
    st: &mut P::State,
    trial: &mut P::State,
    lm: &mut LmScratch,
    rs: &mut RobustScratch,
    c2: f64,
    budget: usize,
    tol: f64,
) -> GncOutcome {
    eff.clear();
    eff.extend_from_slice(d);
    weighted_residuals(problem, d, st, &mut rs.r2);
    let rmax2 = rs
        .r2
        .iter()
        .copied()
        .filter(|v| !v.is_nan())
        .fold(0.0, f64::max);
    if !(rmax2 > c2) {
        return GncOutcome {
            iterations: 0,
            last: None,
        };
    }
    let mut mu = (c2 / (2.0 * rmax2 - c2)).max(1e-6);
    let mut used = 0;
    for _ in 0..GNC_MAX_ROUNDS {
        let mut binary = true;
        let mut top: f64 = 0.0;
        for (j, e) in eff.iter_mut().enumerate() {
            if d[j] > 0.0 {
                let w = tls_weight(rs.r2[j], c2, mu);
                binary &= w == 0.0 || w == 1.0;
                top = top.max(w);
                *e = w;
            }
        }
        // Only relative weights shape the surrogate; rescaled so the largest is 1, the shape
        // prior keeps its weight against the data in early (small-μ, all-small-weight) rounds.
        let top = if top > 0.0 { top } else { 1.0 };
        for (j, e) in eff.iter_mut().enumerate() {
            *e = if d[j] > 0.0 { d[j] * *e / top } else { 0.0 };
        }
        keep_min_inliers(d, &rs.r2, eff, &mut rs.sorted);
        let round = ROUND_ITERATIONS.min(budget.saturating_sub(used));
        if round == 0 {
            break;
        }
        used += minimize(problem, eff, st, trial, lm, round, tol).iterations;
        weighted_residuals(problem, d, st, &mut rs.r2);
        if binary {
            break;
        }
        mu *= GNC_GROWTH;
    }
    // The truncated quadratic itself: binary weights, then a full solve on the inliers.
    binary_inliers(d, rs, c2, eff);
    let rest = budget.saturating_sub(used);
    let out = minimize(problem, eff, st, trial, lm, rest, tol);
    GncOutcome {
        iterations: used + out.iterations,
        last: Some(out),
    }
}

/// From a robust start: alternate binary inlier weights (`d_j` where `d_j ‖r_j‖² ≤ c2`, else 0) and
/// weighted least squares until the inlier set repeats (at most 5 rounds, `budget` iterations).
/// `eff` holds the start's weights on entry and the final inlier weights on exit.
#[allow(clippy::too_many_arguments)]
pub(crate) fn refine_inliers<P: LeastSquares>(
    problem: &P,
    d: &[f64],
    eff: &mut [f64],
    st: &mut P::State,
    trial: &mut P::State,
    lm: &mut LmScratch,
    rs: &mut RobustScratch,
    c2: f64,
    budget: usize,
    tol: f64,
) -> GncOutcome {
    let mut used = 0;
    let mut last = None;
    for _ in 0..5 {
        weighted_residuals(problem, d, st, &mut rs.r2);
        let changed = binary_inliers(d, rs, c2, eff);
        if !changed || used >= budget {
            break;
        }
        let out = minimize(problem, eff, st, trial, lm, budget - used, tol);
        used += out.iterations;
        last = Some(out);
    }
    GncOutcome {
        iterations: used,
        last,
    }
}

/// The truncated quadratic's weights for the residuals in `rs.r2`: `d_j` where `d_j ‖r_j‖² ≤ c2`,
/// else 0, with at least [`MIN_INLIERS`] kept. Returns whether any weight changed.
fn binary_inliers(d: &[f64], rs: &mut RobustScratch, c2: f64, eff: &mut [f64]) -> bool {
    let mut changed = false;
    for (j, e) in eff.iter_mut().enumerate() {
        let w = if d[j] > 0.0 && rs.r2[j] <= c2 {
            d[j]
        } else {
            0.0
        };
        changed |= w != *e;
        *e = w;
    }
    keep_min_inliers(d, &rs.r2, eff, &mut rs.sorted);
    changed
}

/// Give back their weight to the keypoints of smallest residual until [`MIN_INLIERS`] count.
fn keep_min_inliers(d: &[f64], r2: &[f64], eff: &mut [f64], sorted: &mut Vec<f64>) {
    let active = eff.iter().filter(|&&e| e > 0.0).count();
    if active >= MIN_INLIERS {
        return;
    }
    sorted.clear();
    sorted.extend(r2.iter().copied().filter(|v| !v.is_nan()));
    sorted.sort_by(f64::total_cmp);
    let Some(&cut) = MIN_INLIERS
        .min(sorted.len())
        .checked_sub(1)
        .and_then(|i| sorted.get(i))
    else {
        return;
    };
    for (j, e) in eff.iter_mut().enumerate() {
        if d[j] > 0.0 && r2[j] <= cut && *e < d[j] {
            *e = d[j];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tls_weights_go_from_convex_to_truncated() {
        // Small μ: weights ∝ 1/|r| (an ℓ1-like convex surrogate), none zero.
        let (a, b) = (tls_weight(1.0, 1.0, 1e-6), tls_weight(4.0, 1.0, 1e-6));
        assert!(a > 0.0 && (a / b - 2.0).abs() < 1e-2);
        // Large μ: the truncated quadratic's 0/1 weights around c².
        assert_eq!(tls_weight(0.9, 1.0, 1e6), 1.0);
        assert_eq!(tls_weight(1.1, 1.0, 1e6), 0.0);
        let mid = tls_weight(1.0, 1.0, 1.0);
        assert!(mid > 0.0 && mid < 1.0);
    }

    #[test]
    fn noise_estimate_counts_degrees_of_freedom() {
        assert_eq!(mean_noise_var(&[2.0, 2.0, f64::NAN], 2), Some(2.0));
        assert_eq!(mean_noise_var(&[2.0, 2.0], 4), None);
    }
}
