//! The one error type of the core: every way an input can be rejected.

use thiserror::Error;

/// Why an input was rejected, before or during a fit: the caller's argument (an array's shape, a
/// non-finite value, the intrinsics, an option, a shape model; [`InputErrorKind::Argument`]) or
/// data that no fit can be made from (weights, degenerate or ill-conditioned keypoints;
/// [`InputErrorKind::Data`]). The Python bridge (`python/errors.rs`) maps each variant to its own
/// exception class, which derives from the family [`InputError::kind`] names (`ArgumentError`,
/// `ShapeModelError`, `FitError`). Each message names the offending input.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum InputError {
    /// An array has the wrong shape.
    #[error("{name} must have shape {expected}, got {got}")]
    Shape {
        name: &'static str,
        expected: String,
        got: String,
    },
    /// NaN or infinity in an input array.
    #[error("{name} contains a non-finite value (NaN or inf) at flat index {index}")]
    NonFinite { name: &'static str, index: usize },
    /// A negative keypoint weight.
    #[error("weights must be non-negative, but weights[{index}] = {value}")]
    NegativeWeight { index: usize, value: f64 },
    /// Every weight is zero.
    #[error("all weights are zero: there is nothing to fit")]
    AllZeroWeights,
    /// Fewer than four keypoints carry weight.
    #[error("need at least 4 keypoints with positive weight, got {count}")]
    TooFewKeypoints { count: usize },
    /// The weighted 2D keypoints lie on a line (or on one point).
    #[error(
        "the keypoints with positive weight are collinear or coincide: the pose is not determined"
    )]
    DegenerateKeypoints,
    /// The weighted 3D model points lie on a line (or on one point).
    #[error("the shape model's keypoints with positive weight are collinear or coincide: the pose is not determined")]
    DegenerateShape,
    /// The input is so ill-conditioned that the fit overflowed; reported instead of NaN output.
    #[error("the fit overflowed on ill-conditioned input ({0}); check the scale of keypoints, K and the model")]
    IllConditioned(&'static str),
    /// A camera matrix that is not a valid pinhole intrinsics matrix.
    #[error("K is not a valid intrinsics matrix: {0}")]
    InvalidIntrinsics(String),
    /// A shape model that cannot be built or used.
    #[error("invalid shape model: {0}")]
    InvalidShapeModel(String),
    /// A scalar option (lam, tol, max_iter, R0, ...) out of its domain.
    #[error("invalid {name}: {reason}")]
    InvalidParameter { name: &'static str, reason: String },
}

/// What an [`InputError`] holds: whose mistake it is, as Python's exception classes say.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputErrorKind {
    /// The caller's mistake (Python's `ArgumentError`): raised at once, checked once per call.
    Argument,
    /// A shape model that cannot be built or used (Python's `ShapeModelError`).
    ShapeModel,
    /// No fit can be made from this data (Python's `FitError`): the pipeline reports it per object.
    Data,
}

impl InputError {
    /// Whose mistake this is (the Python exception class follows it).
    pub fn kind(&self) -> InputErrorKind {
        match self {
            Self::Shape { .. }
            | Self::NonFinite { .. }
            | Self::InvalidIntrinsics(_)
            | Self::InvalidParameter { .. } => InputErrorKind::Argument,
            Self::InvalidShapeModel(_) => InputErrorKind::ShapeModel,
            Self::NegativeWeight { .. }
            | Self::AllZeroWeights
            | Self::TooFewKeypoints { .. }
            | Self::DegenerateKeypoints
            | Self::DegenerateShape
            | Self::IllConditioned(_) => InputErrorKind::Data,
        }
    }
}

pub type Result<T> = std::result::Result<T, InputError>;
