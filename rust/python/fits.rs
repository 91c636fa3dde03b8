//! The fit functions: single and batched, weak and full perspective.

use nalgebra::{Matrix3, Vector2};
use pyo3::prelude::*;

use super::convert::{
    checked_array, intrinsics_arg, lam_arg, matrix3, max_iter_arg, optional_weights, points2,
    robust_arg, robust_scale_arg, tol_arg,
};
use super::errors::to_py;
use super::options::{resolve, PyFitOptions};
use super::results::{AnyFit, BatchFits, PyBatchResult, PyFitResult};
use super::shape_model::PyShapeModel;
use crate::batch::{fit_full_perspective_batch, fit_weak_perspective_batch, BatchError};
use crate::full_perspective::fit_full_perspective;
use crate::weak_perspective::fit_weak_perspective;
use crate::ShapeModel;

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

/// A fit function, `#[pyfunction]` `$name` with Python signature `$signature`. The parameters
/// every fit takes (keypoints, model, weights, lam and the other options) are written here once,
/// with the intrinsics (`$before` the model) and a start rotation (`$after` lam) where a fit has
/// them; so is its course: the `$inputs` checked in order (`$model` is the core's model there),
/// then the options, then `$fit` on them (`&FitOptions`) with the GIL released, its error mapped
/// by `$error`, its result returned as `$class { $field: $wrap(result) }`.
macro_rules! fit_function {
    (
        $(#[$attr:meta])*
        fn $rust:ident = $name:literal $signature:tt;
        |$py:ident, $keypoints:ident, [$($before:ident: $before_ty:ty),*], $model:ident,
            $weights:ident, [$($after:ident: $after_ty:ty),*]| { $($inputs:stmt;)* }
        |$opts:ident| $fit:expr => $class:ident { $field:ident: $wrap:path }, $error:path
    ) => {
        $(#[$attr])*
        #[pyfunction]
        #[pyo3(name = $name)]
        #[pyo3(signature = $signature)]
        #[allow(non_snake_case, clippy::too_many_arguments)]
        pub(super) fn $rust(
            $py: Python<'_>,
            $keypoints: &Bound<'_, PyAny>,
            $($before: $before_ty,)*
            $model: &PyShapeModel,
            $weights: Option<&Bound<'_, PyAny>>,
            #[pyo3(from_py_with = lam_arg)] lam: Option<f64>,
            $($after: $after_ty,)*
            #[pyo3(from_py_with = max_iter_arg)] max_iter: i64,
            #[pyo3(from_py_with = tol_arg)] tol: f64,
            #[pyo3(from_py_with = robust_arg)] robust: bool,
            #[pyo3(from_py_with = robust_scale_arg)] robust_scale: Option<f64>,
            options: Option<PyRef<'_, PyFitOptions>>,
        ) -> PyResult<$class> {
            let $model = &$model.inner;
            $($inputs;)*
            let $opts = &resolve(options, lam, max_iter, tol, robust, robust_scale)?;
            let fitted = $py.detach(|| $fit).map_err($error)?;
            Ok($class { $field: $wrap(fitted) })
        }
    };
}

/// One instance's keypoints, (p, 2).
fn keypoints_arg(
    py: Python<'_>,
    keypoints: &Bound<'_, PyAny>,
    model: &ShapeModel,
) -> PyResult<Vec<Vector2<f64>>> {
    let p = model.num_keypoints();
    let describe = format!("({p}, 2) to match the shape model");
    let (kp, _) = checked_array(py, keypoints, "keypoints", &[Some(p), Some(2)], &describe)?;
    Ok(points2(&kp))
}

/// One instance's optional weights, (p,).
fn weights_arg(
    py: Python<'_>,
    weights: Option<&Bound<'_, PyAny>>,
    model: &ShapeModel,
) -> PyResult<Option<Vec<f64>>> {
    let p = model.num_keypoints();
    optional_weights(py, weights, &[Some(p)], &format!("({p},)"))
}

/// The optional start rotation R0 (None as not given).
fn start_rotation_arg(
    py: Python<'_>,
    r0: Option<&Bound<'_, PyAny>>,
) -> PyResult<Option<Matrix3<f64>>> {
    match r0 {
        Some(r) if !r.is_none() => Ok(Some(matrix3(py, r, "R0")?)),
        _ => Ok(None),
    }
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

/// A batch's error as the Python exception of its instance's error, named "instance i: ...".
fn to_py_batch(e: BatchError) -> PyErr {
    let (index, err) = (e.index, to_py(e.error));
    Python::attach(|py| {
        let msg = format!("instance {index}: {}", err.value(py));
        let ty = err.get_type(py);
        PyErr::from_type(ty, msg)
    })
}

fit_function! {
    /// Weak-perspective fit (intrinsics unknown): ``keypoints ≈ scale · R[:2] @ S(coeffs) + t``.
    ///
    /// Args:
    ///     keypoints: (p, 2) pixels, one per model keypoint.
    ///     model: the ShapeModel.
    ///     weights: (p,) confidences >= 0 (default all 1); keypoints of weight 0 are ignored.
    #[doc = options_doc!()]
    ///
    /// Returns:
    ///     FitResult: projection "weak"; R (3, 3), t (2,) px, scale, coeffs, residual, status,
    ///     inliers, lam, robust_scale, alternatives (the reversal of a planar or ambiguous shape).
    ///
    #[doc = raises_doc!()]
    ///     ShapeModelError: a model that cannot be used.
    fn fit_weak_perspective_py = "fit_weak_perspective" (keypoints, model, weights=None, lam=None, max_iter=200, tol=1e-8, *, robust=true, robust_scale=None, options=None);
    |py, keypoints, [], model, weights, []| {
        let pts = keypoints_arg(py, keypoints, model)?;
        let w = weights_arg(py, weights, model)?;
    }
    |opts| fit_weak_perspective(&pts, model, w.as_deref(), opts)
        => PyFitResult { fit: AnyFit::Weak }, to_py
}

fit_function! {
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
    ///     FitResult: projection "full"; R (3, 3), t (3,) in the model's units, coeffs, depths,
    ///     residual, status, points_behind_camera, inliers, lam, robust_scale, alternatives.
    ///
    #[doc = raises_doc!()]
    ///     InvalidIntrinsicsError: K is not a valid pinhole matrix.
    ///     ShapeModelError: a model that cannot be used.
    fn fit_full_perspective_py = "fit_full_perspective" (keypoints, K, model, weights=None, lam=None, R0=None, max_iter=200, tol=1e-8, *, robust=true, robust_scale=None, options=None);
    |py, keypoints, [K: &Bound<'_, PyAny>], model, weights, [R0: Option<&Bound<'_, PyAny>>]| {
        let pts = keypoints_arg(py, keypoints, model)?;
        let k = intrinsics_arg(py, K)?;
        let w = weights_arg(py, weights, model)?;
        let r0 = start_rotation_arg(py, R0)?;
    }
    |opts| fit_full_perspective(&pts, &k, model, w.as_deref(), r0.as_ref(), opts)
        => PyFitResult { fit: AnyFit::Full }, to_py
}

fit_function! {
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
    ///     converged, inliers (n, p); ``result[i]`` is instance i's FitResult.
    ///
    #[doc = raises_doc!()]
    ///     ShapeModelError: a model that cannot be used.
    ///     (Errors name the lowest failing instance: "instance i: ...".)
    fn fit_weak_perspective_batch_py = "fit_weak_perspective_batch" (keypoints, model, weights=None, lam=None, max_iter=200, tol=1e-8, *, robust=true, robust_scale=None, options=None);
    |py, keypoints, [], model, weights, []| {
        let (pts, w) = batch_inputs(py, keypoints, model, weights)?;
    }
    |opts| fit_weak_perspective_batch(&pts, model, w.as_deref(), opts)
        => PyBatchResult { fits: BatchFits::Weak }, to_py_batch
}

fit_function! {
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
    ///     converged, inliers (n, p); ``result[i]`` is instance i's FitResult.
    ///
    #[doc = raises_doc!()]
    ///     InvalidIntrinsicsError: K is not a valid pinhole matrix.
    ///     ShapeModelError: a model that cannot be used.
    ///     (Errors name the lowest failing instance: "instance i: ...".)
    fn fit_full_perspective_batch_py = "fit_full_perspective_batch" (keypoints, K, model, weights=None, lam=None, max_iter=200, tol=1e-8, *, robust=true, robust_scale=None, options=None);
    |py, keypoints, [K: &Bound<'_, PyAny>], model, weights, []| {
        let (pts, w) = batch_inputs(py, keypoints, model, weights)?;
        // One camera for the batch: a bad K is the call's error, not instance 0's.
        let k = intrinsics_arg(py, K)?;
    }
    |opts| fit_full_perspective_batch(&pts, &k, model, w.as_deref(), opts)
        => PyBatchResult { fits: BatchFits::Full }, to_py_batch
}
