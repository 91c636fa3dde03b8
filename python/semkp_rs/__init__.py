"""semkp: 6-DoF object pose from semantic keypoints (Pavlakos et al., ICRA 2017).

The fitting core is Rust (``semkp_rs._core``); this package re-exports it, and adds the image side:
:class:`KeypointDetector` (ONNX Runtime heatmaps → keypoints and confidences), crops and datasets;
:class:`PoseEstimator` for known objects and :class:`ClassPoseEstimator` for object classes.
Training and export (``semkp_rs.training``) need the ``train`` extra (PyTorch).

Conventions follow OpenCV: float64 arrays, points as rows, ``keypoints`` in pixels,
``X_cam = R @ X + t``, camera x right / y down / z forward.

Both fits minimise ``½ Σ_j d_j ‖r_j‖² + lam/2 Σ_i (c_i / σ_i)²`` over the inlier keypoints, with
pixel residuals ``r_j``, confidence weights ``d_j`` and the model's coefficient spreads ``σ_i``
(``ShapeModel.coeff_std``: 1 for a PCA model, whose modes are one standard deviation long). Under
keypoint noise of σ px, ``lam = σ²`` is the MAP estimate; the default ``lam=None`` estimates σ² from
the fit's own residuals. The default ``robust=True`` drops keypoints that no pose explains (a
truncated quadratic minimised by graduated non-convexity) and reports them in ``inliers``; every
result says why it stopped in ``status``, and a planar shape's second solution is in
``alternatives``.
"""

from semkp_rs._core import (
    ArgumentError,
    BatchResult,
    DegenerateInputError,
    FitError,
    FitOptions,
    FullPerspectiveResult,
    InvalidInputError,
    InvalidIntrinsicsError,
    InvalidParameterError,
    InvalidWeightsError,
    SemkpError,
    ShapeModel,
    ShapeModelError,
    WeakPerspectiveResult,
    check_intrinsics,
    fit_full_perspective,
    fit_full_perspective_batch,
    fit_weak_perspective,
    fit_weak_perspective_batch,
    project_to_so3,
    rotation_error_deg,
)
from semkp_rs.class_models import ClassModel, load_class_model, load_class_models
from semkp_rs.class_pose import ClassPose, ClassPoseEstimator, default_class_model_path
from semkp_rs.crop import CropTransform
from semkp_rs.datasets import BopDataset, BopInstance
from semkp_rs.detector import KeypointDetector, Keypoints2D, default_model_path
from semkp_rs.errors import (
    DatasetError,
    InvalidBoxError,
    InvalidImageError,
    ModelFileError,
    RenderError,
    UnknownObjectError,
)
from semkp_rs.heatmaps import decode_heatmaps
from semkp_rs.model_info import KeypointModelInfo, ObjectChannels
from semkp_rs.object_detector import Detection, DetectorModelInfo, ObjectDetector, default_detector_path
from semkp_rs.pipeline import PoseEstimator
from semkp_rs.poses import Method, MetricPose, ObjectPose, WeakPerspectivePose, Weighting

__all__ = [
    "ArgumentError",
    "BatchResult",
    "BopDataset",
    "BopInstance",
    "ClassModel",
    "ClassPose",
    "ClassPoseEstimator",
    "CropTransform",
    "DatasetError",
    "DegenerateInputError",
    "Detection",
    "DetectorModelInfo",
    "FitError",
    "FitOptions",
    "FullPerspectiveResult",
    "InvalidBoxError",
    "InvalidImageError",
    "InvalidInputError",
    "InvalidIntrinsicsError",
    "InvalidParameterError",
    "InvalidWeightsError",
    "KeypointDetector",
    "KeypointModelInfo",
    "Method",
    "MetricPose",
    "Keypoints2D",
    "ModelFileError",
    "ObjectChannels",
    "ObjectDetector",
    "ObjectPose",
    "PoseEstimator",
    "RenderError",
    "SemkpError",
    "ShapeModel",
    "ShapeModelError",
    "UnknownObjectError",
    "WeakPerspectivePose",
    "WeakPerspectiveResult",
    "Weighting",
    "check_intrinsics",
    "decode_heatmaps",
    "default_class_model_path",
    "default_detector_path",
    "default_model_path",
    "fit_full_perspective",
    "fit_full_perspective_batch",
    "fit_weak_perspective",
    "fit_weak_perspective_batch",
    "load_class_model",
    "load_class_models",
    "project_to_so3",
    "rotation_error_deg",
]
