//! Weak-perspective fit: `min ½‖(W − s R̄ S(c) − t 1ᵀ) D^½‖²_F + λ/2 ‖c‖²` (intrinsics unknown).
//!
//! Initialised by the convex relaxation, refined by alternating closed-form updates of (s, t) and c
//! with a Gauss–Newton step on SO(3) for the rotation, and finished by Levenberg–Marquardt on all
//! parameters jointly, which converges quadratically where the alternation would crawl. The depth
//! reversal of the relaxed rotation (exact for planar shapes, a near-tie for flat ones) is refined
//! too, and the lower objective wins.

use nalgebra::{Matrix3, Vector2, Vector3};

use crate::error::{FitError, Result};
use crate::lm::{accumulate_point, minimize, symmetrize, LeastSquares, LmScratch};
use crate::observations::{FitOptions, Observations};
use crate::relaxation::{relax, RelaxationScratch};
use crate::rotation::{exp_so3, skew};
use crate::shape::{Scatter, ShapeModel};

/// Result of a weak-perspective fit, in the caller's pixel units.
#[derive(Debug, Clone, PartialEq)]
pub struct WeakPerspectiveFit {
    /// Full 3×3 proper rotation; its first two rows are R̄.
    pub rotation: Matrix3<f64>,
    /// Image position (px) of the model origin.
    pub translation: Vector2<f64>,
    /// Pixels per model unit.
    pub scale: f64,
    pub coeffs: Vec<f64>,
    /// Final objective `½ Σ d_j ‖r_j‖² + λ/2 ‖c‖²`, in px².
    pub residual: f64,
    pub iterations: usize,
    pub converged: bool,
}

/// Alternation sweeps before the joint finish: enough to settle the coupled scale and shape.
const SWEEPS: usize = 3;

/// A second start is refined when its cost is within this factor of the first's.
pub(crate) const RIVAL_RATIO: f64 = 4.0;

/// A fit whose RMS residual is below 1% of the keypoint spread explains the keypoints: further
/// starts are for escaping wrong local minima, whose residuals are far larger.
pub(crate) fn good_fit(normalised_cost: f64, weight_sum: f64) -> bool {
    (2.0 * normalised_cost / weight_sum).sqrt() < 0.01
}

/// Buffers of a fit, reused across fits (see [`crate::batch`]).
#[derive(Debug, Default, Clone)]
pub struct WeakPerspectiveScratch {
    pub(crate) obs: Observations,
    relaxation: RelaxationScratch,
    lm: LmScratch,
    states: [WpState; 3],
    ridge: Vec<f64>,
    rhs: Vec<f64>,
    /// How many of `states` are starts worth a full-perspective refinement (winner first).
    starts: usize,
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
    model: &ShapeModel,
    keypoints: &[Vector2<f64>],
    weights: Option<&[f64]>,
    opts: &FitOptions,
) -> Result<WeakPerspectiveFit> {
    fit_weak_perspective_with(
        &mut WeakPerspectiveScratch::default(),
        model,
        keypoints,
        weights,
        opts,
    )
}

/// [`fit_weak_perspective`] with caller-owned buffers.
pub fn fit_weak_perspective_with(
    scratch: &mut WeakPerspectiveScratch,
    model: &ShapeModel,
    keypoints: &[Vector2<f64>],
    weights: Option<&[f64]>,
    opts: &FitOptions,
) -> Result<WeakPerspectiveFit> {
    opts.validate()?;
    scratch.obs.load(model, keypoints, weights)?;
    let (iterations, converged) = solve_normalised(scratch, model, opts);
    let obs = &scratch.obs;
    let best = &scratch.states[0];
    let spread = obs.spread;
    let fit = WeakPerspectiveFit {
        rotation: best.r,
        translation: obs.centroid + best.t * spread,
        scale: best.s * spread,
        coeffs: best.c.clone(),
        residual: WpProblem::new(model, obs, opts.lam / (spread * spread)).cost_of(best)
            * spread
            * spread,
        iterations,
        converged,
    };
    let finite = fit
        .rotation
        .iter()
        .chain(fit.translation.iter())
        .chain(&fit.coeffs)
        .all(|v| v.is_finite());
    if !finite || !fit.scale.is_finite() || !fit.residual.is_finite() {
        return Err(FitError::IllConditioned("weak perspective"));
    }
    Ok(fit)
}

