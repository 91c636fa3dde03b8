//! pyo3 bindings: numpy in, numpy out, core errors mapped to a typed exception hierarchy.
//! Nothing else lives here; every computation is in the core. One file per domain; this one only
//! registers.

mod convert;
mod errors;
mod fits;
mod options;
mod pickling;
mod results;
mod rotations;
mod shape_model;

use pyo3::prelude::*;

use errors::{
    ArgumentError, DegenerateInputError, FitError, InvalidInputError, InvalidIntrinsicsError,
    InvalidParameterError, InvalidWeightsError, SemkpError, ShapeModelError,
};
use fits::{
    fit_full_perspective_batch_py, fit_full_perspective_py, fit_weak_perspective_batch_py,
    fit_weak_perspective_py,
};
use options::PyFitOptions;
use results::{PyBatchResult, PyFitResult};
use rotations::{check_intrinsics, project_to_so3, rotation_error_deg};
use shape_model::PyShapeModel;

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add_class::<PyShapeModel>()?;
    m.add_class::<PyFitResult>()?;
    m.add_class::<PyBatchResult>()?;
    m.add_class::<PyFitOptions>()?;
    m.add_function(wrap_pyfunction!(fit_weak_perspective_py, m)?)?;
    m.add_function(wrap_pyfunction!(fit_full_perspective_py, m)?)?;
    m.add_function(wrap_pyfunction!(fit_weak_perspective_batch_py, m)?)?;
    m.add_function(wrap_pyfunction!(fit_full_perspective_batch_py, m)?)?;
    m.add_function(wrap_pyfunction!(rotation_error_deg, m)?)?;
    m.add_function(wrap_pyfunction!(project_to_so3, m)?)?;
    m.add_function(wrap_pyfunction!(check_intrinsics, m)?)?;
    // Every stop reason a fit reports (Python's Status must name each).
    let statuses: Vec<&str> = crate::FitStatus::ALL.iter().map(|s| s.as_str()).collect();
    m.add("FIT_STATUSES", statuses)?;
    m.add("SemkpError", py.get_type::<SemkpError>())?;
    m.add("ShapeModelError", py.get_type::<ShapeModelError>())?;
    m.add("ArgumentError", py.get_type::<ArgumentError>())?;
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
