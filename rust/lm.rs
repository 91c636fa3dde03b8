//! Levenberg–Marquardt on SO(3) × Rⁿ: the common finish of both fits.
//!
//! Each fit describes its weighted least-squares objective through [`LeastSquares`]; this driver
//! owns the damping, step acceptance and the stopping test. It stops on the gradient, scaled to be
//! unit-free: `max_i |g_i| / sqrt(H_ii) ≤ tol · sqrt(Σ d)`, i.e. no parameter direction can explain
//! more than `tol` (relative to the keypoint spread) of the residual.

use crate::shape::ShapeModel;
use crate::spd::solve_spd_in_place;
use crate::status::FitStatus;

/// A weighted least-squares objective in normalised units; the keypoint weights `d` are passed to
/// every call, so a robust loss can re-weight the same problem.
pub(crate) trait LeastSquares {
    type State: Clone;
    fn num_params(&self) -> usize;
    /// The objective, or `None` where it is undefined (a point behind the camera).
    fn cost(&self, d: &[f64], state: &Self::State) -> Option<f64>;
    /// Gauss–Newton normal equations at `state`: `h = JᵀDJ (+ prior)`, `g = ∇f`, into `h` and `g`
    /// zeroed by the caller; returns the cost.
    /// `jac` (2 × num_params) is room for one keypoint's Jacobian.
    fn normal_equations(
        &self,
        d: &[f64],
        state: &Self::State,
        h: &mut [f64],
        g: &mut [f64],
        jac: &mut [f64],
    ) -> f64;
    /// `‖r_j‖²` of keypoint `j` at `state`, unweighted; +∞ where undefined.
    fn residual_sq(&self, state: &Self::State, j: usize) -> f64;
    /// The weight of the shape prior (normalised units), and a way to change it.
    fn lam(&self) -> f64;
    /// The prior term `λ/2 Σ (c_i/σ_i)²` at `state`.
    fn prior_cost(&self, state: &Self::State) -> f64;
    fn set_lam(&mut self, lam: f64);
    /// `out = state ⊞ step` (rotation by the exponential map, the rest additively).
    fn retract(&self, state: &Self::State, step: &[f64], out: &mut Self::State);
}

/// Buffers of the driver, reused across iterations and fits.
#[derive(Debug, Default, Clone)]
pub(crate) struct LmScratch {
    h: Vec<f64>,
    g: Vec<f64>,
    a: Vec<f64>,
    step: Vec<f64>,
    jac: Vec<f64>,
}

#[derive(Debug, Clone, Copy)]
pub(crate) struct LmOutcome {
    pub cost: f64,
    pub iterations: usize,
    pub status: FitStatus,
}

/// Minimise from `state` (updated in place) for at most `max_iter` iterations, with weights `d`.
pub(crate) fn minimize<P: LeastSquares>(
    problem: &P,
    d: &[f64],
    state: &mut P::State,
    trial: &mut P::State,
    scratch: &mut LmScratch,
    max_iter: usize,
    tol: f64,
) -> LmOutcome {
    let n = problem.num_params();
    scratch.h.resize(n * n, 0.0);
    scratch.g.resize(n, 0.0);
    scratch.a.resize(n * n, 0.0);
    scratch.step.resize(n, 0.0);
    scratch.jac.resize(2 * n, 0.0);
    // The gradient test's unit: `sqrt(Σ d)`.
    let unit = d.iter().sum::<f64>().sqrt();
    let mut damping = 1e-6;
    let mut cost = normal_equations(problem, d, state, scratch);
    let mut iterations = 0;
    let mut stalled = 0;
    let mut stop = FitStatus::MaxIterations;
    while iterations < max_iter {
        if gradient_converged(&scratch.h, &scratch.g, n, tol * unit) {
            return LmOutcome {
                cost,
                iterations,
                status: FitStatus::Converged,
            };
        }
        iterations += 1;
        let max_diag = (0..n).map(|i| scratch.h[i * n + i]).fold(0.0_f64, f64::max);
        let floor = 1e-12 * max_diag.max(f64::MIN_POSITIVE);
        let mut accepted = false;
        // Raise the damping until a step lowers the cost; give up past any useful damping.
        while damping < 1e16 {
            scratch.a.copy_from_slice(&scratch.h);
            for i in 0..n {
                scratch.a[i * n + i] += damping * scratch.h[i * n + i].max(floor);
                scratch.step[i] = -scratch.g[i];
            }
            if solve_spd_in_place(&mut scratch.a, &mut scratch.step, n) {
                problem.retract(state, &scratch.step, trial);
                if let Some(c) = problem.cost(d, trial) {
                    if c <= cost {
                        accepted = true;
                        break;
                    }
                }
            }
            damping *= 8.0;
        }
        if !accepted {
            stop = FitStatus::NoDescent;
            break;
        }
        std::mem::swap(state, trial);
        damping = (damping / 8.0).max(1e-12);
        let previous = cost;
        cost = normal_equations(problem, d, state, scratch);
        // Steps that no longer change the cost can still shrink the gradient, but three in a row
        // mean rounding (or a large-residual minimum, where Gauss–Newton crawls): stop there and
        // let the gradient test judge.
        stalled = if previous - cost <= 1e-14 * previous {
            stalled + 1
        } else {
            0
        };
        if stalled >= 3 {
            stop = FitStatus::Stalled;
            break;
        }
    }
    let status = if gradient_converged(&scratch.h, &scratch.g, n, tol * unit) {
        FitStatus::Converged
    } else {
        stop
    };
    LmOutcome {
        cost,
        iterations,
        status,
    }
}

