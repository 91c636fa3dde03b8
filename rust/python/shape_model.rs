//! `ShapeModel`: the deformable shape model, built directly or by PCA.

use numpy::ndarray::{Array2, Array3};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3};
use pyo3::prelude::*;

use super::convert::{checked_array, points3, real_array, shape_str};
use super::errors::{to_py, ShapeModelError};
use super::pickling::{decode, reduce, Reduced};
use crate::{Components, ShapeModel};

/// A deformable shape model ``S(c) = mean + Σ c_i basis[i]``.
///
/// Args:
///     mean: (p, 3) keypoints, p >= 4, not collinear.
///     basis: optional (k, p, 3) deformation modes.
///     keypoint_names: optional p names.
///     coeff_std: optional (k,) population spread of each coefficient (> 0): the prior is
///         c_i ~ N(0, coeff_std_i²); default 1 (the modes as given are one standard deviation).
///
/// Raises:
///     ShapeModelError: a malformed or degenerate mean or basis, or names of the wrong count.
///     InvalidParameterError: a bad ``coeff_std``.
#[pyclass(name = "ShapeModel", module = "semkp_rs._core", frozen)]
pub struct PyShapeModel {
    pub(super) inner: ShapeModel,
}

#[pymethods]
impl PyShapeModel {
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Reduced<'py>> {
        reduce(slf.as_any(), "ShapeModel", &slf.get().inner)
    }

    /// Rebuild a pickled model (the inverse of ``__reduce__``), checked again.
    #[staticmethod]
    fn _from_pickle(data: &[u8]) -> PyResult<Self> {
        let inner: ShapeModel = decode("ShapeModel", data)?;
        inner.check().map_err(to_py)?;
        Ok(Self { inner })
    }

    /// The same model with its keypoints in another order.
    ///
    /// Args:
    ///     order: a permutation of ``range(num_keypoints)``; keypoint ``j`` of the result is
    ///         keypoint ``order[j]`` of this model.
    ///
    /// Returns:
    ///     ShapeModel: mean, modes, names and ``kept_keypoints`` permuted; ``coeff_std``,
    ///     ``explained_variance`` and ``scale`` kept.
    ///
    /// Raises:
    ///     ShapeModelError: ``order`` is not a permutation.
    fn reordered(&self, order: Vec<usize>) -> PyResult<Self> {
        Ok(Self {
            inner: self.inner.reordered(&order).map_err(to_py)?,
        })
    }

    #[new]
    #[pyo3(signature = (mean, basis=None, keypoint_names=None, coeff_std=None))]
    fn new(
        py: Python<'_>,
        mean: &Bound<'_, PyAny>,
        basis: Option<&Bound<'_, PyAny>>,
        keypoint_names: Option<Vec<String>>,
        coeff_std: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let (m, shape) = checked_array(py, mean, "mean", &[None, Some(3)], "(p, 3)")
            .map_err(|e| ShapeModelError::new_err(e.value(py).to_string()))?;
        let p = shape[0];
        let modes = match basis {
            Some(b) if !b.is_none() => {
                let (bd, bs) = checked_array(
                    py,
                    b,
                    "basis",
                    &[None, Some(p), Some(3)],
                    &format!("(k, {p}, 3) to match mean (p={p})"),
                )
                .map_err(|e| ShapeModelError::new_err(e.value(py).to_string()))?;
                (0..bs[0])
                    .map(|i| points3(&bd[i * p * 3..(i + 1) * p * 3]))
                    .collect()
            }
            _ => Vec::new(),
        };
        let mut model = ShapeModel::new(points3(&m), modes).map_err(to_py)?;
        if let Some(names) = keypoint_names {
            model = model.with_keypoint_names(names).map_err(to_py)?;
        }
        if let Some(std) = coeff_std.filter(|s| !s.is_none()) {
            let k = model.num_components();
            let (v, _) = checked_array(py, std, "coeff_std", &[Some(k)], &format!("({k},)"))?;
            model = model.with_coeff_std(v).map_err(to_py)?;
        }
        Ok(Self { inner: model })
    }

    /// PCA over CAD instances, keypoints missing from any instance dropped.
    ///
    /// Args:
    ///     instances: (n, p, 3), NaN marking a missing keypoint.
    ///     n_components: the number of modes to keep (None: by ``variance``).
    ///     variance: keep the fewest modes explaining this fraction, in (0, 1].
    ///     keypoint_names: optional p names (the kept ones are kept).
    ///
    /// Returns:
    ///     ShapeModel: normalised units (``scale`` converts back), modes one standard deviation
    ///     long, ``explained_variance`` and ``kept_keypoints`` set.
    ///
    /// Raises:
    ///     ShapeModelError: bad shape, too few common keypoints, a degenerate instance.
    ///     InvalidParameterError: ``variance`` out of (0, 1] or too many ``n_components``.
    #[staticmethod]
    #[pyo3(signature = (instances, n_components=None, variance=0.95, keypoint_names=None))]
    fn from_instances(
        py: Python<'_>,
        instances: &Bound<'_, PyAny>,
        n_components: Option<i64>,
        variance: f64,
        keypoint_names: Option<Vec<String>>,
    ) -> PyResult<Self> {
        let (data, shape) = real_array(py, instances, "instances")?;
        if shape.len() != 3 || shape[2] != 3 {
            return Err(ShapeModelError::new_err(format!(
                "instances must have shape (n, p, 3), got {}",
                shape_str(&shape)
            )));
        }
        let components = match n_components {
            Some(k) if k < 0 => {
                return Err(ShapeModelError::new_err(format!(
                    "n_components must be >= 0, got {k}"
                )))
            }
            Some(k) => Components::Count(k as usize),
            None => Components::Variance(variance),
        };
        if let Some(names) = &keypoint_names {
            if names.len() != shape[1] {
                return Err(ShapeModelError::new_err(format!(
                    "{} keypoint names given for {} keypoints",
                    names.len(),
                    shape[1]
                )));
            }
        }
        let (n, p) = (shape[0], shape[1]);
        let mut model = py
            .detach(|| ShapeModel::from_instances(&data, n, p, components))
            .map_err(to_py)?;
        if let Some(names) = keypoint_names {
            let kept: Vec<String> = model
                .kept_keypoints()
                .iter()
                .map(|&j| names[j].clone())
                .collect();
            model = model.with_keypoint_names(kept).map_err(to_py)?;
        }
        Ok(Self { inner: model })
    }

    /// Mean shape, (p, 3).
    #[getter]
    fn mean<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let m = self.inner.mean();
        Array2::from_shape_fn((m.len(), 3), |(j, a)| m[j][a]).into_pyarray(py)
    }

    /// Deformation modes, (k, p, 3).
    #[getter]
    fn basis<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray3<f64>> {
        let (k, p) = (self.inner.num_components(), self.inner.num_keypoints());
        Array3::from_shape_fn((k, p, 3), |(i, j, a)| self.inner.mode(i)[j][a]).into_pyarray(py)
    }

    /// Fraction of the instances' variance each mode explains, (k,); empty if given directly.
    #[getter]
    fn explained_variance<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.explained_variance().to_vec().into_pyarray(py)
    }

    /// Population standard deviation of each coefficient, (k,): the prior is c_i ~ N(0, std_i²).
    /// 1 for a PCA model (its modes are one standard deviation long) and, unless stated, for a
    /// given basis.
    #[getter]
    fn coeff_std<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.coeff_std().to_vec().into_pyarray(py)
    }

    #[getter]
    fn keypoint_names(&self) -> Option<Vec<String>> {
        self.inner.keypoint_names().map(|n| n.to_vec())
    }

    /// Model units × scale = the instances' units (1.0 for a model given directly).
    #[getter]
    fn scale(&self) -> f64 {
        self.inner.scale()
    }

    /// Indices of the instance keypoints the model kept.
    #[getter]
    fn kept_keypoints(&self) -> Vec<usize> {
        self.inner.kept_keypoints().to_vec()
    }

    #[getter]
    fn num_keypoints(&self) -> usize {
        self.inner.num_keypoints()
    }

    #[getter]
    fn num_components(&self) -> usize {
        self.inner.num_components()
    }

    /// The shape `S(c)`, (p, 3).
    fn shape<'py>(
        &self,
        py: Python<'py>,
        coeffs: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let k = self.inner.num_components();
        let (c, _) = checked_array(py, coeffs, "coeffs", &[Some(k)], &format!("({k},)"))?;
        let p = self.inner.num_keypoints();
        Ok(Array2::from_shape_fn((p, 3), |(j, a)| self.inner.point(j, &c)[a]).into_pyarray(py))
    }

    fn __repr__(&self) -> String {
        format!(
            "ShapeModel(num_keypoints={}, num_components={})",
            self.inner.num_keypoints(),
            self.inner.num_components()
        )
    }
}
