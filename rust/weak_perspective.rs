//! Weak-perspective fit: `min ½‖(W − s R̄ S(c) − t 1ᵀ) D^½‖²_F + λ/2 Σ (c_i/σ_i)²` (intrinsics
//! unknown), under the robust loss of [`crate::robust`] by default.
//!
//! Initialised by the convex relaxation, refined by alternating closed-form updates of (s, t) and c
//! with a Gauss–Newton step on SO(3) for the rotation, and finished by Levenberg–Marquardt on all
//! parameters jointly, which converges quadratically where the alternation would crawl. The depth
//! reversal of the relaxed rotation (exact for planar shapes, a near-tie for flat ones) is refined
//! too, and the lower objective wins.

use nalgebra::{Matrix3, Vector2, Vector3};

use crate::error::{InputError, Result};
use crate::fit::WeakPerspective;
use crate::lm::{
    accumulate_point, add_shape_prior, minimize, shape_prior_methods, symmetrize, LeastSquares,
    LmOutcome, LmScratch,
};
use crate::observations::{FitOptions, Observations, Prior};
use crate::relaxation::{planar_pair, relax};
use crate::robust::{
    graduated_non_convexity, mean_noise_var, polish_prior, truncated_cost, weighted_residuals,
    RobustScratch,
};
use crate::rotation::{exp_so3, skew};
use crate::shape::{Axes, ShapeModel};
use crate::starts::{
    distinct, good_fit, initial_lam, inlier_threshold, is_planar, rivals, within_rival, NEAR_TOL,
    PRIOR_PASSES,
};
use crate::status::FitStatus;

/// Alternation sweeps before the joint finish: enough to settle the coupled scale and shape.
const SWEEPS: usize = 3;

pub use crate::fit::{WeakPerspectiveAlternative, WeakPerspectiveFit};
pub use crate::starts::{DISTINCT_DEG, PLANAR_THICKNESS};

/// Buffers of a fit, reused across fits (see [`crate::batch`]).
#[derive(Debug, Default, Clone)]
pub struct WeakPerspectiveScratch {
    pub(crate) obs: Observations,
    lm: LmScratch,
    states: [WpState; 3],
    /// Effective (inlier) weights of `states[0]` and `states[1]`.
    pub(crate) eff: [Vec<f64>; 2],
    robust: RobustScratch,
    ridge: Vec<f64>,
    rhs: Vec<f64>,
    /// How many of `states` are starts worth a full-perspective refinement (winner first).
    starts: usize,
    /// Objective of each start (normalised units).
    costs: [f64; 2],
}

#[derive(Debug, Default, Clone)]
pub(crate) struct WpState {
    pub r: Matrix3<f64>,
    pub t: Vector2<f64>,
    pub s: f64,
    pub c: Vec<f64>,
}

/// Fit `model` to `keypoints` (p, pixels) with optional `weights` (p, ≥ 0).
pub fn fit_weak_perspective(
    keypoints: &[Vector2<f64>],
    model: &ShapeModel,
    weights: Option<&[f64]>,
    opts: &FitOptions,
) -> Result<WeakPerspectiveFit> {
    fit_weak_perspective_with(
        &mut WeakPerspectiveScratch::default(),
        keypoints,
        model,
        weights,
        opts,
    )
}

