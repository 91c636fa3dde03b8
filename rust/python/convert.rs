//! numpy ↔ slices: every array argument is read, shape-checked and validated here, once.

use nalgebra::{Matrix3, Vector2, Vector3};
use numpy::ndarray::Array2;
use numpy::{
    IntoPyArray, PyArray2, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyFloat, PyInt};

use super::errors::{to_py, InvalidInputError, InvalidIntrinsicsError, InvalidParameterError};
use crate::{FitOptions, Prior, Robust};

/// A real numeric array (or nested sequence) as float64 values in C order, with its shape.
pub(super) fn real_array(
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
pub(super) fn copy_out(arr: &Bound<'_, PyArrayDyn<f64>>) -> (Vec<f64>, Vec<usize>) {
    let ro = arr.readonly();
    let view = ro.as_array();
    (view.iter().copied().collect(), view.shape().to_vec())
}

pub(super) fn shape_str(shape: &[usize]) -> String {
    let parts: Vec<String> = shape.iter().map(|s| s.to_string()).collect();
    if parts.len() == 1 {
        format!("({},)", parts[0])
    } else {
        format!("({})", parts.join(", "))
    }
}

/// `obj` as an array whose shape matches `expected` (`None` = any size in that axis).
pub(super) fn checked_array(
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

pub(super) fn points2(data: &[f64]) -> Vec<Vector2<f64>> {
    data.chunks_exact(2)
        .map(|c| Vector2::new(c[0], c[1]))
        .collect()
}

pub(super) fn points3(data: &[f64]) -> Vec<Vector3<f64>> {
    data.chunks_exact(3)
        .map(|c| Vector3::new(c[0], c[1], c[2]))
        .collect()
}

/// Intrinsics K: a valid pinhole (3, 3) matrix. Every malformed K — a wrong shape, NaN, a
/// negative focal length — is an `InvalidIntrinsicsError`, from every function that takes one.
#[allow(non_snake_case)]
pub(super) fn intrinsics_arg(py: Python<'_>, K: &Bound<'_, PyAny>) -> PyResult<Matrix3<f64>> {
    let k = matrix3(py, K, "K")
        .map_err(|e| InvalidIntrinsicsError::new_err(e.value(py).to_string()))?;
    crate::camera::Intrinsics::from_matrix(&k).map_err(to_py)?;
    Ok(k)
}

pub(super) fn matrix3(
    py: Python<'_>,
    obj: &Bound<'_, PyAny>,
    name: &str,
) -> PyResult<Matrix3<f64>> {
    let (d, _) = checked_array(py, obj, name, &[Some(3), Some(3)], "(3, 3)")?;
    Ok(Matrix3::from_row_slice(&d))
}

pub(super) fn matrix_to_py<'py>(py: Python<'py>, m: &Matrix3<f64>) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((3, 3), |(i, j)| m[(i, j)]).into_pyarray(py)
}

/// Whether `obj` is an instance of the `numbers` ABC `abc` and not a bool (Python's bool is an
/// `Integral`; numpy's bool registers as no number at all).
fn is_number(obj: &Bound<'_, PyAny>, abc: &str) -> PyResult<bool> {
    let abc = obj.py().import("numbers")?.getattr(abc)?;
    Ok(!obj.is_instance_of::<PyBool>() && obj.is_instance(&abc)?)
}

/// A real number (`numbers.Real`: int, float, numpy reals) as f64. A bool, a string, a complex
/// or an array is an `InvalidParameterError` naming the option, not pyo3's bare `TypeError`.
fn real_option(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<f64> {
    // The common case first, without the ABC lookup: fits are called per object and per frame.
    if obj.is_exact_instance_of::<PyFloat>() {
        return obj.extract::<f64>();
    }
    if !obj.is_exact_instance_of::<PyInt>() && !is_number(obj, "Real")? {
        return Err(InvalidParameterError::new_err(format!(
            "invalid {name}: must be a real number, got {}",
            obj.repr()?
        )));
    }
    obj.extract::<f64>().map_err(|_| {
        InvalidParameterError::new_err(format!("invalid {name}: {} is out of range", repr(obj)))
    })
}

/// An integer (`numbers.Integral`: int, numpy integers) as i64; a float, a bool or an integer
/// beyond i64 is an `InvalidParameterError` (pyo3 alone gives `TypeError` or `OverflowError`).
fn integer_option(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<i64> {
    // An exact int (never a bool, a subclass) skips the ABC lookup; out of range is still named.
    if !obj.is_exact_instance_of::<PyInt>() && !is_number(obj, "Integral")? {
        return Err(InvalidParameterError::new_err(format!(
            "invalid {name}: must be an integer, got {}",
            obj.repr()?
        )));
    }
    obj.extract::<i64>().map_err(|_| {
        InvalidParameterError::new_err(format!("invalid {name}: {} is out of range", repr(obj)))
    })
}

fn repr(obj: &Bound<'_, PyAny>) -> String {
    obj.repr().map(|r| r.to_string()).unwrap_or_default()
}

/// `lam` argument: None or a number.
pub(super) fn lam_arg(obj: &Bound<'_, PyAny>) -> PyResult<Option<f64>> {
    if obj.is_none() {
        return Ok(None);
    }
    real_option(obj, "lam").map(Some)
}

/// `robust_scale` argument: None or a number.
pub(super) fn robust_scale_arg(obj: &Bound<'_, PyAny>) -> PyResult<Option<f64>> {
    if obj.is_none() {
        return Ok(None);
    }
    real_option(obj, "robust_scale").map(Some)
}

/// `max_iter` argument: an integer.
pub(super) fn max_iter_arg(obj: &Bound<'_, PyAny>) -> PyResult<i64> {
    integer_option(obj, "max_iter")
}

/// `tol` argument: a number.
pub(super) fn tol_arg(obj: &Bound<'_, PyAny>) -> PyResult<f64> {
    real_option(obj, "tol")
}

/// `robust` argument: a bool (numpy bools included), not any truthy object.
pub(super) fn robust_arg(obj: &Bound<'_, PyAny>) -> PyResult<bool> {
    obj.extract::<bool>().map_err(|_| {
        InvalidParameterError::new_err(format!(
            "invalid robust: must be True or False, got {}",
            repr(obj)
        ))
    })
}

pub(super) fn options(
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

pub(super) fn optional_weights(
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
