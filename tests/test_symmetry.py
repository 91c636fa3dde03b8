"""Discrete symmetries: canonical keypoint labels and symmetric pose errors."""

from pathlib import Path

import numpy as np
import pytest

from conftest import project, random_rotation
from semkp_rs.datasets import BopDataset
from semkp_rs.symmetry import (
    canonical_keypoints,
    load_symmetries,
    symmetric_rotation_error_deg,
    symmetric_translation_error,
)

SAMPLE = Path(__file__).resolve().parents[1] / "python" / "semkp_rs" / "assets" / "lmo_sample"
# A half turn about the z axis through (5, -3, ·): X ↦ Rk X + tk.
RK = np.diag([-1.0, -1.0, 1.0])
TK = np.array([10.0, -6.0, 0.0])


def test_lmo_eggbox_and_glue_have_one_symmetry_each():
    syms = load_symmetries(SAMPLE)
    assert sorted(syms) == [10, 11] and all(len(v) == 1 for v in syms.values())
    Rk, tk = syms[10][0]
    assert np.allclose(Rk @ Rk.T, np.eye(3)) and np.degrees(np.arccos((np.trace(Rk) - 1) / 2)) > 179.0
    assert BopDataset(SAMPLE).symmetries.keys() == syms.keys()


def test_identical_views_get_identical_labels(rng):
    points = rng.uniform(-40, 40, size=(8, 3))
    flips = 0
    for _ in range(50):
        R = random_rotation(rng)
        t = np.array([*rng.uniform(-50, 50, size=2), 600.0])
        twin_R, twin_t = R @ RK, t + R @ TK  # the same image, the other labelling
        a = project(canonical_keypoints(points, R, t, [(RK, TK)]), R, t)
        b = project(canonical_keypoints(points, twin_R, twin_t, [(RK, TK)]), twin_R, twin_t)
        assert np.allclose(a, b, atol=1e-9)
        flips += not np.allclose(a, project(points, R, t))
    assert 10 < flips < 40  # about half the views take the symmetric copy
    assert canonical_keypoints(points, R, t, []) is points


def test_symmetric_errors_take_the_nearest_copy(rng):
    R = random_rotation(rng)
    t = np.array([1.0, 2.0, 500.0])
    assert symmetric_rotation_error_deg(R @ RK, R, [(RK, TK)]) == pytest.approx(0.0, abs=1e-6)
    assert symmetric_rotation_error_deg(R @ RK, R, []) == pytest.approx(180.0, abs=1e-6)
    assert symmetric_translation_error(t + R @ TK, R, t, [(RK, TK)]) == pytest.approx(0.0, abs=1e-9)
    assert symmetric_translation_error(t + R @ TK, R, t, []) == pytest.approx(np.linalg.norm(TK))