/// [`fit_weak_perspective`] with caller-owned buffers.
pub fn fit_weak_perspective_with(
    scratch: &mut WeakPerspectiveScratch,
    keypoints: &[Vector2<f64>],
    model: &ShapeModel,
    weights: Option<&[f64]>,
    opts: &FitOptions,
) -> Result<WeakPerspectiveFit> {
    opts.validate()?;
    scratch.obs.load(model, keypoints, weights)?;
    let out = solve_normalised(scratch, model, opts, false);
    let obs = &scratch.obs;
    let spread = obs.spread;
    let to_px = |st: &WpState| (obs.centroid + st.t * spread, st.s * spread);
    let (translation, scale) = to_px(&scratch.states[0]);
    let best = &scratch.states[0];
    let alternatives = (1..scratch.starts)
        .map(|i| {
            let st = &scratch.states[i];
            let (translation, scale) = to_px(st);
            WeakPerspectiveAlternative {
                rotation: st.r,
                placement: WeakPerspective { scale, translation },
                coeffs: st.c.clone(),
                residual: scratch.costs[i] * spread * spread,
            }
        })
        .filter(|a| {
            a.rotation.iter().chain(&a.coeffs).all(|v| v.is_finite())
                && a.placement.scale.is_finite()
                && a.residual.is_finite()
        })
        .collect();
    let fit = WeakPerspectiveFit {
        rotation: best.r,
        projection: WeakPerspective { scale, translation },
        coeffs: best.c.clone(),
        residual: scratch.costs[0] * spread * spread,
        iterations: out.iterations,
        status: out.status,
        inliers: scratch.eff[0].iter().map(|&e| e > 0.0).collect(),
        lam: if model.num_components() == 0 {
            0.0
        } else {
            out.lam * spread * spread
        },
        robust_scale: out.c2.map(|c2| c2.sqrt() * spread),
        alternatives,
    };
    let finite = fit
        .rotation
        .iter()
        .chain(fit.projection.translation.iter())
        .chain(&fit.coeffs)
        .all(|v| v.is_finite());
    let scale = fit.projection.scale;
    if !finite || !(scale > 0.0) || !scale.is_finite() || !fit.residual.is_finite() {
        return Err(InputError::IllConditioned("weak perspective"));
    }
    Ok(fit)
}

/// What [`solve_normalised`] settled on, in normalised units.
#[derive(Debug, Clone, Copy)]
pub(crate) struct NormalisedOutcome {
    pub iterations: usize,
    pub status: FitStatus,
    /// Final prior weight.
    pub lam: f64,
    /// Squared inlier threshold, `None` with the robust loss off.
    pub c2: Option<f64>,
}

/// The fit on the unit-spread observations in `scratch.obs`; the winner is left in `states[0]`
/// with its inlier weights in `eff[0]`.
///
/// `start_only` (a full-perspective fit's start) skips the final polish of the automatic prior,
/// which the full-perspective refinement redoes on its own residuals.
pub(crate) fn solve_normalised(
    scratch: &mut WeakPerspectiveScratch,
    model: &ShapeModel,
    opts: &FitOptions,
    start_only: bool,
) -> NormalisedOutcome {
    let k = model.num_components();
    let WeakPerspectiveScratch {
        obs,
        lm,
        states,
        eff,
        robust,
        ridge,
        rhs,
        starts,
        costs,
    } = scratch;
    let d = &obs.d[..];
    let lam0 = initial_lam(opts, obs.spread);
    let problem = WpProblem::new(model, &obs.w, lam0);
    for st in states.iter_mut() {
        st.c.clear();
        st.c.resize(k, 0.0);
    }
    set_starts(model, obs, states);
    let mut c2: Option<f64> = None;
    let mut bufs = RefineBuffers {
        lm,
        robust,
        ridge,
        rhs,
    };
    let runs = refine_starts(
        &problem, obs, opts, states, eff, costs, starts, &mut c2, &mut bufs,
    );
    // The winner is always in `best`, `eff_a`, `costs[0]`.
    let (mut run_a, mut run_b) = runs;
    let [best, candidate, trial] = states;
    let [eff_a, eff_b] = eff;
    // The automatic prior: the noise variance of each start's inliers, then a polish at it.
    if opts.lam == Prior::Auto && k > 0 && !start_only {
        let both = [
            (&mut *best, &*eff_a, &mut run_a),
            (&mut *candidate, &*eff_b, &mut run_b),
        ];
        for (st, e, run) in both.into_iter().take(*starts) {
            polish_start(model, &obs.w, opts, st, e, run, trial, &mut bufs);
        }
    }
    // A second start that is no rival, or that came back to the winner, is no alternative.
    if *starts == 2 {
        let states = [&mut *best, &mut *candidate];
        let runs = [&mut run_a, &mut run_b];
        if !rank_starts(model, obs, c2, states, [eff_a, eff_b], runs, bufs.robust) {
            *starts = 1;
        }
    }
    let (out_a, iter_a, lam) = run_a;
    // Each start's residual: its truncated cost at its own λ.
    for (i, st) in [&*best, &*candidate].into_iter().enumerate().take(*starts) {
        let own = WpProblem::new(model, &obs.w, if i == 0 { lam } else { run_b.2 });
        costs[i] = truncated_cost(&own, d, d, st, c2, &mut bufs.robust.r2);
    }
    NormalisedOutcome {
        iterations: iter_a,
        status: out_a.status,
        lam,
        c2,
    }
}

