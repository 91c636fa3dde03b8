"""The pose score: how likely a pose is right, from how well it explains its heatmaps.

A pose's reprojected keypoints are compared with the network's heatmaps (:func:`pose_features`:
the log-agreement of :func:`semkp_rs.hypotheses.heatmap_score`, the agreement relative to each
heatmap's peak, the peaks' mean height, how well the projected keypoints fill the box, and the
share of keypoints the robust fit kept). A :class:`PoseScoreCalibration` — a logistic regression
of "ADD(-S) below 0.1 d" on those features with one offset per object, fitted on a network's
training-range frames (``semkp calibrate-score``) and stored in the network's metadata — turns
them into a probability. A network without one scores a pose by the geometric mean of its
heatmaps at the reprojected keypoints (:func:`uncalibrated_score`), in [0, 1] but no probability.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from semkp_rs.errors import ModelFileError

#: The features of :func:`pose_features`, in order (names as stored with a calibration).
FEATURES = ("heatmap_score", "relative_agreement", "peak_height", "box_agreement", "inlier_share")

#: Ridge on the standardised weights and the object offsets of a calibration: with a few hundred
#: poses per network, it keeps a rarely seen object's offset near the common one.
CALIBRATION_RIDGE = 1.0


def box_agreement(points: np.ndarray, box) -> float:
    """IoU of the box around the projected keypoints (image pixels, NaN ignored) with the box the
    keypoints were found in ([x, y, w, h]); 0 when nothing projects in front of the camera."""
    pts = points[np.all(np.isfinite(points), axis=1)]
    if not len(pts) or box is None:
        return 0.0
    (x0, y0), (x1, y1) = pts.min(axis=0), pts.max(axis=0)
    bx, by, bw, bh = (float(v) for v in box)
    iw = max(0.0, min(x1, bx + bw) - max(x0, bx))
    ih = max(0.0, min(y1, by + bh) - max(y0, by))
    inter = iw * ih
    union = (x1 - x0) * (y1 - y0) + bw * bh - inter
    return float(inter / union) if union > 0 else 0.0


def pose_features(
    values: np.ndarray, peaks: np.ndarray, log_agreement: float, points: np.ndarray, box, inliers
) -> np.ndarray:
    """The :data:`FEATURES` of one pose: ``values`` (p,) its heatmaps at the reprojected keypoints,
    ``peaks`` (p,) each heatmap's maximum, ``log_agreement`` its heatmap score, ``points`` (p, 2)
    the reprojected keypoints in image pixels, ``box`` the crop's box, ``inliers`` (p,) or None."""
    heights = np.clip(peaks, 1e-6, None)
    relative = float(np.mean(np.clip(values / heights, 0.0, 1.0)))
    kept = 1.0 if inliers is None else float(np.mean(np.asarray(inliers, bool)))
    return np.array(
        [log_agreement, relative, float(np.mean(np.clip(peaks, 0.0, 1.0))), box_agreement(points, box), kept]
    )


def uncalibrated_score(log_agreement: float) -> float:
    """The score of a network without a calibration: the geometric mean of the heatmaps at the
    reprojected keypoints (each floored as in the heatmap score)."""
    return float(math.exp(log_agreement))


#: The largest magnitude of a calibration's numbers (fitted ones are of order 1), and the least
#: feature scale: bounds under which every score of finite features is a finite number.
CALIBRATION_LIMIT = 1e6
MIN_SCALE = 1e-6


def _bounded(x) -> bool:
    return isinstance(x, float) and math.isfinite(x) and abs(x) <= CALIBRATION_LIMIT


