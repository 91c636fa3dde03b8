//! Fit results: one weak- or full-perspective result, and a batch of them as stacked arrays.

use nalgebra::Matrix3;
use numpy::ndarray::{Array, Array1, IxDyn};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayDyn};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use super::convert::matrix_to_py;
use super::pickling::{decode, reduce, Reduced};
use crate::fit::{Fit, FullPerspectiveFit, Projection, WeakPerspectiveFit};

/// A single-fit result class: the getters both kinds of fit share, written once, plus `$extra`.
macro_rules! pose_result {
    ($(#[$meta:meta])* $class:ident, $name:literal, $fit:ty, { $($extra:tt)* }) => {
        $(#[$meta])*
        #[pyclass(name = $name, module = "semkp_rs._core", frozen)]
        pub struct $class {
            pub(super) fit: $fit,
        }

        #[pymethods]
        impl $class {
            fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Reduced<'py>> {
                reduce(slf.as_any(), $name, &slf.get().fit)
            }
            /// Rebuild a pickled result (the inverse of ``__reduce__``).
            #[staticmethod]
            fn _from_pickle(data: &[u8]) -> PyResult<Self> {
                Ok(Self { fit: decode($name, data)? })
            }
            #[getter(R)]
            fn rotation<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
                matrix_to_py(py, &self.fit.rotation)
            }
            #[getter]
            fn t<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
                self.fit.projection.translation().to_vec().into_pyarray(py)
            }
            #[getter]
            fn coeffs<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
                self.fit.coeffs.clone().into_pyarray(py)
            }
            #[getter]
            fn residual(&self) -> f64 {
                self.fit.residual
            }
            #[getter]
            fn iterations(&self) -> usize {
                self.fit.iterations
            }
            #[getter]
            fn converged(&self) -> bool {
                self.fit.converged()
            }
            /// Why the fit stopped: "converged", "max_iterations", "stalled", "no_descent" or
            /// "points_behind_camera".
            #[getter]
            fn status(&self) -> &'static str {
                self.fit.status.as_str()
            }
            /// Per keypoint, (p,) bool: kept by the robust loss (every weighted keypoint when it
            /// is off).
            #[getter]
            fn inliers<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<bool>> {
                self.fit.inliers.clone().into_pyarray(py)
            }
            /// The prior weight λ (px²) the fit ended with: the estimated noise variance when
            /// lam=None.
            #[getter]
            fn lam(&self) -> f64 {
                self.fit.lam
            }
            /// The inlier threshold in px (for a keypoint of weight 1); None with robust=False.
            #[getter]
            fn robust_scale(&self) -> Option<f64> {
                self.fit.robust_scale
            }
            $($extra)*
        }
    };
}

/// One alternative solution as the dict ``alternatives`` lists (``scale`` for weak perspective).
fn alternative_dict<'py>(
    py: Python<'py>,
    rotation: &Matrix3<f64>,
    translation: &[f64],
    scale: Option<f64>,
    coeffs: &[f64],
    residual: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("R", matrix_to_py(py, rotation))?;
    d.set_item("t", translation.to_vec().into_pyarray(py))?;
    if let Some(s) = scale {
        d.set_item("scale", s)?;
    }
    d.set_item("coeffs", coeffs.to_vec().into_pyarray(py))?;
    d.set_item("residual", residual)?;
    Ok(d)
}

pose_result!(
    /// Weak-perspective pose: `keypoints ≈ scale * R[:2] @ S(coeffs) + t`.
    PyWeakPerspectiveResult, "WeakPerspectiveResult", WeakPerspectiveFit, {
        #[getter]
        fn scale(&self) -> f64 {
            self.fit.projection.scale
        }
        /// Other solutions worth knowing (the depth reversal of a planar or ambiguous shape,
        /// within 4× of the winner's residual and more than 1° from it): dicts with R, t, scale,
        /// coeffs and residual (comparable to ``residual``).
        #[getter]
        fn alternatives<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
            self.fit
                .alternatives
                .iter()
                .map(|a| {
                    let (t, s) = (a.placement.translation.as_slice(), a.placement.scale);
                    alternative_dict(py, &a.rotation, t, Some(s), &a.coeffs, a.residual)
                })
                .collect()
        }
        fn __repr__(&self) -> String {
            format!(
                "WeakPerspectiveResult(scale={:.6}, residual={:.6}, iterations={}, status={})",
                self.fit.projection.scale, self.fit.residual, self.fit.iterations, self.fit.status
            )
        }
    }
);

