"""Why a pose fails: the diagnostics against ground truth built here, where every number is known."""

from __future__ import annotations

import numpy as np
import pytest

from semkp_rs import metrics
from semkp_rs.camera import project
from semkp_rs.evaluation.diagnostics import (
    DIAGNOSIS_ROW_KEYS,
    diagnose,
    diagnosis_row,
    nearest_truth,
    spread_ratio,
    truth_copies,
)
from semkp_rs.evaluation.instances import check_summary

K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
R_GT = np.eye(3)
T_GT = np.array([10.0, -20.0, 1000.0])


def _rot_z(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def _object(seed=0):
    rng = np.random.default_rng(seed)
    keypoints_3d = rng.uniform(-50, 50, (10, 3))
    verts = rng.uniform(-50, 50, (200, 3))
    return keypoints_3d, verts


def test_a_shrunk_keypoint_set_has_its_shrink_as_spread_ratio():
    true = project(_object()[0], R_GT, T_GT, K)
    centre = true.mean(axis=0)
    for factor in (0.97, 1.0, 1.05):
        assert spread_ratio(centre + factor * (true - centre), true) == pytest.approx(factor)
    assert spread_ratio(true + [5.0, -3.0], true) == pytest.approx(1.0)  # a shift is not a scale
    assert np.isnan(spread_ratio(true, np.repeat(true[:1], len(true), axis=0)))


def test_true_keypoints_and_pose_diagnose_as_perfect():
    kp3, verts = _object()
    kp = project(kp3, R_GT, T_GT, K)
    d = diagnose(kp, R_GT, T_GT, truth_copies(R_GT, T_GT, []), kp3, verts, K, symmetric=False)
    assert np.allclose(d.keypoint_errors, 0, atol=1e-9) and d.spread_ratio == pytest.approx(1.0)
    assert d.depth_error == pytest.approx(0) and d.depth_error_pct == pytest.approx(0)
    assert d.add_true_rotation == pytest.approx(0, abs=1e-9)
    assert d.add_true_translation == pytest.approx(0, abs=1e-9)


def test_a_pose_too_far_has_its_signed_depth_error_and_is_right_with_the_true_translation():
    kp3, verts = _object()
    kp = project(kp3, R_GT, T_GT, K)
    far = T_GT * 1.03  # along the viewing ray: the same image centre, 3 % too far
    R_off = _rot_z(4.0)
    d = diagnose(kp, R_off, far, truth_copies(R_GT, T_GT, []), kp3, verts, K, symmetric=False)
    assert d.depth_error == pytest.approx(30.0) and d.depth_error_pct == pytest.approx(3.0)
    # The true rotation put in: only the translation's error is left.
    assert d.add_true_rotation == pytest.approx(np.linalg.norm(far - T_GT))
    # The true translation put in: only the rotation's.
    assert d.add_true_translation == pytest.approx(metrics.add_error(verts, R_off, T_GT, R_GT, T_GT))


def test_a_symmetric_object_is_diagnosed_against_its_nearest_copy():
    kp3, verts = _object()
    flip = _rot_z(180.0)
    shift = np.array([0.0, 0.0, 5.0])
    copies = truth_copies(R_GT, T_GT, [(flip, shift)])
    R_copy, t_copy = copies[1]
    assert np.allclose(R_copy, flip) and np.allclose(t_copy, T_GT + shift)
    # A pose at the copy, with the copy's keypoints: perfect against the copy.
    kp = project(kp3, R_copy, t_copy, K)
    d = diagnose(kp, R_copy @ _rot_z(1.0), t_copy, copies, kp3, verts, K, symmetric=True)
    assert np.allclose(d.keypoint_errors, 0, atol=1e-9) and d.depth_error == pytest.approx(0)
    # Without a rotation the keypoints choose the copy.
    chosen = nearest_truth(copies, None, kp, kp3, K)
    assert np.allclose(chosen[0], flip)


def test_a_row_counts_keypoints_shares_and_substituted_poses():
    kp3, verts = _object()
    true = project(kp3, R_GT, T_GT, K)
    copies = truth_copies(R_GT, T_GT, [])
    noisy = true.copy()
    noisy[:5] += [2.0, 0.0]  # five within 3 px
    noisy[5:8] += [10.0, 0.0]  # three between
    noisy[8:] += [40.0, 0.0]  # two beyond 15 px
    good = diagnose(noisy, R_GT, T_GT * 1.01, copies, kp3, verts, K, symmetric=False)
    no_pose = diagnose(true, None, None, copies, kp3, verts, K, symmetric=False)
    diameter = 100.0
    row = diagnosis_row([good, no_pose, None], [diameter] * 3)
    assert tuple(row) == DIAGNOSIS_ROW_KEYS
    assert row["n"] == 3 and row["n_keypoints"] == 20
    assert row["kp_within_3px"] == pytest.approx(15 / 20) and row["kp_beyond_15px"] == pytest.approx(2 / 20)
    assert row["depth_err_pct"] == pytest.approx(1.0)  # the pose without a fit has no depth
    # 10 mm off with the true rotation: exactly 0.1 d is not below it; the pose without a fit misses.
    assert row["add_true_R"] == 0.0 and row["add_true_t"] == pytest.approx(0.5)
    empty = diagnosis_row([None], [diameter])
    assert empty["n"] == 1 and empty["kp_median_px"] is None and empty["add_true_R"] is None


def test_a_summary_checks_its_diagnostics():
    row = {"n": 1, "failed": 0, "rot_mean": 1.0, "rot_median": 1.0, "trans_mean": None, "trans_median": None,
           "add_01d": None, "proj_5px": None, "acc_pi_6": 1.0}  # fmt: skip
    diag = diagnosis_row([None], [1.0])
    summary = {"variants": {"fp": {"all": row}}, "diagnostics": {"fp": {"all": diag}}, "stage_ms": {}}
    assert check_summary(summary) is summary
    for bad in ({**diag, "extra": 1}, {**diag, "n": "one"}, "row"):
        with pytest.raises(Exception, match="diagnostics"):
            check_summary({**summary, "diagnostics": {"fp": {"all": bad}}})
    with pytest.raises(Exception, match="diagnostics"):
        check_summary({**summary, "diagnostics": ["fp"]})


def test_degenerate_truths_give_nan_not_errors():
    from semkp_rs.evaluation.diagnostics import subsample

    assert len(subsample(np.zeros((0, 3)))) == 0 and len(subsample(np.zeros((5000, 3)))) <= 2000
    kp3, verts = _object()
    kp = project(kp3, R_GT, T_GT, K)
    at_zero_depth = np.array([0.0, 0.0, 0.0])
    d = diagnose(kp, R_GT, T_GT, [(R_GT, at_zero_depth)], kp3, verts, K, symmetric=False)
    assert np.isnan(d.depth_error_pct)
