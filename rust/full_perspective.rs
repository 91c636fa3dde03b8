//! Full-perspective fit (intrinsics known): metric rotation, translation and shape.
//!
//! Initialised from the weak-perspective solutions (or a caller's R0) and their inliers, refined by
//! Levenberg–Marquardt on the weighted reprojection error
//! `½ Σ d_j ‖u_j − π(K (R S_j(c) + T))‖² + λ/2 Σ (c_i/σ_i)²`, the maximum-likelihood objective
//! under pixel noise, which stops on its gradient; then the robust loss's inlier refinement and the
//! automatic prior's polish. Steps that put a weighted keypoint behind the camera are rejected.
//! (The paper's object-space alternation between the two — closed-form depths, Procrustes, ridge —
//! changed no result on any suite of `benches/` and cost 10% of a fit, so it was dropped.)

use nalgebra::{Matrix3, Vector2, Vector3};

use crate::camera::Intrinsics;
use crate::error::{InputError, Result};
use crate::fit::FullPerspective;
use crate::lm::{
    accumulate_point, add_shape_prior, minimize, shape_prior_methods, LeastSquares, LmOutcome,
    LmScratch,
};
use crate::observations::{FitOptions, Observations, Prior, Robust};
use crate::robust::{
    polish_prior, refine_inliers, tightened_threshold, truncated_cost, weighted_residuals,
    RobustScratch,
};
use crate::rotation::{exp_so3, is_rotation, project_to_so3, skew};
use crate::shape::ShapeModel;
use crate::starts::{
    distinct, good_fit, initial_lam, inlier_threshold, is_planar, within_rival, Ranking, Scored,
    NEAR_TOL, PRIOR_PASSES,
};
use crate::status::FitStatus;
// A full-perspective fit starts from weak-perspective fits: their machinery, not shared rules.
use crate::weak_perspective::{
    set_rotation_start, solve_normalised, starts as weak_starts, NormalisedOutcome,
    WeakPerspectiveScratch, WpState,
};

pub use crate::fit::{FullPerspectiveAlternative, FullPerspectiveFit};

/// Budget of the weak-perspective starts.
const START_MAX_ITER: usize = 4;
const START_TOL: f64 = 1e-6;

/// Buffers of a fit, reused across fits.
#[derive(Debug, Default, Clone)]
pub struct FullPerspectiveScratch {
    wp: WeakPerspectiveScratch,
    lm: LmScratch,
    robust: RobustScratch,
    states: [FpState; 3],
    /// Inlier weights of `states[0]` (the winner) and `states[1]`.
    eff: [Vec<f64>; 2],
}

#[derive(Debug, Default, Clone)]
pub(crate) struct FpState {
    r: Matrix3<f64>,
    t: Vector3<f64>,
    c: Vec<f64>,
}

/// Fit `model` to `keypoints` (p, pixels) seen by a camera with intrinsics `k`.
pub fn fit_full_perspective(
    keypoints: &[Vector2<f64>],
    k: &Matrix3<f64>,
    model: &ShapeModel,
    weights: Option<&[f64]>,
    r0: Option<&Matrix3<f64>>,
    opts: &FitOptions,
) -> Result<FullPerspectiveFit> {
    fit_full_perspective_with(
        &mut FullPerspectiveScratch::default(),
        keypoints,
        k,
        model,
        weights,
        r0,
        opts,
    )
}