pose_result!(
    /// Full-perspective pose: `X_cam = R @ S(coeffs) + t`.
    PyFullPerspectiveResult, "FullPerspectiveResult", FullPerspectiveFit, {
        #[getter]
        fn depths<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
            self.fit.projection.depths.clone().into_pyarray(py)
        }
        #[getter]
        fn points_behind_camera(&self) -> usize {
            self.fit.projection.points_behind_camera
        }
        /// The other refined solution (the planar or depth-reversal ambiguity) when its residual
        /// is within 4× of the winner's (always for planar shapes) and it is more than 1° from
        /// it: dicts with R, t, coeffs and residual.
        #[getter]
        fn alternatives<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
            self.fit
                .alternatives
                .iter()
                .map(|a| {
                    let t = a.placement.as_slice();
                    alternative_dict(py, &a.rotation, t, None, &a.coeffs, a.residual)
                })
                .collect()
        }
        fn __repr__(&self) -> String {
            let t = self.fit.projection.translation;
            format!(
                "FullPerspectiveResult(t=[{:.6}, {:.6}, {:.6}], residual={:.6}, iterations={}, status={})",
                t.x, t.y, t.z, self.fit.residual, self.fit.iterations, self.fit.status
            )
        }
    }
);

/// The fields both kinds of fit share, so a batch's stacked arrays are built one way.
trait PoseFit {
    fn rotation(&self) -> &Matrix3<f64>;
    fn translation(&self) -> &[f64];
    fn coeffs(&self) -> &[f64];
    fn residual(&self) -> f64;
    fn iterations(&self) -> usize;
    fn converged(&self) -> bool;
    fn status(&self) -> crate::FitStatus;
    fn inliers(&self) -> &[bool];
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
}

#[derive(serde::Serialize, serde::Deserialize)]
pub(super) enum BatchFits {
    Weak(Vec<WeakPerspectiveFit>),
    Full(Vec<FullPerspectiveFit>),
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
        // The kind of fit travels with the fits (serde's enum tag).
        reduce(slf.as_any(), "BatchResult", &slf.get().fits)
    }

    /// Rebuild a pickled batch (the inverse of ``__reduce__``).
    #[staticmethod]
    fn _from_pickle(data: &[u8]) -> PyResult<Self> {
        Ok(Self {
            fits: decode("BatchResult", data)?,
        })
    }

    fn __len__(&self) -> usize {
        match &self.fits {
            BatchFits::Weak(f) => f.len(),
            BatchFits::Full(f) => f.len(),
        }
    }
    fn __getitem__(&self, py: Python<'_>, index: isize) -> PyResult<Py<PyAny>> {
        let n = self.__len__() as isize;
        let i = if index < 0 { index + n } else { index };
        if i < 0 || i >= n {
            return Err(pyo3::exceptions::PyIndexError::new_err(format!(
                "index {index} out of range for a batch of {n}"
            )));
        }
        let i = i as usize;
        Ok(match &self.fits {
            BatchFits::Weak(f) => {
                Py::new(py, PyWeakPerspectiveResult { fit: f[i].clone() })?.into_any()
            }
            BatchFits::Full(f) => {
                Py::new(py, PyFullPerspectiveResult { fit: f[i].clone() })?.into_any()
            }
        })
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
        let dim = match self.fits {
            BatchFits::Weak(_) => 2,
            BatchFits::Full(_) => 3,
        };
        self.stack(py, &[dim], |f| f.translation().to_vec())
    }
    /// Weak-perspective scales, (n,); a full-perspective batch has none and raises.
    #[getter]
    fn scale<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        match &self.fits {
            BatchFits::Weak(f) => {
                Ok(Array1::from_iter(f.iter().map(|x| x.projection.scale)).into_pyarray(py))
            }
            BatchFits::Full(_) => Err(pyo3::exceptions::PyAttributeError::new_err(
                "a full-perspective batch has no scale",
            )),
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
    /// Stop reasons, (n,) str (see ``WeakPerspectiveResult.status``).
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
        let kind = match self.fits {
            BatchFits::Weak(_) => "weak",
            BatchFits::Full(_) => "full",
        };
        format!("BatchResult({kind} perspective, n={})", self.__len__())
    }
}
