"""Synthetic scenes with known pose for the Python tests."""

from __future__ import annotations

import numpy as np
import pytest

K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def project(X: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray = K) -> np.ndarray:
    x = (K @ (X @ R.T + t).T).T
    return x[:, :2] / x[:, 2:]


def project_weak(X: np.ndarray, R: np.ndarray, s: float, t: np.ndarray) -> np.ndarray:
    return s * (X @ R.T)[:, :2] + t


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
