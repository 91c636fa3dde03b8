//! Pickling (spawn-mode multiprocessing, caches): every class reduces to
//! `_core._unpickle(kind, bytes)`, its core value serialised with serde into bincode.

use pyo3::prelude::*;
use pyo3::types::PyBytes;
use serde::de::DeserializeOwned;
use serde::Serialize;

use super::errors::{to_py, InvalidInputError};
use super::results::{BatchFits, PyBatchResult, PyFullPerspectiveResult, PyWeakPerspectiveResult};
use super::shape_model::PyShapeModel;

/// What `__reduce__` returns: the unpickling function and its arguments.
pub(super) type Reduced<'py> = (Bound<'py, PyAny>, (&'static str, Bound<'py, PyBytes>));

/// `(_unpickle, (kind, bytes))` for `value`.
pub(super) fn reduce<'py, T: Serialize>(
    py: Python<'py>,
    kind: &'static str,
    value: &T,
) -> PyResult<Reduced<'py>> {
    let bytes = bincode::serialize(value)
        .map_err(|e| InvalidInputError::new_err(format!("cannot pickle {kind}: {e}")))?;
    let unpickle = py.import("semkp_rs._core")?.getattr("_unpickle")?;
    Ok((unpickle, (kind, PyBytes::new(py, &bytes))))
}

fn decode<T: DeserializeOwned>(kind: &str, data: &[u8]) -> PyResult<T> {
    bincode::deserialize(data)
        .map_err(|e| InvalidInputError::new_err(format!("not a pickled {kind}: {e}")))
}

/// Rebuild a pickled object (the inverse of the classes' `__reduce__`).
#[pyfunction]
#[pyo3(name = "_unpickle")]
pub(super) fn unpickle(py: Python<'_>, kind: &str, data: &[u8]) -> PyResult<Py<PyAny>> {
    Ok(match kind {
        "ShapeModel" => {
            let inner: crate::ShapeModel = decode(kind, data)?;
            inner.check().map_err(to_py)?;
            Py::new(py, PyShapeModel { inner })?.into_any()
        }
        "WeakPerspectiveResult" => Py::new(
            py,
            PyWeakPerspectiveResult {
                fit: decode(kind, data)?,
            },
        )?
        .into_any(),
        "FullPerspectiveResult" => Py::new(
            py,
            PyFullPerspectiveResult {
                fit: decode(kind, data)?,
            },
        )?
        .into_any(),
        "BatchResult:weak" => Py::new(
            py,
            PyBatchResult {
                fits: BatchFits::Weak(decode(kind, data)?),
            },
        )?
        .into_any(),
        "BatchResult:full" => Py::new(
            py,
            PyBatchResult {
                fits: BatchFits::Full(decode(kind, data)?),
            },
        )?
        .into_any(),
        _ => {
            return Err(InvalidInputError::new_err(format!(
                "unknown pickled kind {kind:?}"
            )))
        }
    })
}
