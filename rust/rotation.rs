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
}