/// The initial poses of the two starts on the loaded observations: both solutions of a planar
/// shape's ambiguity in closed form, or else the convex relaxation and its depth reversal.
fn set_starts(model: &ShapeModel, obs: &Observations, [best, candidate, _]: &mut [WpState; 3]) {
    let d = &obs.d[..];
    match is_planar(obs)
        .then(|| planar_pair(model, &obs.w, d, &obs.axes))
        .flatten()
    {
        Some([a, b]) => {
            (best.r, best.s, best.t) = (a.rotation, a.scale, a.translation);
            (candidate.r, candidate.s, candidate.t) = (b.rotation, b.scale, b.translation);
        }
        None => {
            let init = relax(model, &obs.w, d);
            (best.r, best.s, best.t) = (init.rotation, init.scale, init.translation);
            // Depth reversal: reflect the scene in the image plane and the model in its
            // thinnest plane.
            candidate.r = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0))
                * init.rotation
                * thin_axis_reflection(&obs.axes);
        }
    }
}

/// What the refinement of one start did: its last solve, the iterations spent and its final λ.
type Run = (LmOutcome, usize, f64);

/// Refine the first start, and the second (the reversal) where one sweep already brings it near
/// the first solution's cost (flat shapes, noisy views) and always for planar shapes — elsewhere
/// it is a clearly worse local minimum. Leaves each refined start's truncated cost in `costs` and
/// their count in `starts`; returns their runs (the second a copy of the first when not refined).
#[allow(clippy::too_many_arguments)]
fn refine_starts(
    problem: &WpProblem,
    obs: &Observations,
    opts: &FitOptions,
    [best, candidate, trial]: &mut [WpState; 3],
    [eff_a, eff_b]: &mut [Vec<f64>; 2],
    costs: &mut [f64; 2],
    starts: &mut usize,
    c2: &mut Option<f64>,
    bufs: &mut RefineBuffers,
) -> (Run, Run) {
    let d = &obs.d[..];
    let run_a = refine_start(problem, d, obs.spread, opts, best, trial, eff_a, c2, bufs);
    costs[0] = truncated_cost(problem, d, d, best, *c2, &mut bufs.robust.r2);
    let eff_sum: f64 = eff_a.iter().sum();
    problem.alternate(eff_a, candidate, 1, bufs.ridge, bufs.rhs);
    let near_tie = is_planar(obs)
        || (!good_fit(run_a.0.cost, eff_sum)
            && within_rival(
                truncated_cost(problem, d, d, candidate, *c2, &mut bufs.robust.r2),
                costs[0],
                obs.weight_sum,
            ));
    *starts = 1;
    let mut run_b = run_a;
    if near_tie {
        run_b = refine_start(
            problem, d, obs.spread, opts, candidate, trial, eff_b, c2, bufs,
        );
        costs[1] = truncated_cost(problem, d, d, candidate, *c2, &mut bufs.robust.r2);
        *starts = 2;
    }
    (run_a, run_b)
}

/// The automatic prior's polish of one refined start `st` (inlier weights `eff`): λ set to the
/// noise variance of its inliers and re-solved, up to [`PRIOR_PASSES`] times.
#[allow(clippy::too_many_arguments)]
fn polish_start(
    model: &ShapeModel,
    w: &[Vector2<f64>],
    opts: &FitOptions,
    st: &mut WpState,
    eff: &[f64],
    run: &mut Run,
    trial: &mut WpState,
    bufs: &mut RefineBuffers,
) {
    let mut polish = WpProblem::new(model, w, run.2);
    let rest = opts.max_iter.saturating_sub(run.1);
    polish_prior(
        &mut polish,
        eff,
        st,
        trial,
        bufs.lm,
        &mut bufs.robust.r2,
        PRIOR_PASSES,
        rest,
        opts.tol,
    )
    .fold_into(&mut run.0, &mut run.1);
    polish.normalise_sign(st);
    run.2 = polish.lam;
}

