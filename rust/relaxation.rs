//! The weak-perspective fit's initialisation: the convex relaxation over the mean shape.
//!
//! Writing `M = s R̄` for the scaled 2×3 camera turns the rigid fit into the linear least-squares
//! problem `W ≈ M B̄ + t 1ᵀ` over the mean shape `B̄`; its solution, projected onto the scaled
//! Stiefel matrices (rows orthonormal), is the start. This is the reference code's own convex step,
//! which relaxes the mean shape alone; the deformation modes are then fitted by the alternation and
//! the joint finish. (Relaxing every mode block by ADMM, as Zhou et al. 2015 do, gave the same
//! accuracy on every suite of `benches/` at three times the cost of the whole fit, so it was
//! dropped — docs/benchmarks.md.) Planar shapes get both poses of their ambiguity in closed form.

use nalgebra::{Matrix2, Matrix2x3, Matrix3, Matrix4, Vector2, Vector3, Vector4};

use crate::rotation::project_to_so3;
use crate::shape::{Axes, Scatter, ShapeModel};

/// A start: rotation (3×3, proper), scale and image translation.
#[derive(Debug, Clone)]
pub(crate) struct RelaxedPose {
    pub rotation: Matrix3<f64>,
    pub scale: f64,
    pub translation: Vector2<f64>,
}

/// The start for unit-spread keypoints `w` with weights `d`.
pub(crate) fn relax(model: &ShapeModel, w: &[Vector2<f64>], d: &[f64]) -> RelaxedPose {
    let unit = 1.0 / Scatter::of(model.mean(), |j| d[j]).spread();
    let (motion, translation) = affine_least_squares(model, w, d, unit);
    let mut rbar = project_to_stiefel(&motion);
    let mut amplitude = 0.5 * motion.dot(&rbar);
    // The sign that makes the scale positive.
    if amplitude < 0.0 {
        rbar = -rbar;
        amplitude = -amplitude;
    }
    let r1 = Vector3::new(rbar[(0, 0)], rbar[(0, 1)], rbar[(0, 2)]);
    let r2 = Vector3::new(rbar[(1, 0)], rbar[(1, 1)], rbar[(1, 2)]);
    RelaxedPose {
        // Re-orthonormalised here, once: the closed-form Stiefel projection is only accurate to
        // ~1e-9 for nearly rank-deficient motions, and every later rotation is exp(δ)·R of this one.
        rotation: project_to_so3(&Matrix3::from_rows(&[
            r1.transpose(),
            r2.transpose(),
            r1.cross(&r2).transpose(),
        ])),
        scale: amplitude.max(1e-12) * unit,
        translation,
    }
}

/// The affine camera `W ≈ A X̄ + t` of the mean shape (scaled by `unit`), in closed form.
fn affine_least_squares(
    model: &ShapeModel,
    w: &[Vector2<f64>],
    d: &[f64],
    unit: f64,
) -> (Matrix2x3<f64>, Vector2<f64>) {
    let mut g = Matrix4::zeros();
    let mut rhs = nalgebra::Matrix2x4::zeros();
    for ((x, wj), &dj) in model.mean().iter().zip(w).zip(d) {
        let xh = Vector4::new(x.x * unit, x.y * unit, x.z * unit, 1.0);
        g += xh * xh.transpose() * dj;
        rhs += wj * xh.transpose() * dj;
    }
    // A planar model leaves the affine camera's normal column free: a tiny ridge picks the
    // minimum-norm one, which the refinement then corrects.
    let ridge = 1e-10 * g.trace();
    for i in 0..3 {
        g[(i, i)] += ridge;
    }
    let sol = g
        .try_inverse()
        .map(|gi| rhs * gi)
        .unwrap_or_else(nalgebra::Matrix2x4::zeros);
    (
        sol.fixed_view::<2, 3>(0, 0).into_owned(),
        sol.column(3).into_owned(),
    )
}

/// Eigen-decomposition of the 2×2 Gram matrix `A Aᵀ`: singular values `σ1 ≥ σ2` of `A` and the
/// left singular vectors as the columns of `U`. Closed form: nalgebra's iterative SVD costs ~10×.
fn left_singular(a: &Matrix2x3<f64>) -> (f64, f64, Matrix2<f64>) {
    let g = a * a.transpose();
    let (p, q, r) = (g[(0, 0)], g[(0, 1)], g[(1, 1)]);
    let half_gap = (0.25 * (p - r) * (p - r) + q * q).sqrt();
    let mid = 0.5 * (p + r);
    let (l1, l2) = (mid + half_gap, (mid - half_gap).max(0.0));
    let angle = 0.5 * (2.0 * q).atan2(p - r);
    let (sn, cs) = angle.sin_cos();
    (l1.sqrt(), l2.sqrt(), Matrix2::new(cs, -sn, sn, cs))
}

