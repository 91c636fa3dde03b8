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

# ruff: noqa: E402 - the imports below come after the start-up handler


def _quiet_interrupt_while_loading() -> None:
    """For the ``semkp`` command only: Ctrl-C while the package loads (a second or two of imports)
    is one line and status 130, as it is once the command runs (``cli.main`` puts Python's own
    handler back). A program importing the package keeps Python's handler."""
    import os
    import signal
    import sys

    if os.path.basename(sys.argv[0] if sys.argv else "") != "semkp":
        return

    def stop(signum, frame):
        sys.stderr.write("semkp: interrupted\n")
        os._exit(130)

    try:
        signal.signal(signal.SIGINT, stop)
    except ValueError:  # not the main thread: nothing to do
        pass


_quiet_interrupt_while_loading()

from semkp_rs._core import (
    ArgumentError,
    BatchResult,
    DegenerateInputError,
    FitError,
    FitOptions,
    FitResult,
    InvalidInputError,
    InvalidIntrinsicsError,
    InvalidParameterError,
    InvalidWeightsError,
    SemkpError,
    ShapeModel,
    ShapeModelError,
    check_intrinsics,
    fit_full_perspective,
    fit_full_perspective_batch,
    fit_weak_perspective,
    fit_weak_perspective_batch,
    project_to_so3,
    rotation_error_deg,
)
from semkp_rs.errors import (
    DatasetError,
    InvalidBoxError,
    InvalidImageError,
    ModelFileError,
    RenderError,
    UnknownObjectError,
)

#: The image side, imported on first use (PEP 562): ``import semkp_rs`` for the fits alone does
#: not load ONNX Runtime or OpenCV. Name → the module that defines it.
_LAZY = {
    "ClassModel": "class_models", "load_class_model": "class_models", "load_class_models": "class_models",
    "ClassPose": "class_pose", "ClassPoseEstimator": "class_pose", "default_class_model_path": "class_pose",
    "CropTransform": "crop",
    "BopDataset": "datasets", "BopInstance": "datasets",
    "KeypointDetector": "detector", "Keypoints2D": "detector", "default_model_path": "detector",
    "decode_heatmaps": "heatmaps",
    "KeypointModelInfo": "model_info", "ObjectChannels": "model_info",
    "Detection": "object_detector", "DetectorModelInfo": "object_detector",
    "ObjectDetector": "object_detector", "default_detector_path": "object_detector",
    "PoseEstimator": "pipeline",
    "Method": "poses", "MetricPose": "poses", "ObjectPose": "poses", "Status": "poses", "Failure": "poses",
    "WeakPerspectivePose": "poses", "Weighting": "poses",
}  # fmt: skip


def __getattr__(name: str):
    import importlib

    if name in _LAZY:
        value = getattr(importlib.import_module(f"semkp_rs.{_LAZY[name]}"), name)
        globals()[name] = value  # the next lookup is a plain attribute
        return value
    try:  # a submodule, e.g. semkp_rs.files
        return importlib.import_module(f"semkp_rs.{name}")
    except ModuleNotFoundError as e:
        if e.name != f"semkp_rs.{name}":
            raise
        raise AttributeError(f"module 'semkp_rs' has no attribute {name!r}") from None


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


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
    "FitResult",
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
    "Failure",
    "Status",
    "RenderError",
    "SemkpError",
    "ShapeModel",
    "ShapeModelError",
    "UnknownObjectError",
    "WeakPerspectivePose",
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