/// Rank the two refined starts on one objective, the truncated cost at the first start's λ: the
/// better one, with its inlier weights and run, goes first. Returns whether the other is an
/// alternative: a rival, and a solution distinct from the winner.
fn rank_starts(
    model: &ShapeModel,
    obs: &Observations,
    c2: Option<f64>,
    [best, candidate]: [&mut WpState; 2],
    [eff_a, eff_b]: [&mut Vec<f64>; 2],
    [run_a, run_b]: [&mut Run; 2],
    robust: &mut RobustScratch,
) -> bool {
    let d = &obs.d[..];
    let common = WpProblem::new(model, &obs.w, run_a.2);
    let a = truncated_cost(&common, d, d, best, c2, &mut robust.r2);
    let b = truncated_cost(&common, d, d, candidate, c2, &mut robust.r2);
    if b < a {
        std::mem::swap(best, candidate);
        std::mem::swap(eff_a, eff_b);
        std::mem::swap(run_a, run_b);
    }
    rivals(is_planar(obs), a, b, obs.weight_sum) && distinct(&best.r, &candidate.r)
}

struct RefineBuffers<'a> {
    lm: &'a mut LmScratch,
    robust: &'a mut RobustScratch,
    ridge: &'a mut Vec<f64>,
    rhs: &'a mut Vec<f64>,
}

/// Least squares from a start (alternation, then Levenberg–Marquardt), then the robust loss on
/// it, the threshold `c2` set on the first start; returns (outcome, iterations, final λ).
#[allow(clippy::too_many_arguments)]
fn refine_start(
    start: &WpProblem,
    d: &[f64],
    spread: f64,
    opts: &FitOptions,
    st: &mut WpState,
    trial: &mut WpState,
    eff: &mut Vec<f64>,
    c2: &mut Option<f64>,
    b: &mut RefineBuffers,
) -> (LmOutcome, usize, f64) {
    let params = 6 + st.c.len();
    let sweeps = start.alternate(d, st, SWEEPS.min(opts.max_iter), b.ridge, b.rhs);
    let budget = opts.max_iter.saturating_sub(sweeps);
    // With the prior still to be estimated, this first solve only has to get near; the polish at
    // the estimated λ finishes it to `tol`.
    let first_tol = if opts.lam == Prior::Auto && !st.c.is_empty() {
        opts.tol.max(NEAR_TOL)
    } else {
        opts.tol
    };
    let mut out = minimize(start, d, st, trial, b.lm, budget, first_tol);
    let mut used = sweeps + out.iterations;
    eff.clear();
    eff.extend_from_slice(d);
    if c2.is_none() {
        *c2 = inlier_threshold(opts, spread);
    }
    weighted_residuals(start, d, st, &mut b.robust.r2);
    let outliers_suspected = c2.is_some_and(|c2| b.robust.r2.iter().any(|&r| r > c2));
    // Where the robust loss has work to do, the automatic prior is first re-estimated from all
    // residuals: outliers inflate it, which is what the robust stage needs — a stiff shape cannot
    // bend towards them.
    let mut lam = start.lam;
    if outliers_suspected && opts.lam == Prior::Auto && !st.c.is_empty() {
        if let Some(var) = mean_noise_var(&b.robust.r2, params) {
            lam = var.max(start.lam);
            let rest = opts.max_iter.saturating_sub(used);
            let refit = WpProblem::new(start.model, start.w, lam);
            out = minimize(&refit, d, st, trial, b.lm, rest, opts.tol);
            used += out.iterations;
        }
    }
    let problem = &WpProblem::new(start.model, start.w, lam);
    if let Some(c2) = c2.filter(|_| outliers_suspected) {
        let rest = opts.max_iter.saturating_sub(used);
        graduated_non_convexity(
            problem, d, eff, st, trial, b.lm, b.robust, c2, rest, opts.tol,
        )
        .fold_into(&mut out, &mut used);
    }
    problem.normalise_sign(st);
    (out, used, lam)
}

/// The starts left by the last [`solve_normalised`] or [`set_rotation_start`], the best first,
/// each with its inlier weights.
pub(crate) fn starts(scratch: &WeakPerspectiveScratch) -> impl Iterator<Item = (&WpState, &[f64])> {
    scratch.states[..scratch.starts]
        .iter()
        .zip(scratch.eff.iter().map(|e| &e[..]))
}

/// The single start of rotation `r`, the mean shape and closed-form (s, t̄), on the loaded
/// observations.
pub(crate) fn set_rotation_start(
    scratch: &mut WeakPerspectiveScratch,
    model: &ShapeModel,
    r: Matrix3<f64>,
) {
    let problem = WpProblem::new(model, &scratch.obs.w, 0.0);
    let st = &mut scratch.states[0];
    st.r = r;
    st.c.clear();
    st.c.resize(model.num_components(), 0.0);
    problem.update_scale_translation(&scratch.obs.d, st);
    problem.normalise_sign(st);
    scratch.eff[0].clear();
    scratch.eff[0].extend_from_slice(&scratch.obs.d);
    scratch.starts = 1;
}

