//! pyo3 bindings: numpy in, numpy out, core errors mapped to a typed exception hierarchy.
//! Nothing else lives here; every computation is in the core.

use nalgebra::{Matrix3, Vector2, Vector3};
use numpy::ndarray::{Array, Array1, Array2, Array3, IxDyn};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods,
    PyUntypedArrayMethods,
};
use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::batch::{fit_full_perspective_batch, fit_weak_perspective_batch};
use crate::full_perspective::{fit_full_perspective, FullPerspectiveFit};
use crate::weak_perspective::{fit_weak_perspective, WeakPerspectiveFit};
use crate::{rotation, Components, FitError as CoreError, FitOptions, Prior, Robust, ShapeModel};

create_exception!(
    semkp_rs,
    SemkpError,
    PyValueError,
    "Base of every semkp error (a ValueError)."
);
create_exception!(
    semkp_rs,
    ShapeModelError,
    SemkpError,
    "A shape model that cannot be built or used."
);
create_exception!(semkp_rs, FitError, SemkpError, "A fit rejected its input.");
create_exception!(
    semkp_rs,
    InvalidInputError,
    FitError,
    "An array of the wrong shape or dtype, or with NaN/inf."
);
create_exception!(
    semkp_rs,
    InvalidWeightsError,
    FitError,
    "Negative weights, all-zero weights or fewer than 4 positive."
);
create_exception!(
    semkp_rs,
    DegenerateInputError,
    FitError,
    "Collinear or coincident keypoints (2D) or model points (3D)."
);
create_exception!(
    semkp_rs,
    InvalidIntrinsicsError,
    FitError,
    "K is not a valid pinhole camera matrix."
);
create_exception!(
    semkp_rs,
    InvalidParameterError,
    FitError,
    "A scalar option (lam, tol, max_iter, R0, ...) out of its domain."
);

fn to_py(err: CoreError) -> PyErr {
    let msg = err.to_string();
    match err {
        CoreError::Shape { .. } | CoreError::NonFinite { .. } => InvalidInputError::new_err(msg),
        CoreError::NegativeWeight { .. }
        | CoreError::AllZeroWeights
        | CoreError::TooFewKeypoints { .. } => InvalidWeightsError::new_err(msg),
        CoreError::DegenerateKeypoints
        | CoreError::DegenerateShape
        | CoreError::IllConditioned(_) => DegenerateInputError::new_err(msg),
        CoreError::InvalidIntrinsics(_) => InvalidIntrinsicsError::new_err(msg),
        CoreError::InvalidShapeModel(_) => ShapeModelError::new_err(msg),
        CoreError::InvalidParameter { .. } => InvalidParameterError::new_err(msg),
    }
}

/// A real numeric array (or nested sequence) as float64 values in C order, with its shape.
fn real_array(
    py: Python<'_>,
    obj: &Bound<'_, PyAny>,
    name: &str,
) -> PyResult<(Vec<f64>, Vec<usize>)> {
    // A float64 ndarray, the common case, is copied out directly; anything else goes through numpy.
    if let Ok(arr) = obj.cast::<PyArrayDyn<f64>>() {
        return Ok(copy_out(arr));
    }
    let np = py.import("numpy")?;
    let arr = np.call_method1("asarray", (obj,)).map_err(|e| {
        InvalidInputError::new_err(format!("{name} is not convertible to an array: {e}"))
    })?;
    let arr = arr.cast_into::<numpy::PyUntypedArray>().map_err(|_| {
        InvalidInputError::new_err(format!("{name} is not convertible to an array"))
    })?;
    let dtype = arr.dtype();
    if !matches!(dtype.kind(), b'f' | b'i' | b'u') {
        return Err(InvalidInputError::new_err(format!(
            "{name} must be a real numeric array (float64 preferred), got dtype {}",
            dtype.str()?
        )));
    }
    let f64_arr = arr.call_method1("astype", ("float64",))?;
    let f64_arr = f64_arr
        .cast_into::<PyArrayDyn<f64>>()
        .map_err(|_| InvalidInputError::new_err(format!("{name} could not be read as float64")))?;
    Ok(copy_out(&f64_arr))
}

