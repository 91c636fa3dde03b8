//! Fit results: one result class over both projections (`FitResult`), and a batch of them as
//! stacked arrays (`BatchResult`).

use nalgebra::Matrix3;
use numpy::ndarray::{Array, Array1, IxDyn};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayDyn};
use pyo3::exceptions::PyAttributeError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use super::convert::matrix_to_py;
use super::pickling::{decode, reduce, Reduced};
use crate::fit::{Alternative, Fit, FullPerspectiveFit, Placement, Projection, WeakPerspectiveFit};

/// One fit of either projection.
#[derive(serde::Serialize, serde::Deserialize)]
pub(super) enum AnyFit {
    Weak(WeakPerspectiveFit),
    Full(FullPerspectiveFit),
}

/// The fits of a batch: all of one projection.
#[derive(serde::Serialize, serde::Deserialize)]
pub(super) enum BatchFits {
    Weak(Vec<WeakPerspectiveFit>),
    Full(Vec<FullPerspectiveFit>),
}

/// The name of a projection in Python: ``"weak"`` or ``"full"``.
fn projection_name(weak: bool) -> &'static str {
    if weak {
        "weak"
    } else {
        "full"
    }
}

/// The error of reading one projection's own attribute `what` from a `kind` ("result", "batch")
/// of the other projection (`weak` or not).
fn no_such(kind: &str, weak: bool, what: &str) -> PyErr {
    let projection = projection_name(weak);
    PyAttributeError::new_err(format!("a {projection}-perspective {kind} has no {what}"))
}

/// What every fit has, whatever its projection: one result and a batch's stacked arrays are built
/// from it alike.
trait PoseFit {
    fn rotation(&self) -> &Matrix3<f64>;
    fn translation(&self) -> &[f64];
    fn coeffs(&self) -> &[f64];
    fn residual(&self) -> f64;
    fn iterations(&self) -> usize;
    fn converged(&self) -> bool;
    fn status(&self) -> crate::FitStatus;
    fn inliers(&self) -> &[bool];
    fn lam(&self) -> f64;
    fn robust_scale(&self) -> Option<f64>;
    /// The alternatives as the dicts ``FitResult.alternatives`` lists.
    fn alternatives<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>>;
}

impl<P: Projection> PoseFit for Fit<P> {
    fn rotation(&self) -> &Matrix3<f64> {
        &self.rotation
    }
    fn translation(&self) -> &[f64] {
        self.projection.translation()
    }
    fn coeffs(&self) -> &[f64] {
        &self.coeffs
    }
    fn residual(&self) -> f64 {
        self.residual
    }
    fn iterations(&self) -> usize {
        self.iterations
    }
    fn converged(&self) -> bool {
        self.converged()
    }
    fn status(&self) -> crate::FitStatus {
        self.status
    }
    fn inliers(&self) -> &[bool] {
        &self.inliers
    }
    fn lam(&self) -> f64 {
        self.lam
    }
    fn robust_scale(&self) -> Option<f64> {
        self.robust_scale
    }
    fn alternatives<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        self.alternatives
            .iter()
            .map(|a| alternative_dict(py, a))
            .collect()
    }
}

/// One alternative solution as a dict: R, t, scale (weak perspective only), coeffs, residual.
fn alternative_dict<'py, L: Placement>(
    py: Python<'py>,
    a: &Alternative<L>,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("R", matrix_to_py(py, &a.rotation))?;
    d.set_item("t", a.placement.translation().to_vec().into_pyarray(py))?;
    if let Some(s) = a.placement.scale() {
        d.set_item("scale", s)?;
    }
    d.set_item("coeffs", a.coeffs.to_vec().into_pyarray(py))?;
    d.set_item("residual", a.residual)?;
    Ok(d)
}

/// The pose of one fit, weak or full perspective (``projection`` says which).
///
/// Weak perspective (``projection == "weak"``): ``keypoints ≈ scale * R[:2] @ S(coeffs) + t``, with
/// ``t`` (2,) the image position of the model origin in px. Full perspective (``"full"``):
/// ``X_cam = R @ S(coeffs) + t``, with ``t`` (3,) in the model's units, plus ``depths`` and
/// ``points_behind_camera``. Reading the other projection's attribute raises AttributeError.
#[pyclass(name = "FitResult", module = "semkp_rs._core", frozen)]
pub struct PyFitResult {
    pub(super) fit: AnyFit,
}

impl PyFitResult {
    fn pose(&self) -> &dyn PoseFit {
        match &self.fit {
            AnyFit::Weak(f) => f,
            AnyFit::Full(f) => f,
        }
    }

    fn is_weak(&self) -> bool {
        matches!(self.fit, AnyFit::Weak(_))
    }

