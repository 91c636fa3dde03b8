"""Exceptions of the image side (crops, keypoint network); all derive from :class:`SemkpError`."""

from semkp_rs._core import SemkpError


class ModelFileError(SemkpError):
    """A keypoint model file is missing, unreadable, not ONNX, or lacks semkp's metadata."""


class InvalidImageError(SemkpError):
    """An image is not an H×W×3 uint8 array, names an unknown colour order, or is a file that is
    missing, truncated or not an image (the message names the file)."""


class InvalidBoxError(SemkpError):
    """A box is malformed, non-finite, of zero size or outside the image."""


class UnknownObjectError(SemkpError):
    """An object id that the keypoint model was not trained for."""


class DatasetError(SemkpError):
    """A dataset folder lacks a file or holds malformed annotations."""


class RenderError(SemkpError):
    """Rendering cannot start or was given bad input (no EGL/OpenGL, moderngl missing, bad K or pose)."""


class TrainingDivergedError(SemkpError):
    """A training run met a non-finite loss (too high a learning rate, bad data); its last
    checkpoint is the state before."""