@dataclass(frozen=True)
class PoseScoreCalibration:
    """A logistic regression of pose correctness on the standardised :data:`FEATURES`:
    ``p = σ(Σ w_i (x_i − mean_i) / scale_i + offset(object))``, where ``offset(object)`` is the
    object's entry of ``object_offsets`` or ``offset`` for an object the calibration did not see.
    ``calibrated_on`` says on what (dataset, frames, boxes, poses)."""

    mean: tuple[float, ...]
    scale: tuple[float, ...]
    weights: tuple[float, ...]
    offset: float
    object_offsets: dict[int, float] = field(default_factory=dict)
    calibrated_on: str = ""

    def __post_init__(self):
        self.check()

    def check(self) -> None:
        """Every number finite and within :data:`CALIBRATION_LIMIT`, one of each per feature,
        scales at least :data:`MIN_SCALE`; else ModelFileError. (Finite but extreme numbers would
        make a score's logit inf − inf: NaN.)"""

        def bad(why: str) -> ModelFileError:
            return ModelFileError(f"malformed pose-score calibration: {why}")

        n = len(FEATURES)
        for name in ("mean", "scale", "weights"):
            v = getattr(self, name)
            if len(v) != n or not all(_bounded(x) for x in v):
                raise bad(f"{name} must be {n} finite numbers within ±{CALIBRATION_LIMIT:g}, got {v!r}")
        if not all(s >= MIN_SCALE for s in self.scale):
            raise bad(f"scale must be at least {MIN_SCALE:g}, got {self.scale}")
        offsets = [self.offset, *self.object_offsets.values()]
        if not all(_bounded(x) for x in offsets):
            raise bad(f"offsets must be finite numbers within ±{CALIBRATION_LIMIT:g}")

    def probability(self, features: np.ndarray, obj_id: int) -> float:
        """The calibrated probability that the pose with these features is right."""
        z = (np.asarray(features, float) - np.asarray(self.mean)) / np.asarray(self.scale)
        logit = float(np.dot(self.weights, z)) + self.object_offsets.get(int(obj_id), self.offset)
        if not math.isfinite(logit):  # a non-finite feature: nothing says the pose is right
            return 0.0
        return float(1.0 / (1.0 + math.exp(-min(max(logit, -50.0), 50.0))))

    def to_dict(self) -> dict:
        return {
            "features": list(FEATURES), "mean": list(self.mean), "scale": list(self.scale),
            "weights": list(self.weights), "offset": self.offset,
            "object_offsets": {str(k): v for k, v in sorted(self.object_offsets.items())},
            "calibrated_on": self.calibrated_on,
        }  # fmt: skip

    @classmethod
    def from_dict(cls, d) -> PoseScoreCalibration:
        """The calibration of a network's metadata; ModelFileError when malformed."""
        try:
            if list(d["features"]) != list(FEATURES):
                raise ValueError(f"features {d['features']} are not this version's {list(FEATURES)}")
            return cls(
                tuple(float(v) for v in d["mean"]), tuple(float(v) for v in d["scale"]),
                tuple(float(v) for v in d["weights"]), float(d["offset"]),
                {int(k): float(v) for k, v in dict(d.get("object_offsets", {})).items()},
                str(d.get("calibrated_on", "")),
            )  # fmt: skip
        except (ValueError, KeyError, TypeError, AttributeError) as e:
            raise ModelFileError(f"malformed pose-score calibration: {e}") from None


def fit_calibration(
    features: np.ndarray,
    correct: np.ndarray,
    obj_ids,
    calibrated_on: str = "",
    ridge: float = CALIBRATION_RIDGE,
) -> PoseScoreCalibration:
    """The logistic regression of ``correct`` (n,) on ``features`` (n, len(FEATURES)) with one
    offset per object of ``obj_ids`` (n,), by Newton's method with a ridge of ``ridge``."""
    X = np.asarray(features, float)
    y = np.asarray(correct, float)
    ids = [int(o) for o in obj_ids]
    if X.ndim != 2 or X.shape[1] != len(FEATURES) or len(X) != len(y) or len(ids) != len(y):
        raise ValueError(f"features must be (n, {len(FEATURES)}) beside n labels and n object ids")
    if not len(y) or not np.all(np.isfinite(X)):
        raise ValueError("a calibration needs poses with finite features")
    if y.min() == y.max():
        raise ValueError("a calibration needs both right and wrong poses")
    objects = sorted(set(ids))
    mean, scale = X.mean(axis=0), X.std(axis=0)
    scale = np.where(scale >= MIN_SCALE, scale, 1.0)  # a constant feature: weight ~0 through the ridge
    onehot = np.array([[o == k for k in objects] for o in ids], float)
    Z = np.c_[(X - mean) / scale, onehot, np.ones(len(y))]
    # The ridge on the weights and the per-object offsets (not the common offset) shrinks each
    # object's offset toward the common one.
    penalty = np.r_[np.full(Z.shape[1] - 1, ridge), 0.0]
    w = np.zeros(Z.shape[1])
    for _ in range(100):
        p = 1.0 / (1.0 + np.exp(-np.clip(Z @ w, -50, 50)))
        grad = Z.T @ (p - y) + penalty * w
        hess = (Z * (p * (1 - p))[:, None]).T @ Z + np.diag(penalty + 1e-9)
        step = np.linalg.solve(hess, grad)
        w -= step
        if np.max(np.abs(step)) < 1e-10:
            break
    nf = len(FEATURES)
    common = float(w[-1])
    return PoseScoreCalibration(
        tuple(float(v) for v in mean), tuple(float(v) for v in scale), tuple(float(v) for v in w[:nf]),
        common, {o: common + float(w[nf + k]) for k, o in enumerate(objects)}, calibrated_on,
    )  # fmt: skip


__all__ = [
    "CALIBRATION_RIDGE",
    "FEATURES",
    "PoseScoreCalibration",
    "box_agreement",
    "fit_calibration",
    "pose_features",
    "uncalibrated_score",
]
