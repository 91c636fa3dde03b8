//! Rotations: SO(3) projection by SVD, the exponential map, and the geodesic distance.

use nalgebra::{Matrix3, Vector3};

/// The cross-product matrix `[v]×`, so that `skew(v) * x == v.cross(&x)`.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Rodrigues' formula: the rotation by angle `‖w‖` about `w`.
pub fn exp_so3(w: &Vector3<f64>) -> Matrix3<f64> {
    let theta2 = w.norm_squared();
    let k = skew(w);
    // Taylor series below 1e-8 rad keeps the coefficients exact to double precision.
    let (a, b) = if theta2 < 1e-16 {
        (1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0)
    } else {
        let theta = theta2.sqrt();
        (theta.sin() / theta, (1.0 - theta.cos()) / theta2)
    };
    Matrix3::identity() + k * a + k * k * b
}

/// The nearest proper rotation (Frobenius norm) to `m`: `U diag(1, 1, det(U Vᵀ)) Vᵀ`.
/// A non-finite input gives an all-NaN output (nalgebra's SVD would panic), which the fits turn
/// into an error.
pub fn project_to_so3(m: &Matrix3<f64>) -> Matrix3<f64> {
    if !m.iter().all(|v| v.is_finite()) {
        return Matrix3::repeat(f64::NAN);
    }
    // The projection is scale-invariant; dividing by the largest entry keeps the SVD away from
    // overflow (1e154·R) and underflow (1e-160·R). A zero matrix has no nearest rotation.
    let top = m.amax();
    if !(top > 0.0) {
        return Matrix3::repeat(f64::NAN);
    }
    let m = m / top;
    let svd = m.svd(true, true);
    // nalgebra always returns both factors when asked; the fallbacks are unreachable but panic-free.
    let u = svd.u.unwrap_or_else(Matrix3::identity);
    let v_t = svd.v_t.unwrap_or_else(Matrix3::identity);
    let mut r = u * v_t;
    if r.determinant() < 0.0 {
        let mut u_fixed = u;
        // Singular values are sorted decreasingly: flip the axis of the smallest.
        u_fixed.column_mut(2).neg_mut();
        r = u_fixed * v_t;
    }
    r
}

/// Angle of the relative rotation `R1ᵀ R2` in radians, i.e. `‖log(R1ᵀR2)‖_F / √2`.
///
/// Uses `atan2(‖axis‖, cos)` rather than `acos` of the trace, which loses half the digits near 0 and π.
pub fn geodesic_angle(r1: &Matrix3<f64>, r2: &Matrix3<f64>) -> f64 {
    let rel = r1.transpose() * r2;
    let cos = 0.5 * (rel.trace() - 1.0);
    let axis = Vector3::new(
        rel[(2, 1)] - rel[(1, 2)],
        rel[(0, 2)] - rel[(2, 0)],
        rel[(1, 0)] - rel[(0, 1)],
    );
    // Both sin (from the antisymmetric part) and cos are accurate to ~1e-16 absolute, and atan2 is
    // well conditioned in whichever of them is large, so this is accurate over [0, π].
    (0.5 * axis.norm()).atan2(cos)
}

/// Geodesic rotation error in degrees: `‖log(R1ᵀR2)‖_F / √2`, in [0, 180].
pub fn rotation_error_deg(r1: &Matrix3<f64>, r2: &Matrix3<f64>) -> f64 {
    geodesic_angle(r1, r2).to_degrees()
}

/// Whether `r` is a proper rotation to within `tol` (orthonormal columns, determinant +1).
pub fn is_rotation(r: &Matrix3<f64>, tol: f64) -> bool {
    let gram = r.transpose() * r - Matrix3::identity();
    gram.iter().all(|x| x.abs() <= tol) && (r.determinant() - 1.0).abs() <= tol
}

/// How far `r` is from orthonormal: the largest entry of `|RᵀR − I|` (0 for a rotation).
pub fn orthonormality_error(r: &Matrix3<f64>) -> f64 {
    (r.transpose() * r - Matrix3::identity()).amax()
}

/// The largest `max |RᵀR − I|` a matrix given as a rotation may have: such a matrix is projected
/// onto SO(3) before use. Rotations stored to a few digits need it: BOP's LM-O ground truth
/// (`scene_gt.json`, 6 digits) is off by up to 9·10⁻³; a matrix that is further off is refused.
pub const ROTATION_TOLERANCE: f64 = 1e-2;

/// Why a matrix given as a rotation was refused by [`nearly_rotation`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum NotARotation {
    /// Not orthonormal: `max |RᵀR − I|` (the field) exceeds the tolerance.
    NotOrthonormal(f64),
    /// Orthonormal enough but with determinant ≤ 0 (the field): a reflection, not a rotation.
    NotProper(f64),
}