/// `I − 2 n nᵀ` for the weighted mean shape's axis of least spread `n`.
fn thin_axis_reflection(axes: &Axes) -> Matrix3<f64> {
    let n = axes.vectors.column(2).into_owned();
    Matrix3::identity() - n * n.transpose() * 2.0
}

/// The objective on unit-spread keypoints, λ rescaled to match; weights are passed per call.
pub(crate) struct WpProblem<'a> {
    model: &'a ShapeModel,
    w: &'a [Vector2<f64>],
    lam: f64,
}

impl<'a> WpProblem<'a> {
    fn new(model: &'a ShapeModel, w: &'a [Vector2<f64>], lam: f64) -> Self {
        Self { model, w, lam }
    }

    #[inline]
    fn residual(&self, st: &WpState, j: usize) -> Vector2<f64> {
        let y = st.r * self.model.point(j, &st.c);
        self.w[j] - Vector2::new(y.x, y.y) * st.s - st.t
    }

    fn cost_of(&self, d: &[f64], st: &WpState) -> f64 {
        let mut f = 0.0;
        for (j, &dj) in d.iter().enumerate() {
            if dj > 0.0 {
                f += dj * self.residual(st, j).norm_squared();
            }
        }
        0.5 * f + self.prior_cost(st)
    }

    /// Make the scale positive: `(s, R) ~ (−s, diag(−1, −1, 1) R)` project identically.
    fn normalise_sign(&self, st: &mut WpState) {
        if st.s < 0.0 {
            st.s = -st.s;
            st.r = Matrix3::from_diagonal(&Vector3::new(-1.0, -1.0, 1.0)) * st.r;
        }
    }

    /// Up to `sweeps` rounds of closed-form (s, t), ridge c and a Gauss–Newton rotation step;
    /// stops early once a sweep gains less than 0.1%. Returns the sweeps done.
    fn alternate(
        &self,
        d: &[f64],
        st: &mut WpState,
        sweeps: usize,
        ridge: &mut Vec<f64>,
        rhs: &mut Vec<f64>,
    ) -> usize {
        let k = st.c.len();
        let mut cost = f64::INFINITY;
        for sweep in 0..sweeps {
            self.update_scale_translation(d, st);
            if k > 0 {
                self.update_coeffs(d, st, ridge, rhs);
            }
            self.update_rotation(d, st);
            let new_cost = self.cost_of(d, st);
            if cost.is_finite() && cost - new_cost <= 1e-3 * cost {
                return sweep + 1;
            }
            cost = new_cost;
        }
        sweeps
    }

    /// Weighted least squares of `w ≈ s q + t` for the projected shape `q`; two passes, since
    /// centring after summing would cancel digits for models whose origin is far from their points.
    fn update_scale_translation(&self, d: &[f64], st: &mut WpState) {
        let (mut qm, mut wm) = (Vector2::zeros(), Vector2::zeros());
        let mut total = 0.0;
        for (j, &dj) in d.iter().enumerate() {
            let y = st.r * self.model.point(j, &st.c);
            qm += Vector2::new(y.x, y.y) * dj;
            wm += self.w[j] * dj;
            total += dj;
        }
        if !(total > 0.0) {
            return;
        }
        qm /= total;
        wm /= total;
        let (mut num, mut den) = (0.0, 0.0);
        for (j, &dj) in d.iter().enumerate() {
            let y = st.r * self.model.point(j, &st.c);
            let q = Vector2::new(y.x, y.y) - qm;
            num += dj * q.dot(&(self.w[j] - wm));
            den += dj * q.norm_squared();
        }
        if den > 0.0 {
            st.s = num / den;
        }
        st.t = wm - qm * st.s;
    }

