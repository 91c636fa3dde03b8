"""Pose metrics against hand-computed values."""

import numpy as np
import pytest

from semkp_rs import metrics
from semkp_rs.synthetic import random_rotation


def test_add_adds_and_projection_on_known_offsets(rng):
    pts = rng.normal(scale=50.0, size=(300, 3))
    R = random_rotation(rng)
    t = np.array([10.0, -20.0, 800.0])
    assert metrics.add_error(pts, R, t, R, t) == pytest.approx(0.0, abs=1e-9)
    shift = np.array([3.0, 4.0, 0.0])
    assert metrics.add_error(pts, R, t + shift, R, t) == pytest.approx(5.0)
    assert metrics.translation_error(t + shift, t) == pytest.approx(5.0)
    # ADD-S never exceeds ADD, and is ~0 for a pose that only permutes the points among themselves.
    R2 = random_rotation(rng) @ R
    assert metrics.adds_error(pts, R2, t, R, t) <= metrics.add_error(pts, R2, t, R, t)
    angles = np.linspace(0, 2 * np.pi, 360, endpoint=False)
    ring = np.stack([np.cos(angles), np.sin(angles), np.zeros(360)], 1) * 40
    about_z = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert metrics.adds_error(ring, R @ about_z, t, R, t) < 1e-2  # float32 distances: µm-level
    assert metrics.add_error(ring, R @ about_z, t, R, t) > 50.0
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    # A lateral shift of 1.6 mm at 800 mm depth moves every point by ~1 px (depth varies a little).
    e = metrics.projection_error(pts, K, R, t + [1.6, 0, 0], R, t)
    assert e == pytest.approx(1.0, rel=0.1)


def test_acc_pi_over_6():
    assert metrics.acc_pi_over_6([1.0, 29.9, 30.0, 90.0]) == 0.5
    assert np.isnan(metrics.acc_pi_over_6([]))
