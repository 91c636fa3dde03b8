//! The fit functions: single and batched, weak and full perspective.

use nalgebra::Vector2;
use pyo3::prelude::*;

use super::convert::{
    checked_array, intrinsics_arg, lam_arg, matrix3, max_iter_arg, optional_weights, points2,
    robust_arg, robust_scale_arg, tol_arg,
};
use super::errors::to_py;
use super::options::{resolve, PyFitOptions};
use super::results::{BatchFits, PyBatchResult, PyFullPerspectiveResult, PyWeakPerspectiveResult};
use super::shape_model::PyShapeModel;
use crate::batch::{fit_full_perspective_batch, fit_weak_perspective_batch};
use crate::full_perspective::fit_full_perspective;
use crate::weak_perspective::fit_weak_perspective;
use crate::{FitError as CoreError, ShapeModel};

/// The options every fit function documents alike (one text, so the four stay in step).
macro_rules! options_doc {
    () => {
        "    lam: prior weight λ in px² (None: estimated from the residuals, reported as ``.lam``).
    max_iter: cap on the iterations of one start (>= 1).
    tol: unit-free gradient tolerance (0 runs to ``max_iter``).
    robust: drop keypoints no pose explains (truncated quadratic by graduated non-convexity;
        the kept ones are ``.inliers``); False for plain weighted least squares.
    robust_scale: the inlier threshold in px for a keypoint of weight 1 (None: 0.4 × the
        keypoints' RMS spread).
    options: a FitOptions instead of the five above (which must then keep their defaults)."
    };
}

/// The errors every fit function raises.
macro_rules! raises_doc {
    () => {
        "Raises:
    InvalidInputError: an array of the wrong shape or dtype, or with NaN/inf.
    InvalidWeightsError: negative weights, all zero, or fewer than 4 positive.
    DegenerateInputError: collinear keypoints or model points, or overflow.
    InvalidParameterError: ``lam``, ``max_iter``, ``tol`` or ``robust_scale`` out of range, or
        ``options`` given beside them."
    };
}

fn model_shape(model: &ShapeModel) -> (usize, String) {
    let p = model.num_keypoints();
    (p, format!("({p}, 2) to match the shape model"))
}

/// Weak-perspective fit (intrinsics unknown): ``keypoints ≈ scale · R[:2] @ S(coeffs) + t``.
///
/// Args:
///     keypoints: (p, 2) pixels, one per model keypoint.
///     model: the ShapeModel.
///     weights: (p,) confidences >= 0 (default all 1); keypoints of weight 0 are ignored.
#[doc = options_doc!()]
///
/// Returns:
///     WeakPerspectiveResult: R (3, 3), t (2,) px, scale, coeffs, residual, status, inliers,
///     lam, robust_scale, alternatives (the reversal of a planar or ambiguous shape).
///
#[doc = raises_doc!()]
///     ShapeModelError: a model that cannot be used.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
#[pyo3(name = "fit_weak_perspective")]
#[pyo3(signature = (keypoints, model, weights=None, lam=None, max_iter=200, tol=1e-8, *, robust=true, robust_scale=None, options=None))]
pub(super) fn fit_weak_perspective_py(
    py: Python<'_>,
    keypoints: &Bound<'_, PyAny>,
    model: &PyShapeModel,
    weights: Option<&Bound<'_, PyAny>>,
    #[pyo3(from_py_with = lam_arg)] lam: Option<f64>,
    #[pyo3(from_py_with = max_iter_arg)] max_iter: i64,
    #[pyo3(from_py_with = tol_arg)] tol: f64,
    #[pyo3(from_py_with = robust_arg)] robust: bool,
    #[pyo3(from_py_with = robust_scale_arg)] robust_scale: Option<f64>,
    options: Option<PyRef<'_, PyFitOptions>>,
) -> PyResult<PyWeakPerspectiveResult> {
    let (p, describe) = model_shape(&model.inner);
    let (kp, _) = checked_array(py, keypoints, "keypoints", &[Some(p), Some(2)], &describe)?;
    let w = optional_weights(py, weights, &[Some(p)], &format!("({p},)"))?;
    let opts = resolve(options, lam, max_iter, tol, robust, robust_scale)?;
    let pts = points2(&kp);
    let m = &model.inner;
    let fit = py
        .detach(|| fit_weak_perspective(&pts, m, w.as_deref(), &opts))
        .map_err(to_py)?;
    Ok(PyWeakPerspectiveResult { fit })
}

/// Full-perspective fit (intrinsics known): ``X_cam = R @ S(coeffs) + t``.
///
/// Args:
///     keypoints: (p, 2) pixels, one per model keypoint.
///     K: (3, 3) pinhole intrinsics.
///     model: the ShapeModel.
///     R0: optional (3, 3) start rotation instead of the weak-perspective starts.
///     weights: (p,) confidences >= 0 (default all 1); keypoints of weight 0 are ignored.
#[doc = options_doc!()]
///
/// Returns:
///     FullPerspectiveResult: R (3, 3), t (3,) in the model's units, coeffs, depths, residual,
///     status, points_behind_camera, inliers, lam, robust_scale, alternatives.
///
#[doc = raises_doc!()]
///     InvalidIntrinsicsError: K is not a valid pinhole matrix.
///     ShapeModelError: a model that cannot be used.
#[pyfunction]
#[pyo3(name = "fit_full_perspective")]
#[pyo3(signature = (keypoints, K, model, weights=None, lam=None, R0=None, max_iter=200, tol=1e-8, *, robust=true, robust_scale=None, options=None))]
#[allow(non_snake_case, clippy::too_many_arguments)]
pub(super) fn fit_full_perspective_py(
    py: Python<'_>,
    keypoints: &Bound<'_, PyAny>,
    K: &Bound<'_, PyAny>,
    model: &PyShapeModel,
    weights: Option<&Bound<'_, PyAny>>,
    #[pyo3(from_py_with = lam_arg)] lam: Option<f64>,
    R0: Option<&Bound<'_, PyAny>>,
    #[pyo3(from_py_with = max_iter_arg)] max_iter: i64,
    #[pyo3(from_py_with = tol_arg)] tol: f64,
    #[pyo3(from_py_with = robust_arg)] robust: bool,
    #[pyo3(from_py_with = robust_scale_arg)] robust_scale: Option<f64>,
    options: Option<PyRef<'_, PyFitOptions>>,
) -> PyResult<PyFullPerspectiveResult> {
    let (p, describe) = model_shape(&model.inner);
    let (kp, _) = checked_array(py, keypoints, "keypoints", &[Some(p), Some(2)], &describe)?;
    let k = intrinsics_arg(py, K)?;
    let w = optional_weights(py, weights, &[Some(p)], &format!("({p},)"))?;
    let r0 = match R0 {
        Some(r) if !r.is_none() => Some(matrix3(py, r, "R0")?),
        _ => None,
    };
    let opts = resolve(options, lam, max_iter, tol, robust, robust_scale)?;
    let pts = points2(&kp);
    let m = &model.inner;
    let fit = py
        .detach(|| fit_full_perspective(&pts, &k, m, w.as_deref(), r0.as_ref(), &opts))
        .map_err(to_py)?;
    Ok(PyFullPerspectiveResult { fit })
}

/// Keypoints of all instances, flattened, and their optional weights.
type BatchInputs = (Vec<Vector2<f64>>, Option<Vec<f64>>);

fn batch_inputs(
    py: Python<'_>,
    keypoints: &Bound<'_, PyAny>,
    model: &ShapeModel,
    weights: Option<&Bound<'_, PyAny>>,
) -> PyResult<BatchInputs> {
    let p = model.num_keypoints();
    let (kp, shape) = checked_array(
        py,
        keypoints,
        "keypoints",
        &[None, Some(p), Some(2)],
        &format!("(n, {p}, 2) to match the shape model"),
    )?;
    let w = optional_weights(
        py,
        weights,
        &[Some(shape[0]), Some(p)],
        &format!("({}, {p}) to match keypoints", shape[0]),
    )?;
    Ok((points2(&kp), w))
}

/// Weak-perspective fits of n instances of one model, in parallel (GIL released).
///
/// Args:
///     keypoints: (n, p, 2) pixels.
///     model: the ShapeModel.
///     weights: (n, p) confidences >= 0 (default all 1); keypoints of weight 0 are ignored.
#[doc = options_doc!()]
///
/// Returns:
///     BatchResult: stacked R (n, 3, 3), t (n, 2), scale, coeffs, residual, iterations, status,
///     converged, inliers (n, p); ``result[i]`` is instance i's WeakPerspectiveResult.
///
#[doc = raises_doc!()]
///     ShapeModelError: a model that cannot be used.
///     (Errors name the lowest failing instance: "instance i: ...".)
#[pyfunction]
#[allow(clippy::too_many_arguments)]
#[pyo3(name = "fit_weak_perspective_batch")]
#[pyo3(signature = (keypoints, model, weights=None, lam=None, max_iter=200, tol=1e-8, *, robust=true, robust_scale=None, options=None))]
pub(super) fn fit_weak_perspective_batch_py(
    py: Python<'_>,
    keypoints: &Bound<'_, PyAny>,
    model: &PyShapeModel,
    weights: Option<&Bound<'_, PyAny>>,
    #[pyo3(from_py_with = lam_arg)] lam: Option<f64>,
    #[pyo3(from_py_with = max_iter_arg)] max_iter: i64,
    #[pyo3(from_py_with = tol_arg)] tol: f64,
    #[pyo3(from_py_with = robust_arg)] robust: bool,
    #[pyo3(from_py_with = robust_scale_arg)] robust_scale: Option<f64>,
    options: Option<PyRef<'_, PyFitOptions>>,
) -> PyResult<PyBatchResult> {
    let (pts, w) = batch_inputs(py, keypoints, &model.inner, weights)?;
    let opts = resolve(options, lam, max_iter, tol, robust, robust_scale)?;
    let m = &model.inner;
    let fits = py
        .detach(|| fit_weak_perspective_batch(&pts, m, w.as_deref(), &opts))
        .map_err(|e| to_py_batch(e.index, e.error))?;
    Ok(PyBatchResult {
        fits: BatchFits::Weak(fits),
    })
}

/// Full-perspective fits of n instances of one model seen by one camera, in parallel.
///
/// Args:
///     keypoints: (n, p, 2) pixels.
///     K: (3, 3) pinhole intrinsics.
///     model: the ShapeModel.
///     weights: (n, p) confidences >= 0 (default all 1); keypoints of weight 0 are ignored.
#[doc = options_doc!()]
///
/// Returns:
///     BatchResult: stacked R (n, 3, 3), t (n, 3), coeffs, residual, iterations, status,
///     converged, inliers (n, p); ``result[i]`` is instance i's FullPerspectiveResult.
///
#[doc = raises_doc!()]
///     InvalidIntrinsicsError: K is not a valid pinhole matrix.
///     ShapeModelError: a model that cannot be used.
///     (Errors name the lowest failing instance: "instance i: ...".)
#[pyfunction]
#[pyo3(name = "fit_full_perspective_batch")]
#[pyo3(signature = (keypoints, K, model, weights=None, lam=None, max_iter=200, tol=1e-8, *, robust=true, robust_scale=None, options=None))]
#[allow(non_snake_case, clippy::too_many_arguments)]
pub(super) fn fit_full_perspective_batch_py(
    py: Python<'_>,
    keypoints: &Bound<'_, PyAny>,
    K: &Bound<'_, PyAny>,
    model: &PyShapeModel,
    weights: Option<&Bound<'_, PyAny>>,
    #[pyo3(from_py_with = lam_arg)] lam: Option<f64>,
    #[pyo3(from_py_with = max_iter_arg)] max_iter: i64,
    #[pyo3(from_py_with = tol_arg)] tol: f64,
    #[pyo3(from_py_with = robust_arg)] robust: bool,
    #[pyo3(from_py_with = robust_scale_arg)] robust_scale: Option<f64>,
    options: Option<PyRef<'_, PyFitOptions>>,
) -> PyResult<PyBatchResult> {
    let (pts, w) = batch_inputs(py, keypoints, &model.inner, weights)?;
    // One camera for the batch: a bad K is the call's error, not instance 0's.
    let k = intrinsics_arg(py, K)?;
    let opts = resolve(options, lam, max_iter, tol, robust, robust_scale)?;
    let m = &model.inner;
    let fits = py
        .detach(|| fit_full_perspective_batch(&pts, &k, m, w.as_deref(), &opts))
        .map_err(|e| to_py_batch(e.index, e.error))?;
    Ok(PyBatchResult {
        fits: BatchFits::Full(fits),
    })
}

fn to_py_batch(index: usize, error: CoreError) -> PyErr {
    let err = to_py(error);
    Python::attach(|py| {
        let msg = format!("instance {index}: {}", err.value(py));
        let ty = err.get_type(py);
        PyErr::from_type(ty, msg)
    })
}