/// Nearest 2×3 matrix with orthonormal rows: the polar factor `(A Aᵀ)^{-1/2} A`.
pub(crate) fn project_to_stiefel(a: &Matrix2x3<f64>) -> Matrix2x3<f64> {
    let (s1, s2, u) = left_singular(a);
    if s2 > 1e-12 * s1 {
        u * Matrix2::new(1.0 / s1, 0.0, 0.0, 1.0 / s2) * u.transpose() * a
    } else if !a.iter().all(|v| v.is_finite()) {
        Matrix2x3::repeat(f64::NAN)
    } else {
        let svd = a.svd(true, true);
        match (svd.u, svd.v_t) {
            (Some(uu), Some(vt)) => uu * vt,
            _ => Matrix2x3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0),
        }
    }
}

/// The two weak-perspective poses of a planar shape in closed form (a tie without noise).
///
/// With the mean's plane axes `E = [e1 e2]` (its two largest principal directions) and the
/// weighted affine map `w − w̄ ≈ M p` of the in-plane coordinates `p = Eᵀ(x − x̄)`, `M = s R̄ E`
/// is the top-left block (times s) of the rotation `R Q`, `Q = [e1 e2 n]`. Row-orthonormality of
/// that rotation fixes `s = σ1(M)` and its third column up to sign, `±sqrt(1 − σ2²/σ1²) u2`: the
/// two signs are the planar ambiguity.
pub(crate) fn planar_pair(
    model: &ShapeModel,
    w: &[Vector2<f64>],
    d: &[f64],
    axes: &Axes,
) -> Option<[RelaxedPose; 2]> {
    let (e1, e2) = (
        axes.vectors.column(0).into_owned(),
        axes.vectors.column(1).into_owned(),
    );
    let n = e1.cross(&e2);
    let total: f64 = d.iter().sum();
    let (mut xc, mut wc) = (Vector3::zeros(), Vector2::zeros());
    for (j, &dj) in d.iter().enumerate() {
        xc += model.mean()[j] * dj;
        wc += w[j] * dj;
    }
    xc /= total;
    wc /= total;
    let (mut pp, mut wp) = (Matrix2::zeros(), Matrix2::zeros());
    for (j, &dj) in d.iter().enumerate() {
        let x = model.mean()[j] - xc;
        let p = Vector2::new(e1.dot(&x), e2.dot(&x));
        pp += p * p.transpose() * dj;
        wp += (w[j] - wc) * p.transpose() * dj;
    }
    let m = wp * pp.try_inverse()?;
    // Singular values and left singular vectors of the 2×2 M from the eigen-decomposition of MMᵀ.
    let g = m * m.transpose();
    let (a, b, c) = (g[(0, 0)], g[(0, 1)], g[(1, 1)]);
    let half_gap = (0.25 * (a - c) * (a - c) + b * b).sqrt();
    let (l1, l2) = (
        0.5 * (a + c) + half_gap,
        (0.5 * (a + c) - half_gap).max(0.0),
    );
    if !(l1 > 0.0) || !l1.is_finite() {
        return None;
    }
    let angle = 0.5 * (2.0 * b).atan2(a - c);
    let u2 = Vector2::new(-angle.sin(), angle.cos());
    let s = l1.sqrt();
    let block = m / s;
    let height = (1.0 - l2 / l1).max(0.0).sqrt();
    let q = Matrix3::from_columns(&[e1, e2, n]);
    let pose = |sign: f64| {
        let col = u2 * (sign * height);
        let r1 = Vector3::new(block[(0, 0)], block[(0, 1)], col.x);
        let r2 = Vector3::new(block[(1, 0)], block[(1, 1)], col.y);
        let rq = Matrix3::from_rows(&[r1.transpose(), r2.transpose(), r1.cross(&r2).transpose()]);
        let rotation = project_to_so3(&(rq * q.transpose()));
        let y = rotation * xc;
        RelaxedPose {
            rotation,
            scale: s,
            translation: wc - Vector2::new(y.x, y.y) * s,
        }
    };
    Some([pose(1.0), pose(-1.0)])
}
