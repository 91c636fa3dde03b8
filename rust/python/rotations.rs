//! Rotations and intrinsics: the geodesic error, the SO(3) projection, the K validator.

use numpy::PyArray2;
use pyo3::prelude::*;

use super::convert::{intrinsics_arg, matrix3, matrix_to_py};
use super::errors::InvalidInputError;
use crate::rotation;

/// Geodesic rotation error ``‖log(R1ᵀR2)‖_F / √2`` in degrees, in [0, 180].
///
/// Nearly-orthonormal input is accepted as rotations stored to a few digits need (BOP's LM-O
/// ground truth in ``scene_gt.json`` is off by up to 9e-3): a matrix with
/// ``max |RᵀR − I| ≤ 1e-2`` (the tolerance) and ``det > 0`` is projected onto SO(3), to the
/// nearest rotation, before the angle is taken.
///
/// Args:
///     R1, R2: (3, 3) rotation matrices, orthonormal to within the tolerance.
///
/// Returns:
///     float: the angle of R1ᵀR2, degrees.
///
/// Raises:
///     InvalidInputError: not 3×3, NaN/inf, further from orthonormal than the tolerance (the
///         message says how far), or a reflection (det ≤ 0).
#[pyfunction]
#[allow(non_snake_case)]
pub(super) fn rotation_error_deg(
    py: Python<'_>,
    R1: &Bound<'_, PyAny>,
    R2: &Bound<'_, PyAny>,
) -> PyResult<f64> {
    let (a, b) = (matrix3(py, R1, "R1")?, matrix3(py, R2, "R2")?);
    let checked = |name: &str, r: &nalgebra::Matrix3<f64>| {
        rotation::nearly_rotation(r, rotation::ROTATION_TOLERANCE).map_err(|why| {
            InvalidInputError::new_err(format!("{name} is not a rotation matrix: {why}"))
        })
    };
    let (a, b) = (checked("R1", &a)?, checked("R2", &b)?);
    Ok(rotation::rotation_error_deg(&a, &b))
}

/// ``K`` as a float64 3×3 array if it is a valid pinhole intrinsics matrix. The one place K's
/// rules live: the fits, the pipeline and the renderer all check K through it.
///
/// Args:
///     K: (3, 3) matrix: finite, upper-triangular, positive focal lengths, ``K[2,2] > 0``.
///
/// Returns:
///     ndarray: K as float64.
///
/// Raises:
///     InvalidIntrinsicsError: not 3×3, NaN/inf, or not a pinhole intrinsics matrix (the
///         message says why) — the one error of every bad K.
#[pyfunction]
#[allow(non_snake_case)]
pub(super) fn check_intrinsics<'py>(
    py: Python<'py>,
    K: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let k = intrinsics_arg(py, K)?;
    Ok(matrix_to_py(py, &k))
}

/// Nearest proper rotation to a 3×3 matrix (SVD with determinant correction), scale-free.
///
/// Args:
///     m: (3, 3) matrix.
///
/// Returns:
///     ndarray: (3, 3) rotation.
///
/// Raises:
///     InvalidInputError: not 3×3, NaN/inf, or the zero matrix.
#[pyfunction]
pub(super) fn project_to_so3<'py>(
    py: Python<'py>,
    m: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let m = matrix3(py, m, "m")?;
    let r = rotation::project_to_so3(&m);
    if !r.iter().all(|v| v.is_finite()) {
        return Err(InvalidInputError::new_err(
            "m is the zero matrix: it has no nearest rotation",
        ));
    }
    Ok(matrix_to_py(py, &r))
}
