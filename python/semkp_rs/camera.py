"""Pinhole projection, the one place the Python side maps camera-frame points to pixels."""

from __future__ import annotations

import numpy as np


def project(points: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixels (p, 2) of model points (p, 3) posed by ``X_cam = R X + t`` and seen through ``K``."""
    x = (np.asarray(points, float) @ np.asarray(R, float).T + np.asarray(t, float)) @ np.asarray(K, float).T
    return x[:, :2] / x[:, 2:]
