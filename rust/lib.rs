//! semkp: 6-DoF object pose from semantic keypoints (Pavlakos et al., ICRA 2017).
//!
//! The core fits a deformable shape model `S(c) = B0 + Σ c_i B_i` to weighted 2D keypoints, under
//! weak perspective (intrinsics unknown) or full perspective (intrinsics known). It knows nothing
//! of Python; the `python` feature adds the pyo3 bindings in [`python`].
//!
//! Conventions (as OpenCV): points as rows, pixel coordinates, `X_cam = R X + t`, camera x right,
//! y down, z forward.

// `!(x > 0.0)` is how the core rejects NaN along with non-positive values, on purpose.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod batch;
pub mod camera;
pub mod error;
pub mod fit;
pub mod full_perspective;
mod lm;
pub mod observations;
mod relaxation;
mod robust;
pub mod rotation;
pub mod shape;
mod spd;
mod starts;
pub mod status;
pub mod weak_perspective;

#[cfg(feature = "python")]
mod python;

pub use batch::{fit_full_perspective_batch, fit_weak_perspective_batch, BatchError};
pub use camera::Intrinsics;
pub use error::{InputError, InputErrorKind, Result};
pub use fit::{
    Alternative, Fit, FullPerspective, FullPerspectiveAlternative, FullPerspectiveFit, Placement,
    Projection, WeakPerspective, WeakPerspectiveAlternative, WeakPerspectiveFit,
};
pub use full_perspective::{
    fit_full_perspective, fit_full_perspective_with, FullPerspectiveScratch,
};
pub use observations::{FitOptions, Prior, Robust};
pub use rotation::{project_to_so3, rotation_error_deg};
pub use shape::{Components, ShapeModel};
pub use status::FitStatus;
pub use weak_perspective::{
    fit_weak_perspective, fit_weak_perspective_with, WeakPerspectiveScratch,
};