    fn update_coeffs(&self, d: &[f64], st: &mut WpState, ridge: &mut Vec<f64>, rhs: &mut Vec<f64>) {
        let k = st.c.len();
        ridge.clear();
        ridge.resize(k * k, 0.0);
        rhs.clear();
        rhs.resize(k, 0.0);
        for (j, &dj) in d.iter().enumerate() {
            if dj == 0.0 {
                continue;
            }
            let y0 = st.r * self.model.mean()[j];
            let target = self.w[j] - st.t - Vector2::new(y0.x, y0.y) * st.s;
            for a in 0..k {
                let ya = st.r * self.model.mode(a)[j] * st.s;
                let qa = Vector2::new(ya.x, ya.y);
                rhs[a] += dj * qa.dot(&target);
                for b in a..k {
                    let yb = st.r * self.model.mode(b)[j] * st.s;
                    ridge[a * k + b] += dj * qa.dot(&Vector2::new(yb.x, yb.y));
                }
            }
        }
        symmetrize(ridge, k);
        let trace: f64 = (0..k).map(|a| ridge[a * k + a]).sum();
        for a in 0..k {
            ridge[a * k + a] += self.lam * self.model.precision(a) + 1e-12 * trace;
        }
        if crate::spd::solve_spd_in_place(ridge, rhs, k) {
            st.c.copy_from_slice(rhs);
        }
    }

    /// One Gauss–Newton step on SO(3), halved until the rotation part of the cost decreases.
    fn update_rotation(&self, d: &[f64], st: &mut WpState) {
        let mut h = Matrix3::zeros();
        let mut g = Vector3::zeros();
        let mut cost = 0.0;
        for (j, &dj) in d.iter().enumerate() {
            if dj == 0.0 {
                continue;
            }
            let y = st.r * self.model.point(j, &st.c);
            let e = self.w[j] - Vector2::new(y.x, y.y) * st.s - st.t;
            let sk = skew(&y) * st.s;
            let jac = sk.fixed_rows::<2>(0);
            h += jac.transpose() * jac * dj;
            g += jac.transpose() * e * dj;
            cost += dj * e.norm_squared();
        }
        let Some(step) = h.try_inverse().map(|hi| -(hi * g)) else {
            return;
        };
        let mut scale = 1.0;
        for _ in 0..8 {
            let r = exp_so3(&(step * scale)) * st.r;
            let mut c = 0.0;
            for (j, &dj) in d.iter().enumerate() {
                if dj > 0.0 {
                    let y = r * self.model.point(j, &st.c);
                    c += dj * (self.w[j] - Vector2::new(y.x, y.y) * st.s - st.t).norm_squared();
                }
            }
            if c < cost {
                st.r = r;
                return;
            }
            scale *= 0.5;
        }
    }
}

impl LeastSquares for WpProblem<'_> {
    type State = WpState;

    shape_prior_methods!(WpState);

    fn cost(&self, d: &[f64], st: &WpState) -> Option<f64> {
        Some(self.cost_of(d, st))
    }

    fn residual_sq(&self, st: &WpState, j: usize) -> f64 {
        self.residual(st, j).norm_squared()
    }

    fn normal_equations(
        &self,
        d: &[f64],
        st: &WpState,
        h: &mut [f64],
        g: &mut [f64],
        jac: &mut [f64],
    ) -> f64 {
        let n = self.num_params();
        let mut f = 0.0;
        for (j, &dj) in d.iter().enumerate() {
            if dj == 0.0 {
                continue;
            }
            let y = st.r * self.model.point(j, &st.c);
            let e = self.w[j] - Vector2::new(y.x, y.y) * st.s - st.t;
            f += dj * e.norm_squared();
            let s = st.s;
            let (j0, j1) = jac.split_at_mut(n);
            // ∂e/∂δ = s P [Y]×, with R ← exp([δ]×) R.
            j0[..6].copy_from_slice(&[0.0, -s * y.z, s * y.y, -1.0, 0.0, -y.x]);
            j1[..6].copy_from_slice(&[s * y.z, 0.0, -s * y.x, 0.0, -1.0, -y.y]);
            for i in 0..self.model.num_components() {
                let b = st.r * self.model.mode(i)[j];
                j0[6 + i] = -s * b.x;
                j1[6 + i] = -s * b.y;
            }
            accumulate_point(h, g, jac, [e.x, e.y], dj, n);
        }
        add_shape_prior(self.model, self.lam, &st.c, f, h, g, n)
    }

    fn retract(&self, st: &WpState, step: &[f64], out: &mut WpState) {
        out.r = exp_so3(&Vector3::new(step[0], step[1], step[2])) * st.r;
        out.t = st.t + Vector2::new(step[3], step[4]);
        out.s = st.s + step[5];
        for ((o, c), dc) in out.c.iter_mut().zip(&st.c).zip(&step[6..]) {
            *o = c + dc;
        }
    }
}