/// The fit on the unit-spread observations in `scratch.obs`; the winner is left in `states[0]`.
/// Returns the iterations spent and whether the winner converged.
pub(crate) fn solve_normalised(
    scratch: &mut WeakPerspectiveScratch,
    model: &ShapeModel,
    opts: &FitOptions,
) -> (usize, bool) {
    let k = model.num_components();
    let WeakPerspectiveScratch {
        obs,
        relaxation,
        lm,
        states,
        ridge,
        rhs,
        starts,
    } = scratch;
    let problem = WpProblem::new(model, obs, opts.lam / (obs.spread * obs.spread));
    for st in states.iter_mut() {
        st.c.clear();
        st.c.resize(k, 0.0);
    }
    let [best, candidate, trial] = states;
    let init = relax(model, &obs.w, &obs.d, &mut best.c, relaxation);
    best.r = init.rotation;
    best.s = init.scale;
    best.t = init.translation;
    // Depth reversal: reflect the scene in the image plane and the model in its thinnest plane.
    candidate.r = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0))
        * init.rotation
        * thin_axis_reflection(model, &obs.d);
    candidate.c.copy_from_slice(&best.c);

    let mut refine = |st: &mut WpState, ridge: &mut Vec<f64>, rhs: &mut Vec<f64>| {
        let sweeps = problem.alternate(st, SWEEPS.min(opts.max_iter), ridge, rhs);
        let budget = opts.max_iter.saturating_sub(sweeps).max(1);
        let out = minimize(&problem, st, trial, lm, budget, opts.tol);
        problem.normalise_sign(st);
        (out, sweeps + out.iterations)
    };
    let (out_a, iter_a) = refine(best, ridge, rhs);
    // The reversal is refined only where one sweep already brings it near the first solution's
    // cost (flat shapes, noisy views); elsewhere it is a clearly worse local minimum.
    let sweep = problem.alternate(candidate, 1, ridge, rhs);
    let near_tie = !good_fit(out_a.cost, problem.weight_sum)
        && problem.cost_of(candidate) < RIVAL_RATIO * out_a.cost + 1e-14 * problem.weight_sum;
    if !near_tie {
        *starts = 1;
        return (iter_a + sweep, out_a.converged);
    }
    let (out_b, iter_b) = refine(candidate, ridge, rhs);
    let converged = if out_b.cost < out_a.cost {
        std::mem::swap(best, candidate);
        out_b.converged
    } else {
        out_a.converged
    };
    let (low, high) = (out_a.cost.min(out_b.cost), out_a.cost.max(out_b.cost));
    *starts = if high < RIVAL_RATIO * low + 1e-14 * problem.weight_sum {
        2
    } else {
        1
    };
    (iter_a + sweep + iter_b, converged)
}

/// The starts left by the last [`solve_normalised`] or [`set_rotation_start`], the best first.
pub(crate) fn starts(scratch: &WeakPerspectiveScratch) -> &[WpState] {
    &scratch.states[..scratch.starts]
}

/// The single start of rotation `r`, the mean shape and closed-form (s, t̄), on the loaded
/// observations.
pub(crate) fn set_rotation_start(
    scratch: &mut WeakPerspectiveScratch,
    model: &ShapeModel,
    r: Matrix3<f64>,
) {
    let problem = WpProblem::new(model, &scratch.obs, 0.0);
    let st = &mut scratch.states[0];
    st.r = r;
    st.c.clear();
    st.c.resize(model.num_components(), 0.0);
    problem.update_scale_translation(st);
    problem.normalise_sign(st);
    scratch.starts = 1;
}

/// `I − 2 n nᵀ` for the weighted mean shape's axis of least spread `n`.
fn thin_axis_reflection(model: &ShapeModel, d: &[f64]) -> Matrix3<f64> {
    let Some(eig) = Scatter::of(model.mean(), |j| d[j]).eigen() else {
        return Matrix3::repeat(f64::NAN);
    };
    let n = eig.eigenvectors.column(eig.eigenvalues.imin()).into_owned();
    Matrix3::identity() - n * n.transpose() * 2.0
}

/// The objective on unit-spread keypoints, λ rescaled to match.
pub(crate) struct WpProblem<'a> {
    model: &'a ShapeModel,
    w: &'a [Vector2<f64>],
    d: &'a [f64],
    lam: f64,
    weight_sum: f64,
}

impl<'a> WpProblem<'a> {
    fn new(model: &'a ShapeModel, obs: &'a Observations, lam: f64) -> Self {
        Self {
            model,
            w: &obs.w,
            d: &obs.d,
            lam,
            weight_sum: obs.weight_sum,
        }
    }

    fn cost_of(&self, st: &WpState) -> f64 {
        let mut f = 0.0;
        for (j, (w, &d)) in self.w.iter().zip(self.d).enumerate() {
            if d > 0.0 {
                let y = st.r * self.model.point(j, &st.c);
                f += d * (w - Vector2::new(y.x, y.y) * st.s - st.t).norm_squared();
            }
        }
        0.5 * f + 0.5 * self.lam * st.c.iter().map(|c| c * c).sum::<f64>()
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
        st: &mut WpState,
        sweeps: usize,
        ridge: &mut Vec<f64>,
        rhs: &mut Vec<f64>,
    ) -> usize {
        let k = st.c.len();
        let mut cost = f64::INFINITY;
        for sweep in 0..sweeps {
            self.update_scale_translation(st);
            if k > 0 {
                self.update_coeffs(st, ridge, rhs);
            }
            self.update_rotation(st);
            let new_cost = self.cost_of(st);
            if cost.is_finite() && cost - new_cost <= 1e-3 * cost {
                return sweep + 1;
            }
            cost = new_cost;
        }
        sweeps
    }

