"""Why a pose fails: its keypoints against the true projections, their spread, the signed depth
error, and ADD(-S) with the true rotation or the true translation put in.

A pose can fail in rotation or in translation; at LM-O's distances a depth error of a few per
cent fails ADD(-S)@0.1d for the small objects even when the rotation is right. These numbers
tell which, and whether the keypoints are biased (a spread ratio below 1: shrunk toward their
centre, which puts a full-perspective fit too far away) or just noisy. Pure functions, one per
quantity; :func:`diagnose` gathers them for one pose and :func:`diagnosis_row` for a table row.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from semkp_rs import metrics
from semkp_rs._core import rotation_error_deg
from semkp_rs.camera import project

#: The keys of a :func:`diagnosis_row`, in the order the reports list them.
DIAGNOSIS_ROW_KEYS = (
    "n", "n_keypoints", "kp_median_px", "kp_within_3px", "kp_beyond_15px", "spread_ratio", "depth_err_mm",
    "depth_err_pct", "add_true_R", "add_true_t",
)  # fmt: skip

#: A keypoint this close to its true projection (px) counts as right …
KEYPOINT_NEAR_PX = 3.0
#: … and one farther than this as a gross error (an outlier for the fit).
KEYPOINT_FAR_PX = 15.0

#: The most model vertices the substituted ADD(-S) distances are computed over (every k-th):
#: ADD-S is quadratic in them (LM-O's eggbox has 7862), and a diagnosis needs no more.
DIAGNOSIS_VERTICES = 2000

NAN = float("nan")


def subsample(verts: np.ndarray, most: int = DIAGNOSIS_VERTICES) -> np.ndarray:
    """Every k-th vertex, at most ``most`` of them."""
    return verts[:: max(1, -(-len(verts) // most))]


@dataclass(frozen=True)
class PoseDiagnosis:
    """One pose's diagnostics against the symmetric copy of its ground truth nearest to it.

    ``keypoint_errors`` (px, one per keypoint) and ``spread_ratio`` need only the keypoints;
    ``depth_error`` (mm, estimate − truth along the camera axis: positive is too far) and its
    share of the true depth ``depth_error_pct``, and the ADD(-S) distances with the true rotation
    (``add_true_rotation``) or the true translation (``add_true_translation``) put into the pose,
    need a metric pose (NaN without one)."""

    keypoint_errors: np.ndarray
    spread_ratio: float
    depth_error: float = NAN
    depth_error_pct: float = NAN
    add_true_rotation: float = NAN
    add_true_translation: float = NAN


def spread(points_2d: np.ndarray) -> float:
    """The mean distance of 2D points to their centroid."""
    return float(np.mean(np.linalg.norm(points_2d - points_2d.mean(axis=0), axis=1)))


def spread_ratio(predicted: np.ndarray, true: np.ndarray) -> float:
    """:func:`spread` of the predicted keypoints over that of the true ones (1: unbiased in
    scale; below 1: shrunk toward their centre); NaN for a degenerate true set."""
    s = spread(true)
    # Relative to the coordinates' size: a set of coincident points has a rounding-error spread.
    return spread(predicted) / s if s > 1e-9 * max(1.0, float(np.abs(true).max())) else NAN


def truth_copies(R_gt: np.ndarray, t_gt: np.ndarray, symmetries) -> list[tuple[np.ndarray, np.ndarray]]:
    """The ground truth and its symmetric copies ``(R R_k, t + R t_k)`` (BOP's convention)."""
    return [(R_gt, t_gt)] + [(R_gt @ Rk, t_gt + R_gt @ tk) for Rk, tk in symmetries]


def nearest_truth(copies, R_est: np.ndarray | None, keypoints: np.ndarray, keypoints_3d, K):
    """The copy the rotation error is measured against (the smallest geodesic distance to
    ``R_est``), or without a rotation the copy whose projected keypoints are nearest."""
    if R_est is not None:
        return min(copies, key=lambda c: rotation_error_deg(R_est, c[0]))

    def distance(copy) -> float:
        return float(np.mean(np.linalg.norm(project(keypoints_3d, *copy, K) - keypoints, axis=1)))

    return min(copies, key=distance)


def diagnose(
    keypoints: np.ndarray,
    R_est: np.ndarray | None,
    t_est: np.ndarray | None,
    copies: list[tuple[np.ndarray, np.ndarray]],
    keypoints_3d: np.ndarray,
    verts: np.ndarray,
    K: np.ndarray,
    symmetric: bool,
) -> PoseDiagnosis:
    """The diagnostics of one pose (``R_est``/``t_est`` None where the fit gave none) whose
    network keypoints are ``keypoints`` (p,2), against the nearest of ``copies``."""
    R_gt, t_gt = nearest_truth(copies, R_est, keypoints, keypoints_3d, K)
    true_2d = project(keypoints_3d, R_gt, t_gt, K)
    errors = np.linalg.norm(keypoints - true_2d, axis=1)
    ratio = spread_ratio(keypoints, true_2d)
    if R_est is None or t_est is None:
        return PoseDiagnosis(errors, ratio)
    add_fn = metrics.adds_error if symmetric else metrics.add_error
    verts = subsample(verts)
    depth = float(t_est[2] - t_gt[2])
    return PoseDiagnosis(
        errors, ratio,
        depth_error=depth,
        depth_error_pct=100.0 * depth / float(t_gt[2]) if t_gt[2] != 0 else NAN,
        add_true_rotation=add_fn(verts, R_gt, t_est, R_gt, t_gt),
        add_true_translation=add_fn(verts, R_est, t_gt, R_gt, t_gt),
    )  # fmt: skip


def _median(values) -> float | None:
    values = np.asarray(values, float)
    values = values[np.isfinite(values)]
    return float(np.median(values)) if values.size else None


def diagnosis_row(diagnoses: Sequence[PoseDiagnosis | None], diameters: Sequence[float]) -> dict:
    """A table row of diagnostics over poses (None: no keypoints, e.g. no box was found; they
    count in ``n`` and nowhere else): keypoint error median and shares, the median spread ratio,
    the median signed depth error (mm and %), and the ADD(-S)@0.1d share with the true rotation
    and with the true translation put in (a pose without a metric fit counts as a miss)."""
    seen = [(d, dia) for d, dia in zip(diagnoses, diameters) if d is not None]
    errors = np.concatenate([d.keypoint_errors for d, _ in seen]) if seen else np.zeros(0)
    errors = errors[np.isfinite(errors)]

    def share(ok) -> float | None:
        return float(np.mean(ok)) if len(ok) else None

    threshold = [metrics.ADD_FRACTION * dia for _, dia in seen]
    return {
        "n": len(diagnoses),
        "n_keypoints": int(errors.size),
        "kp_median_px": float(np.median(errors)) if errors.size else None,
        "kp_within_3px": share(errors <= KEYPOINT_NEAR_PX),
        "kp_beyond_15px": share(errors > KEYPOINT_FAR_PX),
        "spread_ratio": _median([d.spread_ratio for d, _ in seen]),
        "depth_err_mm": _median([d.depth_error for d, _ in seen]),
        "depth_err_pct": _median([d.depth_error_pct for d, _ in seen]),
        # NaN compares False: a pose without a metric fit is a miss.
        "add_true_R": share([d.add_true_rotation < th for (d, _), th in zip(seen, threshold)]),
        "add_true_t": share([d.add_true_translation < th for (d, _), th in zip(seen, threshold)]),
    }
