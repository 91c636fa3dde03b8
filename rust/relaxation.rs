//! Convex relaxation of the weak-perspective fit (Zhou et al. 2015): the initialisation.
//!
//! Writing `M_i = s c_i R̄` (with `c_0 = 1` for the mean shape) turns the fit into the bilinear
//! problem `W ≈ Σ_i M_i B_i + t 1ᵀ`; replacing the constraint "each `M_i` is a multiple of one
//! 2×3 matrix with orthonormal rows" by a spectral-norm penalty on the deformation blocks gives
//! a convex problem, solved by ADMM with an adaptive penalty. One rotation is then recovered from
//! the blocks ("rotation synchronisation") with its sign fixed so that the scale is positive.

use nalgebra::{
    DMatrix, Matrix2, Matrix2x3, Matrix3, Matrix4, Matrix6, SymmetricEigen, Vector2, Vector3,
    Vector4, Vector6,
};

use crate::rotation::project_to_so3;
use crate::shape::{Scatter, ShapeModel};

/// Spectral-norm penalty on the deformation blocks, relative to the total weight (the data term of
/// the unit-spread problem is of order `Σ d`).
const PENALTY: f64 = 1e-2;
const ADMM_MAX_ITER: usize = 300;
/// Loose: the relaxation only has to land in the refinement's basin.
const ADMM_TOL: f64 = 1e-4;

/// The initial pose: rotation (3×3, proper), scale and image translation.
#[derive(Debug, Clone)]
pub(crate) struct RelaxedPose {
    pub rotation: Matrix3<f64>,
    pub scale: f64,
    pub translation: Vector2<f64>,
}

/// Buffers of the ADMM iteration, reused across fits.
#[derive(Debug, Default, Clone)]
pub(crate) struct RelaxationScratch {
    eigvec: Vec<f64>,
    eigval: Vec<f64>,
    wdb: Vec<f64>,
    db: Vec<f64>,
    z: Vec<f64>,
    z_prev: Vec<f64>,
    m: Vec<f64>,
    y: Vec<f64>,
    tmp: Vec<f64>,
}

/// Initialise `(R, s, t)` and write the coefficients into `coeffs`, for unit-spread keypoints `w`.
pub(crate) fn relax(
    model: &ShapeModel,
    w: &[Vector2<f64>],
    d: &[f64],
    coeffs: &mut [f64],
    scratch: &mut RelaxationScratch,
) -> RelaxedPose {
    let unit = 1.0 / Scatter::of(model.mean(), |j| d[j]).spread();
    let k = model.num_components();
    let blocks = if k == 0 {
        affine_least_squares(model, w, d, unit)
    } else {
        admm(model, w, d, unit, scratch)
    };
    let (rbar, amplitudes) = synchronise(&blocks.motion[..blocks.count]);
    let s_hat = amplitudes[0].max(1e-12);
    for (i, c) in coeffs.iter_mut().enumerate() {
        *c = if i + 1 < blocks.count {
            amplitudes[i + 1] / s_hat
        } else {
            0.0
        };
    }
    let r1 = Vector3::new(rbar[(0, 0)], rbar[(0, 1)], rbar[(0, 2)]);
    let r2 = Vector3::new(rbar[(1, 0)], rbar[(1, 1)], rbar[(1, 2)]);
    let r3 = r1.cross(&r2);
    RelaxedPose {
        // Re-orthonormalised here, once: the closed-form Stiefel projection is only accurate to
        // ~1e-9 for nearly rank-deficient motions, and every later rotation is exp(δ)·R of this one.
        rotation: project_to_so3(&Matrix3::from_rows(&[
            r1.transpose(),
            r2.transpose(),
            r3.transpose(),
        ])),
        scale: s_hat * unit,
        translation: blocks.translation,
    }
}

/// At most this many blocks are synchronised on the stack; larger models use the first ones, which
/// carry the mean and the strongest modes.
const MAX_BLOCKS: usize = 16;

/// The relaxed motion blocks `M_0..M_count` and translation.
struct Blocks {
    motion: [Matrix2x3<f64>; MAX_BLOCKS],
    count: usize,
    translation: Vector2<f64>,
}

/// Rigid model: the relaxation is the plain affine camera fit `W ≈ A X + t`, in closed form.
fn affine_least_squares(model: &ShapeModel, w: &[Vector2<f64>], d: &[f64], unit: f64) -> Blocks {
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
    let mut motion = [Matrix2x3::zeros(); MAX_BLOCKS];
    motion[0] = sol.fixed_view::<2, 3>(0, 0).into_owned();
    Blocks {
        motion,
        count: 1,
        translation: sol.column(3).into_owned(),
    }
}