impl std::fmt::Display for NotARotation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            NotARotation::NotOrthonormal(dev) => write!(
                f,
                "not orthonormal: max |RᵀR − I| = {dev:.3} is over the tolerance {ROTATION_TOLERANCE}"
            ),
            NotARotation::NotProper(det) => {
                write!(f, "a reflection: det = {det:.6} (a rotation has det +1)")
            }
        }
    }
}

/// `r` projected onto SO(3) (the nearest rotation) when it is nearly one: `max |RᵀR − I| ≤ tol`
/// and `det r > 0`. Input that is exactly a rotation comes back unchanged to ~1e-16.
pub fn nearly_rotation(r: &Matrix3<f64>, tol: f64) -> Result<Matrix3<f64>, NotARotation> {
    let dev = orthonormality_error(r);
    // `!(dev <= tol)` also refuses NaN.
    if !(dev <= tol) {
        return Err(NotARotation::NotOrthonormal(dev));
    }
    let det = r.determinant();
    if det <= 0.0 {
        return Err(NotARotation::NotProper(det));
    }
    Ok(project_to_so3(r))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_of_axis_angle_has_that_angle() {
        for &angle in &[1e-9, 1e-4, 0.3, 1.0, 2.5, 3.1, std::f64::consts::PI - 1e-7] {
            let w = Vector3::new(0.3, -0.5, 0.8).normalize() * angle;
            let r = exp_so3(&w);
            assert!(is_rotation(&r, 1e-12));
            let err = geodesic_angle(&Matrix3::identity(), &r);
            assert!(
                (err - angle).abs() < 1e-9 * angle.max(1.0),
                "{angle} vs {err}"
            );
        }
    }

    #[test]
    fn projection_returns_the_rotation_it_is_given() {
        let r = exp_so3(&Vector3::new(0.4, 1.2, -2.0));
        let p = project_to_so3(&r);
        assert!((p - r).norm() < 1e-12);
        // A reflection is projected to a proper rotation.
        let refl = r * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0));
        assert!(is_rotation(&project_to_so3(&refl), 1e-10));
    }

    /// `r` with every entry rounded to `digits` decimals, as BOP's `scene_gt.json` stores it.
    fn rounded(r: &Matrix3<f64>, digits: i32) -> Matrix3<f64> {
        let scale = 10f64.powi(digits);
        r.map(|v| (v * scale).round() / scale)
    }

    #[test]
    fn nearly_orthonormal_rotations_are_projected_within_the_tolerance() {
        let r1 = exp_so3(&Vector3::new(0.4, 1.2, -2.0));
        let r2 = exp_so3(&Vector3::new(-0.3, 0.2, 0.9));
        let exact = rotation_error_deg(&r1, &r2);
        // Rounded to 6 digits, and perturbed to |RᵀR − I| ≈ 9e-3 as LM-O's worst ground truth.
        let coarse = rounded(&r2, 6);
        let p = nearly_rotation(&coarse, ROTATION_TOLERANCE).unwrap();
        assert!(is_rotation(&p, 1e-12));
        assert!((rotation_error_deg(&r1, &p) - exact).abs() < 1e-4);
        let off = r2 * Matrix3::from_diagonal(&Vector3::new(1.0045, 1.0, 0.9955));
        assert!(orthonormality_error(&off) > 8e-3);
        let p = nearly_rotation(&off, ROTATION_TOLERANCE).unwrap();
        assert!((rotation_error_deg(&r1, &p) - exact).abs() < 1.0);
        // An exact rotation comes back as it is.
        assert!((nearly_rotation(&r2, ROTATION_TOLERANCE).unwrap() - r2).norm() < 1e-12);
    }

    #[test]
    fn far_off_matrices_and_reflections_are_refused_with_how_far_off() {
        let r = exp_so3(&Vector3::new(0.1, -0.7, 0.2));
        // Scale one column by √1.1: (RᵀR − I) has 0.1 on the diagonal.
        let far = r * Matrix3::from_diagonal(&Vector3::new(1.1f64.sqrt(), 1.0, 1.0));
        match nearly_rotation(&far, ROTATION_TOLERANCE) {
            Err(e @ NotARotation::NotOrthonormal(dev)) => {
                assert!((dev - 0.1).abs() < 1e-12);
                assert!(
                    e.to_string().contains("= 0.100 is over the tolerance 0.01"),
                    "{e}"
                );
            }
            other => panic!("{other:?}"),
        }
        let refl = r * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0));
        let err = nearly_rotation(&refl, ROTATION_TOLERANCE).unwrap_err();
        assert!(matches!(err, NotARotation::NotProper(d) if (d + 1.0).abs() < 1e-12));
        assert!(err.to_string().contains("reflection"));
        let nan = Matrix3::repeat(f64::NAN);
        assert!(nearly_rotation(&nan, ROTATION_TOLERANCE).is_err());
    }
}
