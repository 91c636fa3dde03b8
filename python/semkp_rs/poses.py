"""What a pose estimate is: the fit method and weighting (enums), the two kinds of pose the fits
give — metric (with K) or weak-perspective (without) — and :class:`ObjectPose`, which holds one
of them with the keypoints it came from.

:meth:`WeakPerspectivePose.to_camera` is the one place that turns a weak-perspective fit into a
camera-frame pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum
from functools import cached_property

import cv2
import numpy as np

from semkp_rs._core import InvalidIntrinsicsError, InvalidParameterError
from semkp_rs.crop import CropTransform


class Method(str, Enum):
    """The fit: full perspective (needs K), weak perspective, or OpenCV's EPnP baseline (needs K).

    A ``str`` enum: ``Method.FP == "fp"``, and the API accepts either."""

    FP = "fp"
    WP = "wp"
    EPNP = "epnp"

    def __str__(self) -> str:
        return self.value

    __format__ = str.__format__

    @property
    def needs_intrinsics(self) -> bool:
        return self is not Method.WP


class Weighting(str, Enum):
    """Keypoint weights: the heatmap confidences (the paper's), or all 1 (its ablation)."""

    CONFIDENCE = "confidence"
    UNIFORM = "uniform"

    def __str__(self) -> str:
        return self.value

    __format__ = str.__format__


def parse_method(value) -> Method:
    try:
        return Method(value)
    except ValueError:
        raise InvalidParameterError(
            f"method must be one of {[m.value for m in Method]}, got {value!r}"
        ) from None


def parse_weighting(value) -> Weighting:
    try:
        return Weighting(value)
    except ValueError:
        raise InvalidParameterError(
            f"weighting must be one of {[w.value for w in Weighting]}, got {value!r}"
        ) from None


def ray_rotation(u: float, v: float, K: np.ndarray) -> np.ndarray:
    """The rotation taking the optical axis to the viewing ray through pixel (u, v).

    Weak perspective sees an off-centre object along its ray, not along the optical axis; this
    turns its rotation into the camera frame when K is known.
    """
    d = np.linalg.solve(K, np.array([u, v, 1.0]))
    d /= np.linalg.norm(d)
    axis = np.cross([0.0, 0.0, 1.0], d)
    s = np.linalg.norm(axis)
    if s < 1e-12:
        return np.eye(3)
    rvec = axis / s * np.arctan2(s, d[2])
    return cv2.Rodrigues(rvec)[0]


@dataclass(frozen=True)
class MetricPose:
    """``X_cam = R X + t``; ``t`` in the 3D keypoints' units (LM-O: mm)."""

    R: np.ndarray
    t: np.ndarray


@dataclass(frozen=True)
class WeakPerspectivePose:
    """``u = scale · (R X)[:2] + translation_2d``: rotation, px per model unit, and the image point
    (px) the model origin projects to. No K is needed to fit it; with K it gives a camera pose."""

    R: np.ndarray
    scale: float
    translation_2d: np.ndarray

    def to_camera(self, K: np.ndarray) -> MetricPose:
        """The camera-frame pose: the rotation turned onto the ray through ``translation_2d``, and
        the origin on that ray at the depth where a unit spans ``scale`` px (depth = f̄ / scale)."""
        K = np.asarray(K, dtype=np.float64)
        u, v = self.translation_2d
        depth = 0.5 * (K[0, 0] + K[1, 1]) / self.scale
        return MetricPose(ray_rotation(u, v, K) @ self.R, depth * np.linalg.solve(K, np.array([u, v, 1.0])))


class Status(str, Enum):
    """Why a pose is what it is: the fit's stop reason, the EPnP baseline's mark, or a failure.

    A ``str`` enum (``Status.CONVERGED == "converged"``), written as its value in every file."""

    CONVERGED = "converged"
    MAX_ITERATIONS = "max_iterations"
    STALLED = "stalled"
    NO_DESCENT = "no_descent"
    POINTS_BEHIND_CAMERA = "points_behind_camera"
    BASELINE = "epnp"  # OpenCV's EPnP: no iterations, no stop reason
    FAILED = "failed"  # no pose: ``failure`` says why

    def __str__(self) -> str:
        return self.value

    __format__ = str.__format__


@dataclass(frozen=True)
class Failure:
    """Why there is no pose: the error's kind (its exception class, e.g. ``DegenerateInputError``,
    or a reason such as ``NotDetected``) and its message."""

    kind: str
    message: str

    def __str__(self) -> str:
        return f"{self.kind}: {self.message}" if self.kind else self.message


@dataclass(frozen=True)
class ObjectPose:
    """The pose of one box, of a known object or of an object class: ``pose`` is a
    :class:`MetricPose` (``fp``, ``epnp``), a :class:`WeakPerspectivePose` (``wp``), or None when
    the fit failed (``status`` is ``Status.FAILED`` and ``failure`` says why).

    ``R``, ``t``, ``scale`` and ``translation_2d`` read the pose: ``R`` is camera-frame whenever
    ``K`` was known (a ``wp`` fit's rotation turned onto its ray), ``t`` exists for metric poses
    only (a class model is normalised: its ``t`` is in model units). A class pose also has its
    ``viewpoint`` and shape ``coeffs``."""

    obj_id: int
    method: Method
    pose: MetricPose | WeakPerspectivePose | None
    keypoints: np.ndarray  # (p,2) image pixels
    confidences: np.ndarray  # (p,)
    weights: np.ndarray  # (p,) as given to the fit
    residual: float
    #: Why the fit stopped (:class:`Status`; ``FAILED`` with ``failure`` set).
    status: Status = Status.CONVERGED
    #: Per keypoint: kept by the robust loss (all True with it off, or for ``epnp``).
    inliers: np.ndarray | None = None
    timing_ms: dict[str, float] = field(default_factory=dict)
    failure: Failure | None = None
    heatmaps: np.ndarray | None = None  # (p,h,w), when asked for
    #: The box the keypoints were found in ([x, y, w, h], image pixels), given or detected.
    box: np.ndarray | None = None
    #: The network's crop of that box (:class:`~semkp_rs.crop.CropTransform`): the region its
    #: heatmaps cover; None for a fit of given keypoints.
    crop: CropTransform | None = None
    #: The object detector's score of that box; None when the caller gave the box.
    box_score: float | None = None
    #: The intrinsics of the fit, when known.
    K: np.ndarray | None = None
    #: The object's (or class's) name in the keypoint network.
    name: str | None = None
    #: Shape coefficients of the model (empty for a rigid model or EPnP).
    coeffs: np.ndarray | None = None
    #: The fit's other solutions (a planar shape's mirror pose), as the fit gives them.
    alternatives: tuple = ()
    #: The reported solution is one of ``alternatives`` (the class estimator's viewpoint prior chose it).
    chose_alternative: bool = False
    #: Classes: azimuth, elevation, in-plane (degrees, PASCAL3D+'s) of the rotation seen along the
    #: ray through the object; None for a known object.
    viewpoint: tuple[float, float, float] | None = None
    #: Classes: the permutation of the detected keypoints the pose was fitted with — model keypoint
    #: ``j`` taken at detected keypoint ``keypoint_order[j]`` (a left/right or front/back confusion
    #: of the network, resolved by its azimuth head); None: as detected.
    keypoint_order: np.ndarray | None = None
    #: Classes whose network has the azimuth head: its probability of each azimuth bin (the
    #: first centred on 0°, :func:`semkp_rs.viewpoints.azimuth_bins`); None otherwise.
    azimuth_probs: np.ndarray | None = None
    #: The pose's agreement with all its heatmaps: the mean over keypoints of log(max(heatmap
    #: value at the reprojected keypoint, 0.02)) — 0 is perfect, log 0.02 the worst
    #: (:mod:`semkp_rs.hypotheses`). None when the fit failed or no heatmaps were at hand.
    heatmap_score: float | None = None
    #: How likely the pose is right, in [0, 1]: the network's calibrated probability that its
    #: ADD(-S) error is below a tenth of the object's diameter, from the heatmap agreement
    #: (:mod:`semkp_rs.pose_score`); a network without a calibration gives the geometric mean of
    #: its heatmaps at the reprojected keypoints instead. BOP results files carry it as ``score``.
    pose_score: float | None = None

    def __post_init__(self):
        # Plain strings (files, older callers) become the enum and the typed failure.
        object.__setattr__(self, "status", Status(self.status))
        if isinstance(self.failure, str):
            object.__setattr__(self, "failure", Failure("", self.failure))

    def record(self, name: str) -> dict:
        """The pose's JSON record (``semkp predict``'s objects, a batch job's records): plain
        fields and arrays, written by :func:`semkp_rs.predict_outputs.dumps`; a failed fit has
        null pose fields and its reason in ``failure``. ``name``: the object's."""
        failure = None if self.failure is None else str(self.failure)
        if failure is None and not (self.R is not None and math.isfinite(self.residual)):
            failure = "the fit gave no finite pose"
        return {
            "object": self.obj_id,
            "name": name,
            "box": self.box,
            "box_score": self.box_score,
            "pose_score": self.pose_score,
            "heatmap_score": self.heatmap_score,
            "method": getattr(self.method, "value", self.method),
            "R": self.R,
            "t": self.t,
            "scale": self.scale,
            "translation_2d": self.translation_2d,
            "keypoints": self.keypoints,
            "confidences": self.confidences,
            "residual_px2": self.residual if math.isfinite(self.residual) else None,
            "converged": self.converged,
            "status": str(self.status),
            "inliers": self.inliers,
            "failure": failure,
            "timing_ms": self.timing_ms,
        }

    @property
    def score(self) -> float | None:
        """The detector's box score (:attr:`box_score`; the name before poses had their own)."""
        return self.box_score

    @property
    def cls(self) -> str | None:
        """The class name of a class pose (the network object's name)."""
        return self.name

    @property
    def converged(self) -> bool:
        return self.status in (Status.CONVERGED, Status.BASELINE)

    @cached_property
    def R(self) -> np.ndarray | None:
        # Cached: a weak-perspective pose with K turns its rotation onto the ray (a Rodrigues).
        if self.pose is None:
            return None
        if isinstance(self.pose, WeakPerspectivePose) and self.K is not None:
            return self.pose.to_camera(self.K).R
        return self.pose.R

    @property
    def t(self) -> np.ndarray | None:
        return self.pose.t if isinstance(self.pose, MetricPose) else None

    @property
    def scale(self) -> float | None:
        return self.pose.scale if isinstance(self.pose, WeakPerspectivePose) else None

    @property
    def translation_2d(self) -> np.ndarray | None:
        return self.pose.translation_2d if isinstance(self.pose, WeakPerspectivePose) else None

    def camera_pose(self, K: np.ndarray | None = None) -> MetricPose | None:
        """The camera-frame pose (for drawing): the metric pose itself, or the weak-perspective
        pose placed with ``K`` (default: the fit's own). None when the fit failed."""
        if self.pose is None:
            return None
        if isinstance(self.pose, MetricPose):
            return self.pose
        K = self.K if K is None else K
        if K is None:
            raise InvalidIntrinsicsError("a weak-perspective pose needs K to become a camera pose")
        return self.pose.to_camera(K)