/// The values of a float64 array in C order (whatever its strides), and its shape.
fn copy_out(arr: &Bound<'_, PyArrayDyn<f64>>) -> (Vec<f64>, Vec<usize>) {
    let ro = arr.readonly();
    let view = ro.as_array();
    (view.iter().copied().collect(), view.shape().to_vec())
}

fn shape_str(shape: &[usize]) -> String {
    let parts: Vec<String> = shape.iter().map(|s| s.to_string()).collect();
    if parts.len() == 1 {
        format!("({},)", parts[0])
    } else {
        format!("({})", parts.join(", "))
    }
}

/// `obj` as an array whose shape matches `expected` (`None` = any size in that axis).
fn checked_array(
    py: Python<'_>,
    obj: &Bound<'_, PyAny>,
    name: &str,
    expected: &[Option<usize>],
    describe: &str,
) -> PyResult<(Vec<f64>, Vec<usize>)> {
    let (data, shape) = real_array(py, obj, name)?;
    let ok = shape.len() == expected.len()
        && shape
            .iter()
            .zip(expected)
            .all(|(s, e)| e.is_none_or(|e| e == *s));
    if !ok {
        return Err(InvalidInputError::new_err(format!(
            "{name} must have shape {describe}, got {}",
            shape_str(&shape)
        )));
    }
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        return Err(InvalidInputError::new_err(format!(
            "{name} contains a non-finite value (NaN or inf) at flat index {i}"
        )));
    }
    Ok((data, shape))
}

fn points2(data: &[f64]) -> Vec<Vector2<f64>> {
    data.chunks_exact(2)
        .map(|c| Vector2::new(c[0], c[1]))
        .collect()
}

fn points3(data: &[f64]) -> Vec<Vector3<f64>> {
    data.chunks_exact(3)
        .map(|c| Vector3::new(c[0], c[1], c[2]))
        .collect()
}

fn matrix3(py: Python<'_>, obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Matrix3<f64>> {
    let (d, _) = checked_array(py, obj, name, &[Some(3), Some(3)], "(3, 3)")?;
    Ok(Matrix3::from_row_slice(&d))
}

fn matrix_to_py<'py>(py: Python<'py>, m: &Matrix3<f64>) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((3, 3), |(i, j)| m[(i, j)]).into_pyarray(py)
}

fn options(
    lam: Option<f64>,
    max_iter: i64,
    tol: f64,
    robust: bool,
    robust_scale: Option<f64>,
) -> PyResult<FitOptions> {
    if max_iter < 1 {
        return Err(InvalidParameterError::new_err(format!(
            "invalid max_iter: must be >= 1, got {max_iter}"
        )));
    }
    if !robust && robust_scale.is_some() {
        return Err(InvalidParameterError::new_err(
            "invalid robust_scale: given with robust=False, where it has no effect",
        ));
    }
    let opts = FitOptions {
        lam: lam.map_or(Prior::Auto, Prior::Fixed),
        robust: match (robust, robust_scale) {
            (false, _) => Robust::Off,
            (true, None) => Robust::Auto,
            (true, Some(c)) => Robust::Scale(c),
        },
        max_iter: max_iter as usize,
        tol,
    };
    opts.validate().map_err(to_py)?;
    Ok(opts)
}

fn optional_weights(
    py: Python<'_>,
    weights: Option<&Bound<'_, PyAny>>,
    expected: &[Option<usize>],
    describe: &str,
) -> PyResult<Option<Vec<f64>>> {
    match weights {
        None => Ok(None),
        Some(w) if w.is_none() => Ok(None),
        Some(w) => Ok(Some(checked_array(py, w, "weights", expected, describe)?.0)),
    }
}

/// A deformable shape model `S(c) = mean + Σ c_i basis[i]`.
#[pyclass(name = "ShapeModel", module = "semkp_rs._core", frozen)]
pub struct PyShapeModel {
    inner: ShapeModel,
}