    /// Weighted least squares of `w ≈ s q + t` for the projected shape `q`; two passes, since
    /// centring after summing would cancel digits for models whose origin is far from their points.
    fn update_scale_translation(&self, st: &mut WpState) {
        let (mut qm, mut wm) = (Vector2::zeros(), Vector2::zeros());
        for (j, (w, &d)) in self.w.iter().zip(self.d).enumerate() {
            let y = st.r * self.model.point(j, &st.c);
            qm += Vector2::new(y.x, y.y) * d;
            wm += w * d;
        }
        qm /= self.weight_sum;
        wm /= self.weight_sum;
        let (mut num, mut den) = (0.0, 0.0);
        for (j, (w, &d)) in self.w.iter().zip(self.d).enumerate() {
            let y = st.r * self.model.point(j, &st.c);
            let q = Vector2::new(y.x, y.y) - qm;
            num += d * q.dot(&(w - wm));
            den += d * q.norm_squared();
        }
        if den > 0.0 {
            st.s = num / den;
        }
        st.t = wm - qm * st.s;
    }

    fn update_coeffs(&self, st: &mut WpState, ridge: &mut Vec<f64>, rhs: &mut Vec<f64>) {
        let k = st.c.len();
        ridge.clear();
        ridge.resize(k * k, 0.0);
        rhs.clear();
        rhs.resize(k, 0.0);
        for (j, (w, &d)) in self.w.iter().zip(self.d).enumerate() {
            if d == 0.0 {
                continue;
            }
            let y0 = st.r * self.model.mean()[j];
            let target = w - st.t - Vector2::new(y0.x, y0.y) * st.s;
            for a in 0..k {
                let ya = st.r * self.model.mode(a)[j] * st.s;
                let qa = Vector2::new(ya.x, ya.y);
                rhs[a] += d * qa.dot(&target);
                for b in a..k {
                    let yb = st.r * self.model.mode(b)[j] * st.s;
                    ridge[a * k + b] += d * qa.dot(&Vector2::new(yb.x, yb.y));
                }
            }
        }
        symmetrize(ridge, k);
        let trace: f64 = (0..k).map(|a| ridge[a * k + a]).sum();
        for a in 0..k {
            ridge[a * k + a] += self.lam + 1e-12 * trace;
        }
        if crate::spd::solve_spd_in_place(ridge, rhs, k) {
            st.c.copy_from_slice(rhs);
        }
    }

    /// One Gauss–Newton step on SO(3), halved until the rotation part of the cost decreases.
    fn update_rotation(&self, st: &mut WpState) {
        let mut h = Matrix3::zeros();
        let mut g = Vector3::zeros();
        let mut cost = 0.0;
        for (j, (w, &d)) in self.w.iter().zip(self.d).enumerate() {
            if d == 0.0 {
                continue;
            }
            let y = st.r * self.model.point(j, &st.c);
            let e = w - Vector2::new(y.x, y.y) * st.s - st.t;
            let sk = skew(&y) * st.s;
            let jac = sk.fixed_rows::<2>(0);
            h += jac.transpose() * jac * d;
            g += jac.transpose() * e * d;
            cost += d * e.norm_squared();
        }
        let Some(step) = h.try_inverse().map(|hi| -(hi * g)) else {
            return;
        };
        let mut scale = 1.0;
        for _ in 0..8 {
            let r = exp_so3(&(step * scale)) * st.r;
            let mut c = 0.0;
            for (j, (w, &d)) in self.w.iter().zip(self.d).enumerate() {
                let y = r * self.model.point(j, &st.c);
                c += d * (w - Vector2::new(y.x, y.y) * st.s - st.t).norm_squared();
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

    fn num_params(&self) -> usize {
        6 + self.model.num_components()
    }

    fn gradient_unit(&self) -> f64 {
        self.weight_sum.sqrt()
    }

    fn cost(&self, st: &WpState) -> Option<f64> {
        Some(self.cost_of(st))
    }

    fn normal_equations(&self, st: &WpState, h: &mut [f64], g: &mut [f64], jac: &mut [f64]) -> f64 {
        let n = self.num_params();
        h.fill(0.0);
        g.fill(0.0);
        let mut f = 0.0;
        for (j, (w, &d)) in self.w.iter().zip(self.d).enumerate() {
            if d == 0.0 {
                continue;
            }
            let y = st.r * self.model.point(j, &st.c);
            let e = w - Vector2::new(y.x, y.y) * st.s - st.t;
            f += d * e.norm_squared();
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
            accumulate_point(h, g, jac, [e.x, e.y], d, n);
        }
        for (i, c) in st.c.iter().enumerate() {
            let a = 6 + i;
            h[a * n + a] += self.lam;
            g[a] += self.lam * c;
        }
        symmetrize(h, n);
        0.5 * f + 0.5 * self.lam * st.c.iter().map(|c| c * c).sum::<f64>()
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
