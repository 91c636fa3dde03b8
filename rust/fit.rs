//! The result of a fit, one shape over the projection it was made under: what every fit reports
//! (rotation, shape coefficients, objective, stop reason, inliers, prior weight, inlier threshold,
//! alternatives), and the projection's own part — weak perspective: scale and image translation;
//! full perspective: camera-frame translation, keypoint depths, keypoints behind the camera.

use std::fmt::Debug;

use nalgebra::{Matrix3, Vector2, Vector3};

use crate::status::FitStatus;

/// The projection of a fit: what its result holds beyond the shared fields.
pub trait Projection: Clone + Debug + PartialEq {
    /// Where one solution puts the model, beside its rotation and shape: what an [`Alternative`]
    /// carries.
    type Placement: Placement;
    /// The winner's translation (see [`Placement::translation`]).
    fn translation(&self) -> &[f64];
}

/// Where one solution puts the model.
pub trait Placement: Clone + Debug + PartialEq {
    /// The translation: the image position of the model origin in px (weak perspective), or the
    /// camera-frame translation in the model's units (full perspective).
    fn translation(&self) -> &[f64];
    /// Pixels per model unit (weak perspective); `None` under full perspective.
    fn scale(&self) -> Option<f64>;
}

/// Result of a fit, in the caller's pixel units (and the model's units for a metric translation).
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(
    feature = "python",
    derive(serde::Serialize, serde::Deserialize),
    // The placement of the alternatives is serialised too (serde's derive bounds only `P`).
    serde(bound(
        serialize = "P: serde::Serialize, P::Placement: serde::Serialize",
        deserialize = "P: serde::Deserialize<'de>, P::Placement: serde::Deserialize<'de>"
    ))
)]
pub struct Fit<P: Projection> {
    /// Full 3×3 proper rotation, `X_cam = R X + t`; under weak perspective its first two rows
    /// are R̄.
    pub rotation: Matrix3<f64>,
    /// The projection's own part: [`WeakPerspective`] or [`FullPerspective`].
    pub projection: P,
    pub coeffs: Vec<f64>,
    /// Final objective, in px²: the truncated quadratic `½ Σ_j min(d_j ‖r_j‖², ĉ²) + λ/2 Σ
    /// (c_i/σ_i)²` of the pixel residuals `r_j` (weak perspective: `w_j − s R̄ S_j(c) − t`; full
    /// perspective: the reprojection error); with the robust loss off, `½ Σ_j d_j ‖r_j‖² + λ/2 Σ
    /// (c_i/σ_i)²`.
    pub residual: f64,
    /// Iterations spent on the winning start, ≤ max_iter: alternation sweeps and
    /// Levenberg–Marquardt steps under weak perspective, the full-perspective refinement's steps
    /// under full perspective.
    pub iterations: usize,
    /// Why the winning start stopped ([`Self::converged`] says whether it converged; under full
    /// perspective that is the gradient test with every weighted keypoint in front of the camera).
    pub status: FitStatus,
    /// Per keypoint: kept by the robust loss (all weighted keypoints when it is off, see
    /// [`crate::Robust`]); keypoints of weight 0 are never inliers.
    pub inliers: Vec<bool>,
    /// The prior weight λ the fit ended with, px².
    pub lam: f64,
    /// The inlier threshold ĉ in px (for a keypoint of weight 1), or `None` with the robust loss off.
    pub robust_scale: Option<f64>,
    /// Other local minima worth knowing — the depth reversal of a (near-)planar or ambiguous
    /// shape, when its objective is within 4× of the winner's (always for planar shapes) and its
    /// rotation differs by more than [`crate::weak_perspective::DISTINCT_DEG`] — each with its residual;
    /// empty when the winner is clear.
    pub alternatives: Vec<Alternative<P::Placement>>,
}

impl<P: Projection> Fit<P> {
    /// `status == Converged`.
    pub fn converged(&self) -> bool {
        self.status.is_converged()
    }
}

/// A second solution of a fit (see [`Fit::alternatives`]), placed by `L`, its projection's
/// [`Projection::Placement`].
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "python", derive(serde::Serialize, serde::Deserialize))]
pub struct Alternative<L: Placement> {
    pub rotation: Matrix3<f64>,
    /// Where it puts the model: scale and image translation, or the camera-frame translation.
    pub placement: L,
    pub coeffs: Vec<f64>,
    /// Its objective, comparable to the winner's `residual`, px².
    pub residual: f64,
}

/// The weak-perspective part of a fit, `keypoints ≈ scale · R̄ S(c) + translation`; also the
/// placement of its alternatives.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "python", derive(serde::Serialize, serde::Deserialize))]
pub struct WeakPerspective {
    /// Pixels per model unit.
    pub scale: f64,
    /// Image position (px) of the model origin.
    pub translation: Vector2<f64>,
}

/// The full-perspective part of a fit, `X_cam = R S(c) + translation`.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "python", derive(serde::Serialize, serde::Deserialize))]
pub struct FullPerspective {
    /// `X_cam = R X + t`, in the shape model's units; an alternative's placement is one too.
    pub translation: Vector3<f64>,
    /// Camera-frame depth of every model keypoint.
    pub depths: Vec<f64>,
    /// Weighted keypoints at depth ≤ 0 (a rejected solution when non-zero).
    pub points_behind_camera: usize,
}

impl Placement for WeakPerspective {
    fn translation(&self) -> &[f64] {
        self.translation.as_slice()
    }
    fn scale(&self) -> Option<f64> {
        Some(self.scale)
    }
}

impl Projection for WeakPerspective {
    type Placement = WeakPerspective;
    fn translation(&self) -> &[f64] {
        self.translation.as_slice()
    }
}

impl Placement for Vector3<f64> {
    fn translation(&self) -> &[f64] {
        self.as_slice()
    }
    fn scale(&self) -> Option<f64> {
        None
    }
}

impl Projection for FullPerspective {
    type Placement = Vector3<f64>;
    fn translation(&self) -> &[f64] {
        self.translation.as_slice()
    }
}

/// Result of a weak-perspective fit.
pub type WeakPerspectiveFit = Fit<WeakPerspective>;
/// A second solution of a weak-perspective fit.
pub type WeakPerspectiveAlternative = Alternative<WeakPerspective>;
/// Result of a full-perspective fit.
pub type FullPerspectiveFit = Fit<FullPerspective>;
/// A second solution of a full-perspective fit.
pub type FullPerspectiveAlternative = Alternative<Vector3<f64>>;
