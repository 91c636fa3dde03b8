//! Pickling (spawn-mode multiprocessing, caches): each class's `__reduce__` gives
//! `(type(self)._from_pickle, (bytes,))`, its core value serialised with serde into bincode behind
//! [`FORMAT`], and its own `_from_pickle` decodes it — no registry of classes here.
//!
//! bincode does not describe itself: bytes of another layout can decode into wrong numbers
//! without an error. The format tag makes bytes from another version of the layout (or none) a
//! clear error instead; bump it whenever a pickled type's fields change.

use pyo3::prelude::*;
use pyo3::types::PyBytes;
use serde::de::DeserializeOwned;
use serde::Serialize;

use super::errors::InvalidInputError;

/// The tag in front of every pickle: the crate's name and the layout's version (2: one fit result
/// over the projection type).
const FORMAT: &[u8; 8] = b"semkp:2:";

/// What `__reduce__` returns: the class's decoder and its argument.
pub(super) type Reduced<'py> = (Bound<'py, PyAny>, (Bound<'py, PyBytes>,));

/// `(type(slf)._from_pickle, (bytes,))` for `value`, the core value of `slf`.
pub(super) fn reduce<'py, T: Serialize>(
    slf: &Bound<'py, PyAny>,
    kind: &str,
    value: &T,
) -> PyResult<Reduced<'py>> {
    let mut bytes = FORMAT.to_vec();
    bincode::serialize_into(&mut bytes, value)
        .map_err(|e| InvalidInputError::new_err(format!("cannot pickle {kind}: {e}")))?;
    let decoder = slf.get_type().getattr("_from_pickle")?;
    Ok((decoder, (PyBytes::new(slf.py(), &bytes),)))
}

/// The core value of a pickled `kind`; `InvalidInputError` when the bytes are not one (of this
/// layout's version).
pub(super) fn decode<T: DeserializeOwned>(kind: &str, data: &[u8]) -> PyResult<T> {
    let body = data.strip_prefix(FORMAT.as_slice()).ok_or_else(|| {
        InvalidInputError::new_err(format!(
            "not a pickled {kind} of this semkp version (pickle and unpickle with the same version)"
        ))
    })?;
    bincode::deserialize(body)
        .map_err(|e| InvalidInputError::new_err(format!("not a pickled {kind}: {e}")))
}