    /// The full-perspective fit, or the AttributeError of reading `what` from a weak one.
    fn full(&self, what: &str) -> PyResult<&FullPerspectiveFit> {
        match &self.fit {
            AnyFit::Full(f) => Ok(f),
            AnyFit::Weak(_) => Err(no_such("result", true, what)),
        }
    }
}

#[pymethods]
impl PyFitResult {
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Reduced<'py>> {
        // The projection travels with the fit (serde's enum tag).
        reduce(slf.as_any(), "FitResult", &slf.get().fit)
    }
    /// Rebuild a pickled result (the inverse of ``__reduce__``).
    #[staticmethod]
    fn _from_pickle(data: &[u8]) -> PyResult<Self> {
        decode("FitResult", data).map(|fit| Self { fit })
    }
    /// The projection of the fit: "weak" or "full".
    #[getter]
    fn projection(&self) -> &'static str {
        projection_name(self.is_weak())
    }
    #[getter(R)]
    fn rotation<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        matrix_to_py(py, self.pose().rotation())
    }
    /// (2,) px under weak perspective, (3,) in the model's units under full perspective.
    #[getter]
    fn t<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.pose().translation().to_vec().into_pyarray(py)
    }
    /// Pixels per model unit (weak perspective only).
    #[getter]
    fn scale(&self) -> PyResult<f64> {
        match &self.fit {
            AnyFit::Weak(f) => Ok(f.projection.scale),
            AnyFit::Full(_) => Err(no_such("result", false, "scale")),
        }
    }
    #[getter]
    fn coeffs<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.pose().coeffs().to_vec().into_pyarray(py)
    }
    /// Camera-frame depth of every model keypoint (full perspective only).
    #[getter]
    fn depths<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        Ok(self
            .full("depths")?
            .projection
            .depths
            .clone()
            .into_pyarray(py))
    }
    /// Weighted keypoints at depth <= 0, a rejected solution when non-zero (full perspective
    /// only).
    #[getter]
    fn points_behind_camera(&self) -> PyResult<usize> {
        Ok(self
            .full("points_behind_camera")?
            .projection
            .points_behind_camera)
    }
    #[getter]
    fn residual(&self) -> f64 {
        self.pose().residual()
    }
    #[getter]
    fn iterations(&self) -> usize {
        self.pose().iterations()
    }
    #[getter]
    fn converged(&self) -> bool {
        self.pose().converged()
    }
    /// Why the fit stopped: "converged", "max_iterations", "stalled", "no_descent" or
    /// "points_behind_camera".
    #[getter]
    fn status(&self) -> &'static str {
        self.pose().status().as_str()
    }
    /// Per keypoint, (p,) bool: kept by the robust loss (every weighted keypoint when it is off).
    #[getter]
    fn inliers<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<bool>> {
        self.pose().inliers().to_vec().into_pyarray(py)
    }
    /// The prior weight λ (px²) the fit ended with: the estimated noise variance when lam=None.
    #[getter]
    fn lam(&self) -> f64 {
        self.pose().lam()
    }
    /// The inlier threshold in px (for a keypoint of weight 1); None with robust=False.
    #[getter]
    fn robust_scale(&self) -> Option<f64> {
        self.pose().robust_scale()
    }
    /// Other solutions worth knowing (the depth reversal of a planar or ambiguous shape, within 4×
    /// of the winner's residual — always for planar shapes — and more than 1° from it): dicts with
    /// R, t, coeffs, residual (comparable to ``residual``) and, under weak perspective, scale.
    #[getter]
    fn alternatives<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        self.pose().alternatives(py)
    }
    fn __repr__(&self) -> String {
        let pose = match &self.fit {
            AnyFit::Weak(f) => format!("scale={:.6}", f.projection.scale),
            AnyFit::Full(f) => {
                let t = f.projection.translation;
                format!("t=[{:.6}, {:.6}, {:.6}]", t.x, t.y, t.z)
            }
        };
        let f = self.pose();
        format!(
            "FitResult({} perspective, {pose}, residual={:.6}, iterations={}, status={})",
            self.projection(),
            f.residual(),
            f.iterations(),
            f.status()
        )
    }
}

/// Results of a batch, as stacked arrays; `result[i]` gives one instance's result.
#[pyclass(name = "BatchResult", module = "semkp_rs._core", frozen)]
pub struct PyBatchResult {
    pub(super) fits: BatchFits,
}

impl PyBatchResult {
    fn each(&self) -> Vec<&dyn PoseFit> {
        match &self.fits {
            BatchFits::Weak(f) => f.iter().map(|x| x as &dyn PoseFit).collect(),
            BatchFits::Full(f) => f.iter().map(|x| x as &dyn PoseFit).collect(),
        }
    }

    fn is_weak(&self) -> bool {
        matches!(self.fits, BatchFits::Weak(_))
    }