/// The normal equations of `problem` at `state`, into the zeroed `scratch.h` and `scratch.g`.
fn normal_equations<P: LeastSquares>(
    problem: &P,
    d: &[f64],
    state: &P::State,
    scratch: &mut LmScratch,
) -> f64 {
    scratch.h.fill(0.0);
    scratch.g.fill(0.0);
    problem.normal_equations(d, state, &mut scratch.h, &mut scratch.g, &mut scratch.jac)
}

fn gradient_converged(h: &[f64], g: &[f64], n: usize, threshold: f64) -> bool {
    (0..n).all(|i| {
        let hii = h[i * n + i];
        if hii > 0.0 {
            g[i].abs() <= threshold * hii.sqrt()
        } else {
            g[i] == 0.0
        }
    })
}

/// Add one keypoint's terms `d JᵀJ` (upper triangle) and `d Jᵀe` for its 2 × n Jacobian `jac`.
#[inline]
pub(crate) fn accumulate_point(
    h: &mut [f64],
    g: &mut [f64],
    jac: &[f64],
    e: [f64; 2],
    d: f64,
    n: usize,
) {
    let (j0, j1) = jac[..2 * n].split_at(n);
    for a in 0..n {
        let (u, v) = (d * j0[a], d * j1[a]);
        g[a] += u * e[0] + v * e[1];
        // Zipped slices: no bounds checks in the inner loop, which then vectorises.
        let row = &mut h[a * n + a..(a + 1) * n];
        for ((r, x), y) in row.iter_mut().zip(&j0[a..]).zip(&j1[a..]) {
            *r += u * x + v * y;
        }
    }
}

/// Copy the upper triangle of `h` into the lower one.
pub(crate) fn symmetrize(h: &mut [f64], n: usize) {
    for a in 0..n {
        for b in 0..a {
            h[a * n + b] = h[b * n + a];
        }
    }
}

/// The [`LeastSquares`] methods of the shape prior, alike in every objective over a pose (6
/// parameters) and a shape model's coefficients: written once, for a problem with fields `model`
/// and `lam` whose state `$state` keeps its coefficients in `c`.
macro_rules! shape_prior_methods {
    ($state:ty) => {
        fn num_params(&self) -> usize {
            6 + self.model.num_components()
        }

        fn lam(&self) -> f64 {
            self.lam
        }

        fn set_lam(&mut self, lam: f64) {
            self.lam = lam;
        }

        fn prior_cost(&self, st: &$state) -> f64 {
            0.5 * self.lam * self.model.prior_energy(&st.c)
        }
    };
}
pub(crate) use shape_prior_methods;

/// The end of such an objective's normal equations: the shape prior's curvature `λ/σ_i²` and
/// gradient added for the coefficients `c` (after the 6 pose parameters), `h` mirrored; returns
/// the cost, `½ data + λ/2 Σ (c_i/σ_i)²`.
pub(crate) fn add_shape_prior(
    model: &ShapeModel,
    lam: f64,
    c: &[f64],
    data: f64,
    h: &mut [f64],
    g: &mut [f64],
    n: usize,
) -> f64 {
    for (i, ci) in c.iter().enumerate() {
        let a = 6 + i;
        let l = lam * model.precision(i);
        h[a * n + a] += l;
        g[a] += l * ci;
    }
    symmetrize(h, n);
    0.5 * data + 0.5 * lam * model.prior_energy(c)
}
