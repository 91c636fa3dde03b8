"""Synthetic scenes with known pose: uniform random rotations and weak-perspective projections.

Used by the demo, the tests and the benchmarks so that all three build scenes the same way.
"""

from __future__ import annotations

import numpy as np


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A rotation drawn uniformly over SO(3) (from a uniform unit quaternion)."""
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def project_weak(points: np.ndarray, R: np.ndarray, scale: float, t: np.ndarray) -> np.ndarray:
    """Scaled-orthographic pixels ``scale * (R X)[:2] + t``."""
    return scale * (points @ R.T)[:, :2] + t