/// [`fit_full_perspective`] with caller-owned buffers.
pub fn fit_full_perspective_with(
    scratch: &mut FullPerspectiveScratch,
    keypoints: &[Vector2<f64>],
    k: &Matrix3<f64>,
    model: &ShapeModel,
    weights: Option<&[f64]>,
    r0: Option<&Matrix3<f64>>,
    opts: &FitOptions,
) -> Result<FullPerspectiveFit> {
    opts.validate()?;
    let camera = Intrinsics::from_matrix(k)?;
    let r0 = checked_start_rotation(r0)?;
    scratch.wp.obs.load(model, keypoints, weights)?;
    let wp_out = weak_perspective_starts(&mut scratch.wp, model, r0, opts);
    let FullPerspectiveScratch {
        wp,
        lm,
        robust,
        states,
        eff,
    } = scratch;
    let obs = &wp.obs;
    let planar = is_planar(obs);
    let mut run = Refinement {
        problem: FpProblem {
            model,
            u: keypoints,
            camera,
            inv_spread: 1.0 / obs.spread,
            lam: wp_out.lam,
        },
        d: &obs.d,
        spread: obs.spread,
        opts,
        lm,
        robust,
        start_lam: wp_out.lam,
        c2: wp_out.c2,
        own_threshold: r0.is_some(),
        tightened: false,
    };
    // The winner and the runner-up, ranked at the first start's λ.
    let mut ranking = Ranking::default();
    for (start, start_eff) in weak_starts(wp) {
        if !planar
            && ranking
                .best
                .is_some_and(|b| good_fit(b.cost, obs.weight_sum))
        {
            break;
        }
        let [winner, current, trial] = &mut *states;
        let [eff_win, eff_cur] = &mut *eff;
        for st in [&mut *winner, &mut *current, &mut *trial] {
            st.c.resize(model.num_components(), 0.0);
        }
        eff_cur.clear();
        eff_cur.extend_from_slice(start_eff);
        from_weak_start(&camera, obs, start, current);
        let this = run.refine(current, trial, eff_cur, &mut ranking);
        if ranking.offer(this) {
            std::mem::swap(winner, current);
            std::mem::swap(eff_win, eff_cur);
        }
    }
    let c2 = run.c2;
    finish(model, obs, states, &eff[0], &ranking, wp_out.lam, c2)
}

/// A caller's start rotation, checked (finite, a proper rotation) and projected onto SO(3).
fn checked_start_rotation(r0: Option<&Matrix3<f64>>) -> Result<Option<Matrix3<f64>>> {
    let Some(r) = r0 else {
        return Ok(None);
    };
    if let Some(index) = r.transpose().iter().position(|v| !v.is_finite()) {
        return Err(InputError::NonFinite { name: "R0", index });
    }
    if !is_rotation(r, 1e-6) {
        return Err(InputError::InvalidParameter {
            name: "R0",
            reason: "must be a proper rotation matrix (orthonormal, det +1)".into(),
        });
    }
    Ok(Some(project_to_so3(r)))
}

/// The starts, left in `wp` on its loaded observations: the caller's rotation `r0` with the mean
/// shape, or else the weak-perspective fit's solutions; with the prior weight and inlier threshold
/// they come with.
fn weak_perspective_starts(
    wp: &mut WeakPerspectiveScratch,
    model: &ShapeModel,
    r0: Option<Matrix3<f64>>,
    opts: &FitOptions,
) -> NormalisedOutcome {
    match r0 {
        Some(r) => {
            set_rotation_start(wp, model, r);
            NormalisedOutcome {
                iterations: 0,
                status: FitStatus::Converged,
                lam: initial_lam(opts, wp.obs.spread),
                c2: None,
            }
        }
        None => {
            // The start only has to be near: weak perspective cannot fit perspective data exactly,
            // and Gauss–Newton crawls on such large residuals.
            let start_opts = FitOptions {
                max_iter: opts.max_iter.min(START_MAX_ITER),
                tol: START_TOL,
                ..*opts
            };
            solve_normalised(wp, model, &start_opts, true)
        }
    }
}

/// A weak-perspective start as a full-perspective state: its t̄ is the image of the model origin,
/// and s = f / depth.
fn from_weak_start(camera: &Intrinsics, obs: &Observations, start: &WpState, st: &mut FpState) {
    let s_px = start.s * obs.spread;
    let t_px = obs.centroid + start.t * obs.spread;
    let depth = camera.focal() / s_px.max(1e-300);
    st.r = start.r;
    st.t = camera.ray(&t_px) * depth;
    st.c.copy_from_slice(&start.c);
}

