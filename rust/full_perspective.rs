//! Full-perspective fit (intrinsics known): metric rotation, translation and shape.
//!
//! Initialised from the weak-perspective solutions (or a caller's R0); then the alternation of the
//! paper on the object-space residual `ξ = W̃ Z − R S(c) − T 1ᵀ` — closed-form depths, weighted
//! Procrustes for (R, T), weighted ridge for c — and a Levenberg–Marquardt finish on the weighted
//! reprojection error `½ Σ d_j ‖u_j − π(K (R S_j(c) + T))‖² + λ/2 ‖c‖²`, the maximum-likelihood
//! objective under pixel noise, which stops on its gradient. Steps that put a weighted keypoint
//! behind the camera are rejected.

use nalgebra::{Matrix3, Vector2, Vector3};

use crate::camera::Intrinsics;
use crate::error::{FitError, Result};
use crate::lm::{accumulate_point, minimize, symmetrize, LeastSquares, LmScratch};
use crate::observations::FitOptions;
use crate::rotation::{exp_so3, is_rotation, project_to_so3, skew};
use crate::shape::ShapeModel;
use crate::spd::solve_spd_in_place;
use crate::weak_perspective::{good_fit, solve_normalised, WeakPerspectiveScratch};

/// Result of a full-perspective fit, in the model's units (translation) and pixels (residual).
#[derive(Debug, Clone, PartialEq)]
pub struct FullPerspectiveFit {
    pub rotation: Matrix3<f64>,
    /// `X_cam = R X + t`, in the shape model's units.
    pub translation: Vector3<f64>,
    pub coeffs: Vec<f64>,
    /// Camera-frame depth of every model keypoint.
    pub depths: Vec<f64>,
    /// Final objective `½ Σ d_j ‖reprojection error_j‖² + λ/2 ‖c‖²`, in px².
    pub residual: f64,
    pub iterations: usize,
    /// Converged on the gradient test with every weighted keypoint in front of the camera.
    pub converged: bool,
    /// Weighted keypoints at depth ≤ 0 (a rejected solution when non-zero).
    pub points_behind_camera: usize,
}

/// A weak-perspective start in normalised units: rotation, scale, image translation.
type WeakStart = (Matrix3<f64>, f64, Vector2<f64>);

/// Budget of the weak-perspective starts.
const START_MAX_ITER: usize = 6;
const START_TOL: f64 = 1e-6;

/// Cap on the object-space alternation, which only has to bring the finish into its basin.
const ALTERNATION_MAX: usize = 3;

/// Buffers of a fit, reused across fits.
#[derive(Debug, Default, Clone)]
pub struct FullPerspectiveScratch {
    wp: WeakPerspectiveScratch,
    rays: Vec<Vector3<f64>>,
    shape: Vec<Vector3<f64>>,
    gram: Vec<f64>,
    rhs: Vec<f64>,
    lm: LmScratch,
    states: [FpState; 3],
}

#[derive(Debug, Default, Clone)]
pub(crate) struct FpState {
    r: Matrix3<f64>,
    t: Vector3<f64>,
    c: Vec<f64>,
}

/// Fit `model` to `keypoints` (p, pixels) seen by a camera with intrinsics `k`.
pub fn fit_full_perspective(
    model: &ShapeModel,
    keypoints: &[Vector2<f64>],
    k: &Matrix3<f64>,
    weights: Option<&[f64]>,
    r0: Option<&Matrix3<f64>>,
    opts: &FitOptions,
) -> Result<FullPerspectiveFit> {
    fit_full_perspective_with(
        &mut FullPerspectiveScratch::default(),
        model,
        keypoints,
        k,
        weights,
        r0,
        opts,
    )
}

