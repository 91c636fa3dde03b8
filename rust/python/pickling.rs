//! Pickling (spawn-mode multiprocessing, caches): each class's `__reduce__` gives
//! `(type(self)._from_pickle, (bytes,))`, its core value serialised with serde into bincode, and
//! its own `_from_pickle` decodes it — no registry of classes here.

use pyo3::prelude::*;
use pyo3::types::PyBytes;
use serde::de::DeserializeOwned;
use serde::Serialize;

use super::errors::InvalidInputError;

/// What `__reduce__` returns: the class's decoder and its argument.
pub(super) type Reduced<'py> = (Bound<'py, PyAny>, (Bound<'py, PyBytes>,));

/// `(type(slf)._from_pickle, (bytes,))` for `value`, the core value of `slf`.
pub(super) fn reduce<'py, T: Serialize>(
    slf: &Bound<'py, PyAny>,
    kind: &str,
    value: &T,
) -> PyResult<Reduced<'py>> {
    let bytes = bincode::serialize(value)
        .map_err(|e| InvalidInputError::new_err(format!("cannot pickle {kind}: {e}")))?;
    let decoder = slf.get_type().getattr("_from_pickle")?;
    Ok((decoder, (PyBytes::new(slf.py(), &bytes),)))
}

/// The core value of a pickled `kind`; `InvalidInputError` when the bytes are not one.
pub(super) fn decode<T: DeserializeOwned>(kind: &str, data: &[u8]) -> PyResult<T> {
    bincode::deserialize(data)
        .map_err(|e| InvalidInputError::new_err(format!("not a pickled {kind}: {e}")))
}