/// The refinement of one start after another: the objective, the buffers, and the inlier threshold
/// every start shares.
struct Refinement<'a> {
    problem: FpProblem<'a>,
    /// The keypoints' weights.
    d: &'a [f64],
    spread: f64,
    opts: &'a FitOptions,
    lm: &'a mut LmScratch,
    robust: &'a mut RobustScratch,
    /// The prior weight every start begins at (the weak-perspective fit's).
    start_lam: f64,
    /// The squared inlier threshold (normalised), `None` with the robust loss off.
    c2: Option<f64>,
    /// The threshold is set here, on the first start (one from a caller's R0 comes without one).
    own_threshold: bool,
    /// The threshold tightens once, on the first start, so every start is scored with the same one.
    tightened: bool,
}

/// What a start's refinement has done so far: its last solve, and the iterations spent.
type Done = (LmOutcome, usize);

impl Refinement<'_> {
    /// Levenberg–Marquardt from `st` on its inlier weights `eff`, then the robust stage and the
    /// automatic prior's polish; returns the start scored for `ranking`.
    fn refine(
        &mut self,
        st: &mut FpState,
        trial: &mut FpState,
        eff: &mut [f64],
        ranking: &mut Ranking,
    ) -> Scored {
        let opts = self.opts;
        self.problem.lam = self.start_lam;
        ensure_in_front(&self.problem, eff, st);
        // With the prior still to be estimated, the first solve only has to get near: the polish
        // at the estimated λ finishes it to `tol`.
        let auto_prior = opts.lam == Prior::Auto && self.problem.model.num_components() > 0;
        let tol = if auto_prior {
            opts.tol.max(NEAR_TOL)
        } else {
            opts.tol
        };
        let out = minimize(&self.problem, eff, st, trial, self.lm, opts.max_iter, tol);
        let mut done = (out, out.iterations);
        if self.c2.is_none() && self.own_threshold {
            self.c2 = inlier_threshold(opts, self.spread);
        }
        if let Some(c2) = self.c2 {
            self.robust_stage(c2, st, trial, eff, &mut done);
        }
        if auto_prior {
            let rest = opts.max_iter.saturating_sub(done.1);
            let (lm, r2) = (&mut *self.lm, &mut self.robust.r2);
            let tol = opts.tol;
            polish_prior(
                &mut self.problem,
                eff,
                st,
                trial,
                lm,
                r2,
                PRIOR_PASSES,
                rest,
                tol,
            )
            .fold_into(&mut done.0, &mut done.1);
        }
        self.score(st, eff, done, ranking)
    }

    /// The robust loss's inlier refinement at the threshold `c2`; for a rigid model under the
    /// automatic threshold the threshold then tightens, once, to the keypoints' noise.
    fn robust_stage(
        &mut self,
        c2: f64,
        st: &mut FpState,
        trial: &mut FpState,
        eff: &mut [f64],
        done: &mut Done,
    ) {
        self.inliers_at(c2, st, trial, eff, done);
        // A rigid model fitted under full perspective has no model error: its residuals are the
        // keypoints' noise, so the automatic threshold tightens to what that noise supports. (A
        // deformable class model's residuals carry the shape error the noise estimate misses;
        // tightening there drops good keypoints — measured in docs/benchmarks.md.)
        let rigid = self.problem.model.num_components() == 0;
        if self.opts.robust != Robust::Auto || !rigid || self.tightened {
            return;
        }
        self.tightened = true;
        weighted_residuals(&self.problem, self.d, st, &mut self.robust.r2);
        let robust = &mut *self.robust;
        if let Some(tight) = tightened_threshold(&robust.r2, eff, c2, &mut robust.sorted) {
            self.c2 = Some(tight);
            self.inliers_at(tight, st, trial, eff, done);
        }
    }

    /// Binary inlier refinement at the threshold `c2` within the iterations left, added to `done`.
    fn inliers_at(
        &mut self,
        c2: f64,
        st: &mut FpState,
        trial: &mut FpState,
        eff: &mut [f64],
        done: &mut Done,
    ) {
        let opts = self.opts;
        let rest = opts.max_iter.saturating_sub(done.1);
        refine_inliers(
            &self.problem,
            self.d,
            eff,
            st,
            trial,
            self.lm,
            self.robust,
            c2,
            rest,
            opts.tol,
        )
        .fold_into(&mut done.0, &mut done.1);
    }

    /// A refined start's own objective (the residual it reports) and its score at the one common λ
    /// every start is ranked at.
    fn score(
        &mut self,
        st: &FpState,
        eff: &[f64],
        (out, used): Done,
        ranking: &mut Ranking,
    ) -> Scored {
        let (d, c2) = (self.d, self.c2);
        let cost = truncated_cost(&self.problem, d, eff, st, c2, &mut self.robust.r2);
        let own_lam = self.problem.lam;
        self.problem.lam = ranking.common_lam(own_lam);
        let score = truncated_cost(&self.problem, d, eff, st, c2, &mut self.robust.r2);
        self.problem.lam = own_lam;
        Scored {
            score,
            cost,
            status: out.status,
            iterations: used,
            lam: own_lam,
        }
    }
}