/// [`fit_full_perspective`] with caller-owned buffers.
pub fn fit_full_perspective_with(
    scratch: &mut FullPerspectiveScratch,
    model: &ShapeModel,
    keypoints: &[Vector2<f64>],
    k: &Matrix3<f64>,
    weights: Option<&[f64]>,
    r0: Option<&Matrix3<f64>>,
    opts: &FitOptions,
) -> Result<FullPerspectiveFit> {
    opts.validate()?;
    let camera = Intrinsics::from_matrix(k)?;
    let r0 = match r0 {
        Some(r) => {
            if let Some(index) = r.transpose().iter().position(|v| !v.is_finite()) {
                return Err(FitError::NonFinite { name: "R0", index });
            }
            if !is_rotation(r, 1e-6) {
                return Err(FitError::InvalidParameter {
                    name: "R0",
                    reason: "must be a proper rotation matrix (orthonormal, det +1)".into(),
                });
            }
            Some(project_to_so3(r))
        }
        None => None,
    };
    scratch.wp.obs.load(model, keypoints, weights)?;
    let kk = model.num_components();
    let p = model.num_keypoints();

    // Starting points in the normalised weak-perspective frame: (R, s, t̄, c).
    let mut starts: [Option<WeakStart>; 2] = [None, None];
    let mut wp_iterations = 0;
    let mut start_coeffs = [vec![0.0; kk], vec![0.0; kk]];
    match r0 {
        Some(r) => {
            let st = crate::weak_perspective::scale_translation_for(&scratch.wp, model, r);
            starts[0] = Some((st.r, st.s, st.t));
        }
        None => {
            // The start only has to be near: weak perspective cannot fit perspective data exactly,
            // and Gauss–Newton crawls on such large residuals.
            let start_opts = FitOptions {
                max_iter: opts.max_iter.min(START_MAX_ITER),
                tol: START_TOL,
                ..*opts
            };
            let (iterations, _) = solve_normalised(&mut scratch.wp, model, &start_opts);
            wp_iterations = iterations;
            for (i, st) in crate::weak_perspective::candidates(&scratch.wp).enumerate() {
                starts[i] = Some((st.r, st.s, st.t));
                start_coeffs[i].copy_from_slice(&st.c);
            }
        }
    }

    let FullPerspectiveScratch {
        wp,
        rays,
        shape,
        gram,
        rhs,
        lm,
        states,
    } = scratch;
    let obs = &wp.obs;
    rays.clear();
    rays.extend(keypoints.iter().map(|u| camera.ray(u)));
    shape.resize(p, Vector3::zeros());
    let problem = FpProblem {
        model,
        u: keypoints,
        d: &obs.d,
        camera,
        inv_spread: 1.0 / obs.spread,
        lam: opts.lam / (obs.spread * obs.spread),
        weight_sum: obs.weight_sum,
    };
    let mut best: Option<(f64, bool)> = None;
    let mut iterations = wp_iterations;
    for (i, start) in starts.iter().enumerate() {
        let Some((r, s, t)) = start else { continue };
        if best.is_some_and(|(c, _)| good_fit(c, obs.weight_sum)) {
            break;
        }
        let [winner, current, trial] = &mut *states;
        for st in [&mut *winner, &mut *current, &mut *trial] {
            st.c.clear();
            st.c.resize(kk, 0.0);
        }
        // Weak perspective's t̄ is the image of the model origin and s = f / depth.
        let s_px = s * obs.spread;
        let t_px = obs.centroid + t * obs.spread;
        let depth = camera.focal() / s_px.max(1e-300);
        current.r = *r;
        current.t = camera.ray(&t_px) * depth;
        current.c.copy_from_slice(&start_coeffs[i]);
        let sweeps =
            alternate_object_space(&problem, current, rays, shape, gram, rhs, opts.max_iter);
        ensure_in_front(&problem, current);
        let budget = opts.max_iter.saturating_sub(sweeps).max(1);
        let out = minimize(&problem, current, trial, lm, budget, opts.tol);
        iterations += sweeps + out.iterations;
        if best.is_none_or(|(c, _)| out.cost < c) {
            best = Some((out.cost, out.converged));
            std::mem::swap(winner, current);
        }
    }
    let (cost, converged) = best.unwrap_or((f64::INFINITY, false));
    let winner = &states[0];
    let depths: Vec<f64> = (0..p)
        .map(|j| (winner.r * model.point(j, &winner.c) + winner.t).z)
        .collect();
    let behind = depths
        .iter()
        .zip(&obs.d)
        .filter(|(z, &d)| d > 0.0 && **z <= 0.0)
        .count();
    let fit = FullPerspectiveFit {
        rotation: project_to_so3(&winner.r),
        translation: winner.t,
        coeffs: winner.c.clone(),
        depths,
        residual: cost * obs.spread * obs.spread,
        iterations,
        converged: converged && behind == 0,
        points_behind_camera: behind,
    };
    let finite = fit
        .rotation
        .iter()
        .chain(fit.translation.iter())
        .chain(&fit.coeffs)
        .chain(&fit.depths)
        .all(|v| v.is_finite());
    if !finite || !fit.residual.is_finite() {
        return Err(FitError::IllConditioned("full perspective"));
    }
    Ok(fit)
}

