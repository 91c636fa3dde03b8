//! `FitOptions`: the fits' scalar options, validated once when built (by the core's own check),
//! then handed to any number of fits; and the one rule that turns a fit's arguments into options.

use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};

use super::convert::{lam_arg, max_iter_arg, options, robust_arg, robust_scale_arg, tol_arg};
use super::errors::InvalidParameterError;
use crate::{FitOptions, Prior, Robust};

/// The defaults of the fits' signatures (and of `FitOptions()`).
pub(super) const DEFAULT_MAX_ITER: i64 = 200;
pub(super) const DEFAULT_TOL: f64 = 1e-8;

/// The fits' options, checked once (an estimator builds one and passes it to every fit).
///
/// Args:
///     lam: prior weight λ in px² (None: estimated from the residuals).
///     max_iter: cap on the iterations of one start (>= 1).
///     tol: unit-free gradient tolerance (0 runs to ``max_iter``).
///     robust: drop keypoints no pose explains; False for plain weighted least squares.
///     robust_scale: the inlier threshold in px for a keypoint of weight 1 (None: 0.4 × the
///         keypoints' RMS spread); only with ``robust=True``.
///
/// Raises:
///     InvalidParameterError: an option out of its domain, named.
#[pyclass(frozen, name = "FitOptions", module = "semkp_rs")]
#[derive(Clone)]
pub struct PyFitOptions {
    pub(super) inner: FitOptions,
}

#[pymethods]
impl PyFitOptions {
    #[new]
    #[pyo3(signature = (lam=None, max_iter=DEFAULT_MAX_ITER, tol=DEFAULT_TOL, *, robust=true, robust_scale=None))]
    fn new(
        #[pyo3(from_py_with = lam_arg)] lam: Option<f64>,
        #[pyo3(from_py_with = max_iter_arg)] max_iter: i64,
        #[pyo3(from_py_with = tol_arg)] tol: f64,
        #[pyo3(from_py_with = robust_arg)] robust: bool,
        #[pyo3(from_py_with = robust_scale_arg)] robust_scale: Option<f64>,
    ) -> PyResult<Self> {
        Ok(Self {
            inner: options(lam, max_iter, tol, robust, robust_scale)?,
        })
    }

    /// The fixed prior weight λ (px²), or None when it is estimated.
    #[getter]
    fn lam(&self) -> Option<f64> {
        match self.inner.lam {
            Prior::Fixed(l) => Some(l),
            Prior::Auto => None,
        }
    }

    #[getter]
    fn max_iter(&self) -> usize {
        self.inner.max_iter
    }

    #[getter]
    fn tol(&self) -> f64 {
        self.inner.tol
    }

    #[getter]
    fn robust(&self) -> bool {
        !matches!(self.inner.robust, Robust::Off)
    }

    /// The fixed inlier threshold (px), or None (automatic, or not robust).
    #[getter]
    fn robust_scale(&self) -> Option<f64> {
        match self.inner.robust {
            Robust::Scale(c) => Some(c),
            _ => None,
        }
    }

    /// These options with the named ones changed (``lam``, ``max_iter``, ``tol``, ``robust``,
    /// ``robust_scale``), checked as the constructor checks them; the others are kept, so an
    /// option added to the fits is never dropped by a copy. ``robust=False`` without a
    /// ``robust_scale`` leaves the scale out (it applies only to the robust loss).
    ///
    /// Raises:
    ///     InvalidParameterError: an unknown name, or a value out of its domain.
    #[pyo3(signature = (**changes))]
    fn replace(&self, changes: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let (mut lam, mut max_iter, mut tol) =
            (self.lam(), self.inner.max_iter as i64, self.inner.tol);
        let (mut robust, mut robust_scale) = (self.robust(), self.robust_scale());
        let mut scale_given = false;
        if let Some(changes) = changes {
            for (key, value) in changes.iter() {
                let name: String = key.extract()?;
                match name.as_str() {
                    "lam" => lam = lam_arg(&value)?,
                    "max_iter" => max_iter = max_iter_arg(&value)?,
                    "tol" => tol = tol_arg(&value)?,
                    "robust" => robust = robust_arg(&value)?,
                    "robust_scale" => {
                        robust_scale = robust_scale_arg(&value)?;
                        scale_given = true;
                    }
                    other => {
                        return Err(InvalidParameterError::new_err(format!(
                            "FitOptions has no option {other:?} (it has lam, max_iter, tol, robust, robust_scale)"
                        )))
                    }
                }
            }
        }
        if !robust && !scale_given {
            robust_scale = None;
        }
        Ok(Self {
            inner: options(lam, max_iter, tol, robust, robust_scale)?,
        })
    }

    fn __eq__(&self, other: &Bound<'_, PyAny>) -> bool {
        other
            .cast::<PyFitOptions>()
            .is_ok_and(|o| o.get().inner == self.inner)
    }

    fn __hash__(&self) -> u64 {
        use std::hash::{Hash, Hasher};
        let mut h = std::collections::hash_map::DefaultHasher::new();
        self.lam().map(f64::to_bits).hash(&mut h);
        self.inner.max_iter.hash(&mut h);
        self.inner.tol.to_bits().hash(&mut h);
        self.robust().hash(&mut h);
        self.robust_scale().map(f64::to_bits).hash(&mut h);
        h.finish()
    }

    fn __repr__(&self) -> String {
        let opt = |v: Option<f64>| v.map_or("None".to_string(), |x| format!("{x:?}"));
        format!(
            "FitOptions(lam={}, max_iter={}, tol={:?}, robust={}, robust_scale={})",
            opt(self.lam()),
            self.inner.max_iter,
            self.inner.tol,
            if self.robust() { "True" } else { "False" },
            opt(self.robust_scale()),
        )
    }

    /// Pickling rebuilds through the constructor, so an unpickled value is checked again.
    fn __getnewargs_ex__<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<(Bound<'py, PyTuple>, Bound<'py, PyDict>)> {
        let args = (self.lam(), self.inner.max_iter, self.inner.tol).into_pyobject(py)?;
        let kwargs = PyDict::new(py);
        kwargs.set_item("robust", self.robust())?;
        kwargs.set_item("robust_scale", self.robust_scale())?;
        Ok((args, kwargs))
    }
}

/// A fit's options: ``options`` when given (then every scalar option must be left at its
/// default: one source of truth), else the scalars, checked.
pub(super) fn resolve(
    given: Option<PyRef<'_, PyFitOptions>>,
    lam: Option<f64>,
    max_iter: i64,
    tol: f64,
    robust: bool,
    robust_scale: Option<f64>,
) -> PyResult<FitOptions> {
    match given {
        None => options(lam, max_iter, tol, robust, robust_scale),
        Some(o) => {
            let defaults = lam.is_none()
                && max_iter == DEFAULT_MAX_ITER
                && tol == DEFAULT_TOL
                && robust
                && robust_scale.is_none();
            if !defaults {
                return Err(InvalidParameterError::new_err(
                    "give either options= or lam/max_iter/tol/robust/robust_scale, not both",
                ));
            }
            Ok(o.inner)
        }
    }
}