    /// Row `i` of every fit, `width` values each, as an `(n, width)` (or `(n, 3, 3)`) array.
    fn stack<'py>(
        &self,
        py: Python<'py>,
        shape: &[usize],
        row: impl Fn(&dyn PoseFit) -> Vec<f64>,
    ) -> Bound<'py, PyArrayDyn<f64>> {
        let fits = self.each();
        let mut dims = vec![fits.len()];
        dims.extend_from_slice(shape);
        let data: Vec<f64> = fits.iter().flat_map(|f| row(*f)).collect();
        Array::from_shape_vec(IxDyn(&dims), data)
            .expect("every row has the same width")
            .into_pyarray(py)
    }
}

#[pymethods]
impl PyBatchResult {
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Reduced<'py>> {
        // The projection travels with the fits (serde's enum tag).
        reduce(slf.as_any(), "BatchResult", &slf.get().fits)
    }
    /// Rebuild a pickled batch (the inverse of ``__reduce__``).
    #[staticmethod]
    fn _from_pickle(data: &[u8]) -> PyResult<Self> {
        decode("BatchResult", data).map(|fits| Self { fits })
    }
    fn __len__(&self) -> usize {
        match &self.fits {
            BatchFits::Weak(f) => f.len(),
            BatchFits::Full(f) => f.len(),
        }
    }
    /// Instance ``index``'s FitResult (negative indices count from the end).
    fn __getitem__(&self, index: isize) -> PyResult<PyFitResult> {
        let n = self.__len__() as isize;
        let i = if index < 0 { index + n } else { index };
        if i < 0 || i >= n {
            return Err(pyo3::exceptions::PyIndexError::new_err(format!(
                "index {index} out of range for a batch of {n}"
            )));
        }
        let i = i as usize;
        let fit = match &self.fits {
            BatchFits::Weak(f) => AnyFit::Weak(f[i].clone()),
            BatchFits::Full(f) => AnyFit::Full(f[i].clone()),
        };
        Ok(PyFitResult { fit })
    }
    /// The projection of every fit: "weak" or "full".
    #[getter]
    fn projection(&self) -> &'static str {
        projection_name(self.is_weak())
    }
    /// Rotations, (n, 3, 3).
    #[getter(R)]
    fn rotation<'py>(&self, py: Python<'py>) -> Bound<'py, PyArrayDyn<f64>> {
        self.stack(py, &[3, 3], |f| {
            f.rotation().transpose().as_slice().to_vec()
        })
    }
    /// Translations, (n, 2) for weak perspective, (n, 3) for full perspective.
    #[getter]
    fn t<'py>(&self, py: Python<'py>) -> Bound<'py, PyArrayDyn<f64>> {
        let dim = if self.is_weak() { 2 } else { 3 };
        self.stack(py, &[dim], |f| f.translation().to_vec())
    }
    /// Weak-perspective scales, (n,); a full-perspective batch has none and raises.
    #[getter]
    fn scale<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        match &self.fits {
            BatchFits::Weak(f) => {
                Ok(Array1::from_iter(f.iter().map(|x| x.projection.scale)).into_pyarray(py))
            }
            BatchFits::Full(_) => Err(no_such("batch", false, "scale")),
        }
    }
    /// Shape coefficients, (n, k).
    #[getter]
    fn coeffs<'py>(&self, py: Python<'py>) -> Bound<'py, PyArrayDyn<f64>> {
        let k = self.each().first().map_or(0, |f| f.coeffs().len());
        self.stack(py, &[k], |f| f.coeffs().to_vec())
    }
    #[getter]
    fn residual<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        let r: Vec<f64> = self.each().iter().map(|f| f.residual()).collect();
        r.into_pyarray(py)
    }
    #[getter]
    fn iterations<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<u64>> {
        let it: Vec<u64> = self.each().iter().map(|f| f.iterations() as u64).collect();
        it.into_pyarray(py)
    }
    #[getter]
    fn converged<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<bool>> {
        let c: Vec<bool> = self.each().iter().map(|f| f.converged()).collect();
        c.into_pyarray(py)
    }
    /// Stop reasons, (n,) str (see ``FitResult.status``).
    #[getter]
    fn status<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let names: Vec<&str> = self.each().iter().map(|f| f.status().as_str()).collect();
        py.import("numpy")?.call_method1("array", (names,))
    }
    /// Robust inlier flags, (n, p) bool.
    #[getter]
    fn inliers<'py>(&self, py: Python<'py>) -> Bound<'py, PyArrayDyn<bool>> {
        let fits = self.each();
        let p = fits.first().map_or(0, |f| f.inliers().len());
        let data: Vec<bool> = fits.iter().flat_map(|f| f.inliers().to_vec()).collect();
        Array::from_shape_vec(IxDyn(&[fits.len(), p]), data)
            .expect("every fit has p flags")
            .into_pyarray(py)
    }
    fn __repr__(&self) -> String {
        format!(
            "BatchResult({} perspective, n={})",
            self.projection(),
            self.__len__()
        )
    }
}