/// Push the object along the optical axis until every weighted keypoint is in front of the camera.
fn ensure_in_front(problem: &FpProblem, st: &mut FpState) {
    let mut min_z = f64::INFINITY;
    let mut max_extent: f64 = 0.0;
    for (j, &d) in problem.d.iter().enumerate() {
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

/// The paper's alternation on `½ Σ d ‖z_j w̃_j − R S_j − T‖² + λ_obj/2 ‖c‖²`, with the weights in
/// every update; λ is carried to object units by (depth / focal)². Returns the sweeps done.
fn alternate_object_space(
    problem: &FpProblem,
    st: &mut FpState,
    rays: &[Vector3<f64>],
    shape: &mut [Vector3<f64>],
    gram: &mut Vec<f64>,
    rhs: &mut Vec<f64>,
    max_iter: usize,
) -> usize {
    let model = problem.model;
    let d = problem.d;
    let k = st.c.len();
    let lam_obj = |t: &Vector3<f64>| {
        let depth_per_px = t.z.abs() / problem.camera.focal();
        problem.lam * (problem.inv_spread.recip() * depth_per_px).powi(2)
    };
    let mut previous = f64::INFINITY;
    let sweeps = ALTERNATION_MAX.min(max_iter);
    for sweep in 0..sweeps {
        model.shape_into(&st.c, shape);
        // Depths, then the camera-frame points they put on the rays.
        let mut cost = 0.0;
        let (mut yc, mut xc) = (Vector3::zeros(), Vector3::zeros());
        for j in 0..rays.len() {
            let x = st.r * shape[j] + st.t;
            let z = rays[j].dot(&x) / rays[j].norm_squared();
            let y = rays[j] * z;
            cost += d[j] * (y - x).norm_squared();
            yc += y * d[j];
            xc += shape[j] * d[j];
        }
        cost = 0.5 * cost + 0.5 * lam_obj(&st.t) * st.c.iter().map(|c| c * c).sum::<f64>();
        if previous.is_finite() && previous - cost <= 1e-4 * previous {
            return sweep;
        }
        previous = cost;
        yc /= problem.weight_sum;
        xc /= problem.weight_sum;
        // Weighted Procrustes: R = argmax Σ d ⟨Y − ȳ, R (X − x̄)⟩, det-corrected.
        let mut cov = Matrix3::zeros();
        for j in 0..rays.len() {
            let x = st.r * shape[j] + st.t;
            let y = rays[j] * (rays[j].dot(&x) / rays[j].norm_squared());
            cov += (y - yc) * (shape[j] - xc).transpose() * d[j];
        }
        let r_new = project_to_so3(&cov);
        // Keep each point's depth from this sweep: recompute Y with the old pose before moving.
        let old_r = st.r;
        let old_t = st.t;
        st.r = r_new;
        st.t = yc - r_new * xc;
        if k > 0 {
            gram.clear();
            gram.resize(k * k, 0.0);
            rhs.clear();
            rhs.resize(k, 0.0);
            for j in 0..rays.len() {
                if d[j] == 0.0 {
                    continue;
                }
                let x_old = old_r * shape[j] + old_t;
                let y = rays[j] * (rays[j].dot(&x_old) / rays[j].norm_squared());
                // Residual target in the model frame: Rᵀ(Y − T) − B0.
                let target = st.r.transpose() * (y - st.t) - model.mean()[j];
                for a in 0..k {
                    let ba = model.mode(a)[j];
                    rhs[a] += d[j] * ba.dot(&target);
                    for b in a..k {
                        gram[a * k + b] += d[j] * ba.dot(&model.mode(b)[j]);
                    }
                }
            }
            symmetrize(gram, k);
            let trace: f64 = (0..k).map(|a| gram[a * k + a]).sum();
            let lam = lam_obj(&st.t);
            for a in 0..k {
                gram[a * k + a] += lam + 1e-12 * trace;
            }
            if solve_spd_in_place(gram, rhs, k) {
                st.c.copy_from_slice(rhs);
            }
        }
    }
    sweeps
}

/// The reprojection objective, residuals divided by the keypoint spread.
struct FpProblem<'a> {
    model: &'a ShapeModel,
    u: &'a [Vector2<f64>],
    d: &'a [f64],
    camera: Intrinsics,
    inv_spread: f64,
    lam: f64,
    weight_sum: f64,
}

impl LeastSquares for FpProblem<'_> {
    type State = FpState;

    fn num_params(&self) -> usize {
        6 + self.model.num_components()
    }

    fn gradient_unit(&self) -> f64 {
        self.weight_sum.sqrt()
    }

    fn cost(&self, st: &FpState) -> Option<f64> {
        let mut f = 0.0;
        for (j, (u, &d)) in self.u.iter().zip(self.d).enumerate() {
            if d > 0.0 {
                let x = st.r * self.model.point(j, &st.c) + st.t;
                if !(x.z > 0.0) {
                    return None;
                }
                f += d * ((u - self.camera.project(&x)) * self.inv_spread).norm_squared();
            }
        }
        Some(0.5 * f + 0.5 * self.lam * st.c.iter().map(|c| c * c).sum::<f64>())
    }

    fn normal_equations(&self, st: &FpState, h: &mut [f64], g: &mut [f64], jac: &mut [f64]) -> f64 {
        let n = self.num_params();
        h.fill(0.0);
        g.fill(0.0);
        let cam = &self.camera;
        let mut f = 0.0;
        for (j, (u, &d)) in self.u.iter().zip(self.d).enumerate() {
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
        for (i, c) in st.c.iter().enumerate() {
            let a = 6 + i;
            h[a * n + a] += self.lam;
            g[a] += self.lam * c;
        }
        symmetrize(h, n);
        0.5 * f + 0.5 * self.lam * st.c.iter().map(|c| c * c).sum::<f64>()
    }

    fn retract(&self, st: &FpState, step: &[f64], out: &mut FpState) {
        out.r = exp_so3(&Vector3::new(step[0], step[1], step[2])) * st.r;
        out.t = st.t + Vector3::new(step[3], step[4], step[5]);
        for ((o, c), dc) in out.c.iter_mut().zip(&st.c).zip(&step[6..]) {
            *o = c + dc;
        }
    }
}