#[pymethods]
impl PyShapeModel {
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
        let mut model = ShapeModel::new(points3(&m), modes)
            .map_err(|e| ShapeModelError::new_err(e.to_string()))?;
        if let Some(names) = keypoint_names {
            model = model
                .with_keypoint_names(names)
                .map_err(|e| ShapeModelError::new_err(e.to_string()))?;
        }
        if let Some(std) = coeff_std.filter(|s| !s.is_none()) {
            let k = model.num_components();
            let (v, _) = checked_array(py, std, "coeff_std", &[Some(k)], &format!("({k},)"))?;
            model = model.with_coeff_std(v).map_err(to_py)?;
        }
        Ok(Self { inner: model })
    }

    /// PCA over CAD instances `(n, p, 3)`, NaN marking missing keypoints.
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
            model = model
                .with_keypoint_names(kept)
                .map_err(|e| ShapeModelError::new_err(e.to_string()))?;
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

/// Weak-perspective pose: `keypoints ≈ scale * R[:2] @ S(coeffs) + t`.
#[pyclass(name = "WeakPerspectiveResult", module = "semkp_rs._core", frozen)]
pub struct PyWeakPerspectiveResult {
    fit: WeakPerspectiveFit,
}

#[pymethods]
impl PyWeakPerspectiveResult {
    #[getter(R)]
    fn rotation<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        matrix_to_py(py, &self.fit.rotation)
    }
    #[getter]
    fn t<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        vec![self.fit.translation.x, self.fit.translation.y].into_pyarray(py)
    }
    #[getter]
    fn scale(&self) -> f64 {
        self.fit.scale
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
        self.fit.converged
    }
    /// Why the fit stopped: "converged", "max_iterations", "stalled", "no_descent" or
    /// "points_behind_camera".
    #[getter]
    fn status(&self) -> &'static str {
        self.fit.status.as_str()
    }
    /// Per keypoint, (p,) bool: kept by the robust loss (every weighted keypoint when it is off).
    #[getter]
    fn inliers<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<bool>> {
        self.fit.inliers.clone().into_pyarray(py)
    }
    /// The prior weight λ (px²) the fit ended with: the estimated noise variance when lam=None.
    #[getter]
    fn lam(&self) -> f64 {
        self.fit.lam
    }
    /// The inlier threshold in px (for a keypoint of weight 1); None with robust=False.
    #[getter]
    fn robust_scale(&self) -> Option<f64> {
        self.fit.robust_scale
    }
    /// Other solutions worth knowing (the depth reversal of a planar or ambiguous shape), the
    /// best first: dicts with R, t, scale, coeffs and residual (comparable to ``residual``).
    #[getter]
    fn alternatives<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, pyo3::types::PyDict>>> {
        self.fit
            .alternatives
            .iter()
            .map(|a| {
                let d = pyo3::types::PyDict::new(py);
                d.set_item("R", matrix_to_py(py, &a.rotation))?;
                d.set_item("t", vec![a.translation.x, a.translation.y].into_pyarray(py))?;
                d.set_item("scale", a.scale)?;
                d.set_item("coeffs", a.coeffs.clone().into_pyarray(py))?;
                d.set_item("residual", a.residual)?;
                Ok(d)
            })
            .collect()
    }
    fn __repr__(&self) -> String {
        format!(
            "WeakPerspectiveResult(scale={:.6}, residual={:.6}, iterations={}, status={})",
            self.fit.scale, self.fit.residual, self.fit.iterations, self.fit.status
        )
    }
}

/// Full-perspective pose: `X_cam = R @ S(coeffs) + t`.
#[pyclass(name = "FullPerspectiveResult", module = "semkp_rs._core", frozen)]
pub struct PyFullPerspectiveResult {
    fit: FullPerspectiveFit,
}