/// Deformable model: ADMM on `½‖(W − M B − t1ᵀ) D^½‖² + α Σ_{i≥1} ‖M_i‖₂`.
fn admm(
    model: &ShapeModel,
    w: &[Vector2<f64>],
    d: &[f64],
    unit: f64,
    sc: &mut RelaxationScratch,
) -> Blocks {
    let k = model.num_components();
    let nb = (k + 1).min(MAX_BLOCKS);
    let n = 3 * nb;
    let p = w.len();
    let dict = |j: usize, row: usize| -> f64 {
        let (block, axis) = (row / 3, row % 3);
        let x = if block == 0 {
            model.mean()[j]
        } else {
            model.mode(block - 1)[j]
        };
        x[axis] * unit
    };
    // B D Bᵀ = Q Λ Qᵀ once, so each ADMM step solves (B D Bᵀ + μ I) by a diagonal scaling.
    let mut bdb = DMatrix::<f64>::zeros(n, n);
    sc.wdb.clear();
    sc.wdb.resize(2 * n, 0.0);
    sc.db.clear();
    sc.db.resize(n, 0.0);
    let mut dw = Vector2::zeros();
    let dsum: f64 = d.iter().sum();
    for j in 0..p {
        if d[j] == 0.0 {
            continue;
        }
        dw += w[j] * d[j];
        for r in 0..n {
            let br = dict(j, r) * d[j];
            sc.db[r] += br;
            sc.wdb[r] += w[j].x * br;
            sc.wdb[n + r] += w[j].y * br;
            for c in 0..=r {
                bdb[(r, c)] += br * dict(j, c);
            }
        }
    }
    for r in 0..n {
        for c in 0..r {
            bdb[(c, r)] = bdb[(r, c)];
        }
    }
    if !bdb.iter().all(|v| v.is_finite()) {
        // Overflowed sums: NaN blocks, which the fit reports as ill-conditioned.
        return Blocks {
            motion: [Matrix2x3::repeat(f64::NAN); MAX_BLOCKS],
            count: nb,
            translation: Vector2::repeat(f64::NAN),
        };
    }
    let eig = SymmetricEigen::new(bdb);
    sc.eigvec.clear();
    sc.eigvec.extend(eig.eigenvectors.transpose().iter()); // row-major Q
    sc.eigval.clear();
    sc.eigval.extend(eig.eigenvalues.iter().map(|v| v.max(0.0)));

    for buf in [&mut sc.z, &mut sc.z_prev, &mut sc.m, &mut sc.y, &mut sc.tmp] {
        buf.clear();
        buf.resize(2 * n, 0.0);
    }
    let alpha = PENALTY * dsum;
    let mean_abs = w
        .iter()
        .zip(d)
        .map(|(x, &dj)| dj * (x.x.abs() + x.y.abs()))
        .sum::<f64>()
        / (2.0 * dsum);
    let mut mu = 1.0 / (mean_abs + 1e-12);
    let mut t = Vector2::zeros();
    for _ in 0..ADMM_MAX_ITER {
        // t = (Σ d w − Z Σ d b) / Σ d
        for r in 0..2 {
            let zdb: f64 = (0..n).map(|c| sc.z[r * n + c] * sc.db[c]).sum();
            t[r] = (dw[r] - zdb) / dsum;
        }
        // Z = ((W − t1ᵀ) D Bᵀ + μ M + Y) Q (Λ + μ)⁻¹ Qᵀ
        sc.z_prev.copy_from_slice(&sc.z);
        for r in 0..2 {
            for c in 0..n {
                let rhs =
                    sc.wdb[r * n + c] - t[r] * sc.db[c] + mu * sc.m[r * n + c] + sc.y[r * n + c];
                sc.z[r * n + c] = rhs;
            }
            for e in 0..n {
                let v: f64 = (0..n).map(|c| sc.z[r * n + c] * sc.eigvec[c * n + e]).sum();
                sc.tmp[r * n + e] = v / (sc.eigval[e] + mu);
            }
            for c in 0..n {
                sc.z[r * n + c] = (0..n)
                    .map(|e| sc.tmp[r * n + e] * sc.eigvec[c * n + e])
                    .sum();
            }
        }
        // M = prox(Z − Y/μ): the mean block is free, deformation blocks are shrunk.
        for b in 0..nb {
            let mut q = Matrix2x3::zeros();
            for r in 0..2 {
                for a in 0..3 {
                    let i = r * n + 3 * b + a;
                    q[(r, a)] = sc.z[i] - sc.y[i] / mu;
                }
            }
            let mb = if b == 0 {
                q
            } else {
                prox_spectral(&q, alpha / mu)
            };
            for r in 0..2 {
                for a in 0..3 {
                    sc.m[r * n + 3 * b + a] = mb[(r, a)];
                }
            }
        }
        let (mut prim, mut dual, mut znorm) = (0.0, 0.0, 0.0);
        for i in 0..2 * n {
            sc.y[i] += mu * (sc.m[i] - sc.z[i]);
            prim += (sc.m[i] - sc.z[i]).powi(2);
            dual += (sc.z[i] - sc.z_prev[i]).powi(2);
            znorm += sc.z_prev[i].powi(2);
        }
        let znorm = znorm.sqrt() + 1e-12;
        let (prim, dual) = (prim.sqrt() / znorm, mu * dual.sqrt() / znorm);
        if prim < ADMM_TOL && dual < ADMM_TOL {
            break;
        }
        if prim > 10.0 * dual {
            mu *= 2.0;
        } else if dual > 10.0 * prim {
            mu /= 2.0;
        }
    }
    let mut motion = [Matrix2x3::zeros(); MAX_BLOCKS];
    for (b, block) in motion.iter_mut().enumerate().take(nb) {
        for r in 0..2 {
            for a in 0..3 {
                block[(r, a)] = sc.m[r * n + 3 * b + a];
            }
        }
    }
    Blocks {
        motion,
        count: nb,
        translation: t,
    }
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

/// Proximal operator of `τ‖·‖₂` (spectral norm) on a 2×3 matrix: shrink its singular values
/// by their projection onto the ℓ1 ball of radius τ.
fn prox_spectral(q: &Matrix2x3<f64>, tau: f64) -> Matrix2x3<f64> {
    let (s1, s2, u) = left_singular(q);
    let (n1, n2) = if s1 + s2 <= tau {
        return Matrix2x3::zeros();
    } else if s1 - s2 >= tau {
        (s1 - tau, s2)
    } else {
        let theta = 0.5 * (s1 + s2 - tau);
        (theta, theta)
    };
    if s2 > 1e-12 * s1 {
        // U diag(σ'/σ) Uᵀ Q keeps the right singular vectors without computing them.
        u * Matrix2::new(n1 / s1, 0.0, 0.0, n2 / s2) * u.transpose() * q
    } else if !q.iter().all(|v| v.is_finite()) {
        Matrix2x3::repeat(f64::NAN)
    } else {
        // Rank one: the second right singular vector is free; take it from a full SVD.
        let svd = q.svd(true, true);
        match (svd.u, svd.v_t) {
            (Some(uu), Some(vt)) => {
                let (i1, i2) = if svd.singular_values[0] >= svd.singular_values[1] {
                    (0, 1)
                } else {
                    (1, 0)
                };
                uu.column(i1) * vt.row(i1) * n1 + uu.column(i2) * vt.row(i2) * n2
            }
            _ => *q,
        }
    }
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

/// One `R̄` and amplitudes `a_i` with `M_i ≈ a_i R̄`, the mean's amplitude made positive.
fn synchronise(blocks: &[Matrix2x3<f64>]) -> (Matrix2x3<f64>, [f64; MAX_BLOCKS]) {
    let mut scatter = Matrix6::zeros();
    for m in blocks {
        let v = Vector6::from_iterator(m.iter().copied());
        scatter += v * v.transpose();
    }
    if !scatter.iter().all(|v| v.is_finite()) {
        return (Matrix2x3::repeat(f64::NAN), [f64::NAN; MAX_BLOCKS]);
    }
    let eig = SymmetricEigen::new(scatter);
    let top = eig.eigenvalues.imax();
    let v = eig.eigenvectors.column(top);
    let mut rbar = project_to_stiefel(&Matrix2x3::from_iterator(v.iter().copied()));
    // Fixed-point iterations of max Σ ⟨M_i, R̄⟩² over the Stiefel manifold (exact for one block).
    for _ in 0..if blocks.len() > 1 { 20 } else { 0 } {
        let mut acc = Matrix2x3::zeros();
        for m in blocks {
            acc += m * m.dot(&rbar);
        }
        let next = project_to_stiefel(&acc);
        let moved = (next - rbar).norm();
        rbar = next;
        if moved < 1e-10 {
            break;
        }
    }
    let mut amplitudes = [0.0; MAX_BLOCKS];
    for (a, m) in amplitudes.iter_mut().zip(blocks) {
        *a = 0.5 * m.dot(&rbar);
    }
    if amplitudes[0] < 0.0 {
        rbar = -rbar;
        for a in amplitudes.iter_mut() {
            *a = -*a;
        }
    }
    (rbar, amplitudes)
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
) -> Option<[RelaxedPose; 2]> {
    let eig = Scatter::of(model.mean(), |j| d[j]).eigen()?;
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let axis = |i: usize| eig.eigenvectors.column(order[i]).into_owned();
    let (e1, e2) = (axis(0), axis(1));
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
