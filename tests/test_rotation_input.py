"""rotation_error_deg accepts rotations stored to a few digits (BOP's ground truth) within its
tolerance, projecting them onto SO(3), and refuses far-off matrices saying how far off they are."""

import json
from pathlib import Path

import numpy as np
import pytest

import semkp_rs as sk

SAMPLE = Path(sk.__file__).parent / "assets" / "lmo_sample"


def _ground_truth_rotations():
    gt = json.loads((SAMPLE / "test" / "000002" / "scene_gt.json").read_text())
    return [np.reshape(inst["cam_R_m2c"], (3, 3)) for frame in gt.values() for inst in frame]


def _exact(r):
    return sk.project_to_so3(r)


def test_a_rotation_rounded_to_six_digits_gives_the_exact_rotations_error():
    rotations = _ground_truth_rotations()
    estimate = _exact(rotations[0]) @ sk.project_to_so3(np.eye(3) + 0.2 * np.triu(np.ones((3, 3)), 1))
    for r in rotations:
        exact = _exact(r)
        rounded = np.round(exact, 6)  # as scene_gt.json stores it
        assert np.abs(rounded.T @ rounded - np.eye(3)).max() > 0
        want = sk.rotation_error_deg(estimate, exact)
        assert sk.rotation_error_deg(estimate, rounded) == pytest.approx(want, abs=1e-4)
        assert sk.rotation_error_deg(rounded, estimate) == pytest.approx(want, abs=1e-4)
        assert sk.rotation_error_deg(rounded, exact) < 1e-4


def test_lmo_sized_deviations_are_accepted_and_projected():
    exact = _exact(_ground_truth_rotations()[3])
    off = exact @ np.diag([1.0045, 1.0, 0.9955])  # |RᵀR − I| ≈ 9.0e-3, LM-O's worst
    assert 8.5e-3 < np.abs(off.T @ off - np.eye(3)).max() < 1e-2
    # Projected to the nearest rotation: it stays within a fraction of a degree of the exact one.
    assert sk.rotation_error_deg(off, exact) < 0.5
    assert sk.rotation_error_deg(exact, exact) == pytest.approx(0.0, abs=1e-6)


def test_a_matrix_off_by_a_tenth_is_refused_with_the_number():
    far = _exact(_ground_truth_rotations()[1]) @ np.diag([np.sqrt(1.1), 1.0, 1.0])  # RᵀR − I = 0.1
    with pytest.raises(sk.InvalidInputError, match=r"R1 is not a rotation matrix: .*= 0\.100 .*0\.01"):
        sk.rotation_error_deg(far, np.eye(3))
    with pytest.raises(sk.InvalidInputError, match=r"R2 is not a rotation matrix: .*= 3\.000"):
        sk.rotation_error_deg(np.eye(3), 2 * np.eye(3))


def test_a_reflection_is_refused_as_one():
    with pytest.raises(sk.InvalidInputError, match=r"R2 .*reflection: det = -1\.0"):
        sk.rotation_error_deg(np.eye(3), np.diag([1.0, 1.0, -1.0]))
