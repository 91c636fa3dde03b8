"""Synthetic scenes with known pose for the Python tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from semkp_rs import camera
from semkp_rs.synthetic import project_weak, random_rotation

__all__ = ["K", "project", "project_weak", "random_rotation"]

K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])


def project(X: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray = K) -> np.ndarray:
    return camera.project(X, R, t, K)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def bop_fixture(tmp_path_factory) -> Path:
    """A generated BOP-format dataset (24 frames, objects 1 and 2) with exact poses."""
    from bop_fixture import write_bop_fixture

    return write_bop_fixture(tmp_path_factory.mktemp("bop"))