#[pymethods]
impl PyFullPerspectiveResult {
    #[getter(R)]
    fn rotation<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        matrix_to_py(py, &self.fit.rotation)
    }
    #[getter]
    fn t<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.fit.translation.as_slice().to_vec().into_pyarray(py)
    }
    #[getter]
    fn coeffs<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.fit.coeffs.clone().into_pyarray(py)
    }
    #[getter]
    fn depths<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.fit.depths.clone().into_pyarray(py)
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
        self.fit.converged
    }
    /// Why the fit stopped: "converged", "max_iterations", "stalled", "no_descent" or
    /// "points_behind_camera".
    #[getter]
    fn status(&self) -> &'static str {
        self.fit.status.as_str()
    }
    /// Per keypoint, (p,) bool: kept by the robust loss (every weighted keypoint when it is off).
    #[getter]
    fn inliers<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<bool>> {
        self.fit.inliers.clone().into_pyarray(py)
    }
    /// The prior weight λ (px²) the fit ended with: the estimated noise variance when lam=None.
    #[getter]
    fn lam(&self) -> f64 {
        self.fit.lam
    }
    /// The inlier threshold in px (for a keypoint of weight 1); None with robust=False.
    #[getter]
    fn robust_scale(&self) -> Option<f64> {
        self.fit.robust_scale
    }
    /// The other refined solution (the planar or depth-reversal ambiguity) when its residual is
    /// within 4× of the winner's: dicts with R, t, coeffs and residual.
    #[getter]
    fn alternatives<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, pyo3::types::PyDict>>> {
        self.fit
            .alternatives
            .iter()
            .map(|a| {
                let d = pyo3::types::PyDict::new(py);
                d.set_item("R", matrix_to_py(py, &a.rotation))?;
                d.set_item("t", a.translation.as_slice().to_vec().into_pyarray(py))?;
                d.set_item("coeffs", a.coeffs.clone().into_pyarray(py))?;
                d.set_item("residual", a.residual)?;
                Ok(d)
            })
            .collect()
    }
    #[getter]
    fn points_behind_camera(&self) -> usize {
        self.fit.points_behind_camera
    }
    fn __repr__(&self) -> String {
        let t = self.fit.translation;
        format!(
            "FullPerspectiveResult(t=[{:.6}, {:.6}, {:.6}], residual={:.6}, iterations={}, status={})",
            t.x, t.y, t.z, self.fit.residual, self.fit.iterations, self.fit.status
        )
    }
}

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

macro_rules! impl_pose_fit {
    ($fit:ty) => {
        impl PoseFit for $fit {
            fn rotation(&self) -> &Matrix3<f64> {
                &self.rotation
            }
            fn translation(&self) -> &[f64] {
                self.translation.as_slice()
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
                self.converged
            }
            fn status(&self) -> crate::FitStatus {
                self.status
            }
            fn inliers(&self) -> &[bool] {
                &self.inliers
            }
        }
    };
}
impl_pose_fit!(WeakPerspectiveFit);
impl_pose_fit!(FullPerspectiveFit);

enum BatchFits {
    Weak(Vec<WeakPerspectiveFit>),
    Full(Vec<FullPerspectiveFit>),
}

