"""Discrete object symmetries (BOP's ``symmetries_discrete``) and a canonical keypoint labelling.

A symmetric object looks the same under pose ``(R, t)`` and ``(R R_k, t + R t_k)`` for each of its
symmetry transforms ``X ↦ R_k X + t_k``. Ground-truth keypoints projected with the annotated pose
then name *different* image points for identical-looking views, which no network can learn.
:func:`canonical_keypoints` picks, per view, the symmetric copy of the keypoints seen from the
side nearest a fixed reference direction, so the label is a function of the appearance. Metrics
(:func:`symmetric_rotation_error_deg`) take the minimum over the copies, as BOP does.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from semkp_rs._core import rotation_error_deg

#: Direction in the model frame that canonical labels see the object from (generic: not on any
#: usual symmetry axis or plane, so no two symmetric copies tie).
REFERENCE_VIEW = np.array([0.6, 0.3, 0.74]) / np.linalg.norm([0.6, 0.3, 0.74])

Symmetries = list[tuple[np.ndarray, np.ndarray]]  # (R_k (3,3), t_k (3,)), identity excluded


def load_symmetries(root: str | Path) -> dict[int, Symmetries]:
    """The discrete symmetries per object id from a BOP dataset's ``models_info.json``
    (:func:`semkp_rs.datasets.bop_scenes.read_models_info`, the one reader of that file)."""
    from semkp_rs.datasets.bop_scenes import read_models_info

    return read_models_info(Path(root)).symmetries


def canonical_keypoints(
    points: np.ndarray, R: np.ndarray, t: np.ndarray, symmetries: Symmetries
) -> np.ndarray:
    """The symmetric copy of ``points`` (model frame) whose camera direction is nearest
    :data:`REFERENCE_VIEW`; projected with the annotated ``(R, t)`` they label this view."""
    if not symmetries:
        return points
    centre = -R.T @ t  # the camera centre in the model frame
    best, best_dot = points, float(REFERENCE_VIEW @ (centre / np.linalg.norm(centre)))
    for Rk, tk in symmetries:
        c = Rk.T @ (centre - tk)  # the camera centre in the frame of this symmetric copy
        d = float(REFERENCE_VIEW @ (c / np.linalg.norm(c)))
        if d > best_dot:
            best, best_dot = points @ Rk.T + tk, d
    return best


def symmetric_rotation_error_deg(R_est: np.ndarray, R_gt: np.ndarray, symmetries: Symmetries) -> float:
    """The smallest geodesic error between ``R_est`` and the ground truth or one of its symmetric copies."""
    return min(
        [rotation_error_deg(R_est, R_gt)] + [rotation_error_deg(R_est, R_gt @ Rk) for Rk, _ in symmetries]
    )


def symmetric_translation_error(
    t_est: np.ndarray, R_gt: np.ndarray, t_gt: np.ndarray, symmetries: Symmetries
) -> float:
    """The smallest distance between ``t_est`` and the translation of the ground truth or a copy."""
    cands = [t_gt] + [t_gt + R_gt @ tk for _, tk in symmetries]
    return float(min(np.linalg.norm(np.asarray(t_est) - c) for c in cands))
