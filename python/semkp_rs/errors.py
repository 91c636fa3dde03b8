"""Exceptions of the image side (crops, keypoint network); all derive from :class:`SemkpError`.

Two families split what the caller can fix from what the data decides:
:class:`ArgumentError` (an array's shape, an option, the intrinsics, an image, a box, an unknown
object: raised at once, checked once per call or batch) and :class:`FitError` (weights,
degenerate keypoints: the pipeline reports these per object, as a failed pose).
"""

from semkp_rs._core import ArgumentError, FitError, SemkpError


class ModelFileError(SemkpError):
    """A keypoint model file is missing, unreadable, not ONNX, or lacks semkp's metadata."""


class InvalidImageError(ArgumentError):
    """An image is not an H×W×3 uint8 array, names an unknown colour order, or is a file that is
    missing, truncated or not an image (the message names the file)."""


class InvalidBoxError(ArgumentError):
    """A box is malformed, non-finite, of zero size or outside the image."""


class UnknownObjectError(ArgumentError):
    """An object id that the keypoint model was not trained for."""


class DatasetError(SemkpError):
    """A dataset folder lacks a file or holds malformed annotations."""


class RenderError(SemkpError):
    """Rendering cannot start or was given bad input (no EGL/OpenGL, moderngl missing, bad K or pose)."""


class TrainingDivergedError(SemkpError):
    """A training run met a non-finite loss (too high a learning rate, bad data); its last
    checkpoint is the state before."""


__all__ = [
    "ArgumentError", "DatasetError", "FitError", "InvalidBoxError", "InvalidImageError", "ModelFileError",
    "RenderError", "SemkpError", "TrainingDivergedError", "UnknownObjectError",
]  # fmt: skip