/// The fit, in pixels and the model's units: the winner of the ranked starts (`states[0]`, with
/// its inlier weights `eff`), and the runner-up (`states[1]`) as its alternative where it is one.
fn finish(
    model: &ShapeModel,
    obs: &Observations,
    states: &[FpState; 3],
    eff: &[f64],
    ranking: &Ranking,
    start_lam: f64,
    c2: Option<f64>,
) -> Result<FullPerspectiveFit> {
    let best = ranking.best.unwrap_or(Scored {
        score: f64::INFINITY,
        cost: f64::INFINITY,
        status: FitStatus::NoDescent,
        iterations: 0,
        lam: start_lam,
    });
    let winner = &states[0];
    let depths: Vec<f64> = (0..model.num_keypoints())
        .map(|j| (winner.r * model.point(j, &winner.c) + winner.t).z)
        .collect();
    let behind = depths
        .iter()
        .zip(&obs.d)
        .filter(|(z, &d)| d > 0.0 && **z <= 0.0)
        .count();
    let status = if behind > 0 {
        FitStatus::PointsBehindCamera
    } else {
        best.status
    };
    let spread2 = obs.spread * obs.spread;
    let fit = FullPerspectiveFit {
        rotation: winner.r,
        projection: FullPerspective {
            translation: winner.t,
            depths,
            points_behind_camera: behind,
        },
        coeffs: winner.c.clone(),
        residual: best.cost * spread2,
        iterations: best.iterations,
        status,
        inliers: eff.iter().map(|&e| e > 0.0).collect(),
        lam: if model.num_components() == 0 {
            0.0
        } else {
            best.lam * spread2
        },
        robust_scale: c2.map(|c2| c2.sqrt() * obs.spread),
        alternatives: alternative(obs, winner, &states[1], best.score, ranking.runner_up),
    };
    let finite = fit
        .rotation
        .iter()
        .chain(fit.projection.translation.iter())
        .chain(&fit.coeffs)
        .chain(&fit.projection.depths)
        .all(|v| v.is_finite());
    if !finite || !fit.residual.is_finite() {
        return Err(InputError::IllConditioned("full perspective"));
    }
    Ok(fit)
}

/// The runner-up `alt` (scored `runner_up`) as an alternative to the winner (scored `score`) when
/// it is a rival (always for planar shapes), a distinct solution and finite.
fn alternative(
    obs: &Observations,
    winner: &FpState,
    alt: &FpState,
    score: f64,
    runner_up: Option<Scored>,
) -> Vec<FullPerspectiveAlternative> {
    match runner_up {
        Some(other)
            if (is_planar(obs) || within_rival(other.score, score, obs.weight_sum))
                && distinct(&winner.r, &alt.r)
                && alt
                    .r
                    .iter()
                    .chain(alt.t.iter())
                    .chain(&alt.c)
                    .all(|v| v.is_finite())
                && other.cost.is_finite() =>
        {
            vec![FullPerspectiveAlternative {
                rotation: alt.r,
                placement: alt.t,
                coeffs: alt.c.clone(),
                residual: other.cost * (obs.spread * obs.spread),
            }]
        }
        _ => Vec::new(),
    }
}

