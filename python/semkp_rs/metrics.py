"""Pose error metrics: geodesic rotation error, translation error, ADD(-S), 2D projection error."""

from __future__ import annotations

import numpy as np

from semkp_rs._core import rotation_error_deg
from semkp_rs.camera import project

__all__ = [
    "acc_pi_over_6",
    "add_error",
    "adds_error",
    "projection_error",
    "rotation_error_deg",
    "translation_error",
]


def translation_error(t_est: np.ndarray, t_gt: np.ndarray) -> float:
    """‖t_est − t_gt‖ in the translations' units (LM-O: mm)."""
    return float(np.linalg.norm(np.asarray(t_est, float) - np.asarray(t_gt, float)))


def _transform(points: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    return points @ np.asarray(R, float).T + np.asarray(t, float)


def add_error(points: np.ndarray, R_est, t_est, R_gt, t_gt) -> float:
    """ADD (Hinterstoisser et al. 2012): mean distance between corresponding model points."""
    d = _transform(points, R_est, t_est) - _transform(points, R_gt, t_gt)
    return float(np.linalg.norm(d, axis=1).mean())


def adds_error(points: np.ndarray, R_est, t_est, R_gt, t_gt, chunk: int = 1024) -> float:
    """ADD-S for symmetric objects: mean distance from each GT point to the closest estimated point."""
    gt = _transform(points, R_gt, t_gt)
    origin = gt.mean(axis=0)  # centre both sets: float32 distances stay accurate at large depths
    est = (_transform(points, R_est, t_est) - origin).astype(np.float32)
    gt = (gt - origin).astype(np.float32)
    est_sq = (est**2).sum(axis=1)
    nearest = np.empty(len(gt), np.float64)
    for i in range(0, len(gt), chunk):
        g = gt[i : i + chunk]
        d2 = (g**2).sum(axis=1)[:, None] + est_sq[None, :] - 2.0 * g @ est.T
        nearest[i : i + chunk] = np.sqrt(np.maximum(d2.min(axis=1), 0.0))
    return float(nearest.mean())


def projection_error(points: np.ndarray, K: np.ndarray, R_est, t_est, R_gt, t_gt) -> float:
    """Mean 2D distance (px) between the model points projected with both poses."""
    d = project(points, R_est, t_est, K) - project(points, R_gt, t_gt, K)
    return float(np.linalg.norm(d, axis=1).mean())


def acc_pi_over_6(rotation_errors_deg) -> float:
    """Fraction of rotation errors below π/6 (30°), the viewpoint accuracy of PASCAL3D+ papers."""
    e = np.asarray(rotation_errors_deg, float)
    return float(np.mean(e < 30.0)) if e.size else float("nan")