/// Results of a batch, as stacked arrays; `result[i]` gives one instance's result.
#[pyclass(name = "BatchResult", module = "semkp_rs._core", frozen)]
pub struct PyBatchResult {
    fits: BatchFits,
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
            BatchFits::Weak(f) => Ok(Array1::from_iter(f.iter().map(|x| x.scale)).into_pyarray(py)),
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

fn model_shape(model: &ShapeModel) -> (usize, String) {
    let p = model.num_keypoints();
    (p, format!("({p}, 2) to match the shape model"))
}

#[pyfunction]
#[allow(clippy::too_many_arguments)]
#[pyo3(name = "fit_weak_perspective")]
#[pyo3(signature = (keypoints, model, weights=None, lam=None, max_iter=200, tol=1e-8, *, robust=true, robust_scale=None))]
fn fit_weak_perspective_py(
    py: Python<'_>,
    keypoints: &Bound<'_, PyAny>,
    model: &PyShapeModel,
    weights: Option<&Bound<'_, PyAny>>,
    lam: Option<f64>,
    max_iter: i64,
    tol: f64,
    robust: bool,
    robust_scale: Option<f64>,
) -> PyResult<PyWeakPerspectiveResult> {
    let (p, describe) = model_shape(&model.inner);
    let (kp, _) = checked_array(py, keypoints, "keypoints", &[Some(p), Some(2)], &describe)?;
    let w = optional_weights(py, weights, &[Some(p)], &format!("({p},)"))?;
    let opts = options(lam, max_iter, tol, robust, robust_scale)?;
    let pts = points2(&kp);
    let m = &model.inner;
    let fit = py
        .detach(|| fit_weak_perspective(m, &pts, w.as_deref(), &opts))
        .map_err(to_py)?;
    Ok(PyWeakPerspectiveResult { fit })
}

#[pyfunction]
#[pyo3(name = "fit_full_perspective")]
#[pyo3(signature = (keypoints, K, model, weights=None, lam=None, R0=None, max_iter=200, tol=1e-8, *, robust=true, robust_scale=None))]
#[allow(non_snake_case, clippy::too_many_arguments)]
fn fit_full_perspective_py(
    py: Python<'_>,
    keypoints: &Bound<'_, PyAny>,
    K: &Bound<'_, PyAny>,
    model: &PyShapeModel,
    weights: Option<&Bound<'_, PyAny>>,
    lam: Option<f64>,
    R0: Option<&Bound<'_, PyAny>>,
    max_iter: i64,
    tol: f64,
    robust: bool,
    robust_scale: Option<f64>,
) -> PyResult<PyFullPerspectiveResult> {
    let (p, describe) = model_shape(&model.inner);
    let (kp, _) = checked_array(py, keypoints, "keypoints", &[Some(p), Some(2)], &describe)?;
    let k = matrix3(py, K, "K")?;
    let w = optional_weights(py, weights, &[Some(p)], &format!("({p},)"))?;
    let r0 = match R0 {
        Some(r) if !r.is_none() => Some(matrix3(py, r, "R0")?),
        _ => None,
    };
    let opts = options(lam, max_iter, tol, robust, robust_scale)?;
    let pts = points2(&kp);
    let m = &model.inner;
    let fit = py
        .detach(|| fit_full_perspective(m, &pts, &k, w.as_deref(), r0.as_ref(), &opts))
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

#[pyfunction]
#[allow(clippy::too_many_arguments)]
#[pyo3(name = "fit_weak_perspective_batch")]
#[pyo3(signature = (keypoints, model, weights=None, lam=None, max_iter=200, tol=1e-8, *, robust=true, robust_scale=None))]
fn fit_weak_perspective_batch_py(
    py: Python<'_>,
    keypoints: &Bound<'_, PyAny>,
    model: &PyShapeModel,
    weights: Option<&Bound<'_, PyAny>>,
    lam: Option<f64>,
    max_iter: i64,
    tol: f64,
    robust: bool,
    robust_scale: Option<f64>,
) -> PyResult<PyBatchResult> {
    let (pts, w) = batch_inputs(py, keypoints, &model.inner, weights)?;
    let opts = options(lam, max_iter, tol, robust, robust_scale)?;
    let m = &model.inner;
    let fits = py
        .detach(|| fit_weak_perspective_batch(m, &pts, w.as_deref(), &opts))
        .map_err(|e| to_py_batch(e.index, e.error))?;
    Ok(PyBatchResult {
        fits: BatchFits::Weak(fits),
    })
}

#[pyfunction]
#[pyo3(name = "fit_full_perspective_batch")]
#[pyo3(signature = (keypoints, K, model, weights=None, lam=None, max_iter=200, tol=1e-8, *, robust=true, robust_scale=None))]
#[allow(non_snake_case, clippy::too_many_arguments)]
fn fit_full_perspective_batch_py(
    py: Python<'_>,
    keypoints: &Bound<'_, PyAny>,
    K: &Bound<'_, PyAny>,
    model: &PyShapeModel,
    weights: Option<&Bound<'_, PyAny>>,
    lam: Option<f64>,
    max_iter: i64,
    tol: f64,
    robust: bool,
    robust_scale: Option<f64>,
) -> PyResult<PyBatchResult> {
    let (pts, w) = batch_inputs(py, keypoints, &model.inner, weights)?;
    let k = matrix3(py, K, "K")?;
    let opts = options(lam, max_iter, tol, robust, robust_scale)?;
    let m = &model.inner;
    let fits = py
        .detach(|| fit_full_perspective_batch(m, &pts, &k, w.as_deref(), &opts))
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

/// Geodesic rotation error `‖log(R1ᵀR2)‖_F / √2` in degrees.
#[pyfunction]
#[allow(non_snake_case)]
fn rotation_error_deg(
    py: Python<'_>,
    R1: &Bound<'_, PyAny>,
    R2: &Bound<'_, PyAny>,
) -> PyResult<f64> {
    let (a, b) = (matrix3(py, R1, "R1")?, matrix3(py, R2, "R2")?);
    for (name, r) in [("R1", &a), ("R2", &b)] {
        if !rotation::is_rotation(r, 1e-6) {
            return Err(InvalidInputError::new_err(format!(
                "{name} is not a rotation matrix (orthonormal, det +1)"
            )));
        }
    }
    Ok(rotation::rotation_error_deg(&a, &b))
}

/// ``K`` as a float64 3×3 array if it is a valid pinhole intrinsics matrix (finite,
/// upper-triangular, positive focal lengths, ``K[2,2] > 0``), else ``InvalidIntrinsicsError``
/// (``InvalidInputError`` for a wrong shape or NaN). The one place K's rules live: the fits, the
/// pipeline and the renderer all check K through it.
#[pyfunction]
#[allow(non_snake_case)]
fn check_intrinsics<'py>(
    py: Python<'py>,
    K: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let k = matrix3(py, K, "K")?;
    crate::camera::Intrinsics::from_matrix(&k).map_err(to_py)?;
    Ok(matrix_to_py(py, &k))
}

/// Nearest proper rotation to a 3×3 matrix (SVD with determinant correction).
#[pyfunction]
fn project_to_so3<'py>(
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

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add_class::<PyShapeModel>()?;
    m.add_class::<PyWeakPerspectiveResult>()?;
    m.add_class::<PyFullPerspectiveResult>()?;
    m.add_class::<PyBatchResult>()?;
    m.add_function(wrap_pyfunction!(fit_weak_perspective_py, m)?)?;
    m.add_function(wrap_pyfunction!(fit_full_perspective_py, m)?)?;
    m.add_function(wrap_pyfunction!(fit_weak_perspective_batch_py, m)?)?;
    m.add_function(wrap_pyfunction!(fit_full_perspective_batch_py, m)?)?;
    m.add_function(wrap_pyfunction!(rotation_error_deg, m)?)?;
    m.add_function(wrap_pyfunction!(project_to_so3, m)?)?;
    m.add_function(wrap_pyfunction!(check_intrinsics, m)?)?;
    m.add("SemkpError", py.get_type::<SemkpError>())?;
    m.add("ShapeModelError", py.get_type::<ShapeModelError>())?;
    m.add("FitError", py.get_type::<FitError>())?;
    m.add("InvalidInputError", py.get_type::<InvalidInputError>())?;
    m.add("InvalidWeightsError", py.get_type::<InvalidWeightsError>())?;
    m.add(
        "DegenerateInputError",
        py.get_type::<DegenerateInputError>(),
    )?;
    m.add(
        "InvalidIntrinsicsError",
        py.get_type::<InvalidIntrinsicsError>(),
    )?;
    m.add(
        "InvalidParameterError",
        py.get_type::<InvalidParameterError>(),
    )?;
    Ok(())
}