/// Push the object along the optical axis until every weighted keypoint is in front of the camera.
fn ensure_in_front(problem: &FpProblem, d: &[f64], st: &mut FpState) {
    let mut min_z = f64::INFINITY;
    let mut max_extent: f64 = 0.0;
    for (j, &d) in d.iter().enumerate() {
        if d > 0.0 {
            let y = st.r * problem.model.point(j, &st.c);
            min_z = min_z.min((y + st.t).z);
            max_extent = max_extent.max(y.norm());
        }
    }
    if min_z <= 0.0 {
        st.t.z += max_extent - min_z + 1e-9;
    }
}

/// The reprojection objective, residuals divided by the keypoint spread; weights passed per call.
struct FpProblem<'a> {
    model: &'a ShapeModel,
    u: &'a [Vector2<f64>],
    camera: Intrinsics,
    inv_spread: f64,
    lam: f64,
}

impl LeastSquares for FpProblem<'_> {
    type State = FpState;

    shape_prior_methods!(FpState);

    fn cost(&self, d: &[f64], st: &FpState) -> Option<f64> {
        let mut f = 0.0;
        for (j, (u, &d)) in self.u.iter().zip(d).enumerate() {
            if d > 0.0 {
                let x = st.r * self.model.point(j, &st.c) + st.t;
                if !(x.z > 0.0) {
                    return None;
                }
                f += d * ((u - self.camera.project(&x)) * self.inv_spread).norm_squared();
            }
        }
        Some(0.5 * f + self.prior_cost(st))
    }

    fn residual_sq(&self, st: &FpState, j: usize) -> f64 {
        let x = st.r * self.model.point(j, &st.c) + st.t;
        if !(x.z > 0.0) {
            return f64::INFINITY;
        }
        ((self.u[j] - self.camera.project(&x)) * self.inv_spread).norm_squared()
    }

    fn normal_equations(
        &self,
        d: &[f64],
        st: &FpState,
        h: &mut [f64],
        g: &mut [f64],
        jac: &mut [f64],
    ) -> f64 {
        let n = self.num_params();
        let cam = &self.camera;
        let mut f = 0.0;
        for (j, (u, &d)) in self.u.iter().zip(d).enumerate() {
            if d == 0.0 {
                continue;
            }
            let y = st.r * self.model.point(j, &st.c);
            let x = y + st.t;
            let e = (u - cam.project(&x)) * self.inv_spread;
            f += d * e.norm_squared();
            // ∂e/∂x_cam = −Jπ / spread.
            let iz = 1.0 / x.z;
            let a = [
                -cam.fx * iz * self.inv_spread,
                -cam.skew * iz * self.inv_spread,
                (cam.fx * x.x + cam.skew * x.y) * iz * iz * self.inv_spread,
            ];
            let b = [
                0.0,
                -cam.fy * iz * self.inv_spread,
                cam.fy * x.y * iz * iz * self.inv_spread,
            ];
            // x_cam = exp([δ]×) Y + T: ∂/∂δ = −[Y]×, ∂/∂T = I, ∂/∂c_i = R b_i.
            let ys = -skew(&y);
            let (j0, j1) = jac.split_at_mut(n);
            for col in 0..3 {
                j0[col] = a[0] * ys[(0, col)] + a[1] * ys[(1, col)] + a[2] * ys[(2, col)];
                j1[col] = b[0] * ys[(0, col)] + b[1] * ys[(1, col)] + b[2] * ys[(2, col)];
                j0[3 + col] = a[col];
                j1[3 + col] = b[col];
            }
            for i in 0..self.model.num_components() {
                let m = st.r * self.model.mode(i)[j];
                j0[6 + i] = a[0] * m.x + a[1] * m.y + a[2] * m.z;
                j1[6 + i] = b[0] * m.x + b[1] * m.y + b[2] * m.z;
            }
            accumulate_point(h, g, jac, [e.x, e.y], d, n);
        }
        add_shape_prior(self.model, self.lam, &st.c, f, h, g, n)
    }

    fn retract(&self, st: &FpState, step: &[f64], out: &mut FpState) {
        out.r = exp_so3(&Vector3::new(step[0], step[1], step[2])) * st.r;
        out.t = st.t + Vector3::new(step[3], step[4], step[5]);
        for ((o, c), dc) in out.c.iter_mut().zip(&st.c).zip(&step[6..]) {
            *o = c + dc;
        }
    }
}
