//! The exception hierarchy and the one bridge from core errors to it.

use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::InputError as CoreError;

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
create_exception!(
    semkp_rs,
    ArgumentError,
    SemkpError,
    "The caller's mistake (an array's shape, an option, the intrinsics, an image, a box): raised at \
     once, checked once per call or batch."
);
create_exception!(
    semkp_rs,
    FitError,
    SemkpError,
    "No fit can be made from this data (weights, degenerate keypoints): the pipeline reports it per \
     object."
);
create_exception!(
    semkp_rs,
    InvalidInputError,
    ArgumentError,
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
    ArgumentError,
    "K is not a valid pinhole camera matrix."
);
create_exception!(
    semkp_rs,
    InvalidParameterError,
    ArgumentError,
    "A scalar option (lam, tol, max_iter, R0, ...) out of its domain."
);

pub(super) fn to_py(err: CoreError) -> PyErr {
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
