"""The fitting core's round-2 API from Python: robust loss, estimated prior, stop reasons,
planar alternatives, coefficient spreads, and the PASCAL3D+ keypoint loader."""

import json
from pathlib import Path

import numpy as np
import pytest

import semkp_rs as sk
from semkp_rs.camera import project
from semkp_rs.datasets.pascal3d import common_keypoints, instance_array, load_cad_keypoints
from semkp_rs.synthetic import project_weak, random_rotation

K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])
SHARED_CAD = Path(__file__).parents[2] / "shared" / "data" / "pascal3d_cad"
MONITOR = np.array([[-0.38, 0.0, -0.24], [0.38, 0.0, -0.24], [0.38, 0.0, 0.3], [-0.38, 0.0, 0.3]])


def test_planar_monitor_reports_its_reversal_and_perspective_picks_the_truth(rng):
    model = sk.ShapeModel(MONITOR)
    found = right = 0
    for _ in range(100):
        R = random_rotation(rng)
        t = np.array([0.0, 0.0, 2.0])
        uv = project(MONITOR, R, t, K)
        if np.linalg.matrix_rank(uv - uv.mean(0), tol=1.0) < 2:
            continue  # edge-on
        wp = sk.fit_weak_perspective(project_weak(MONITOR, R, 300.0, np.array([320.0, 240.0])), model)
        assert len(wp.alternatives) == 1 and set(wp.alternatives[0]) == {
            "R",
            "t",
            "scale",
            "coeffs",
            "residual",
        }
        candidates = [wp.R] + [a["R"] for a in wp.alternatives]
        found += min(sk.rotation_error_deg(c, R) for c in candidates) < 0.5
        fp = sk.fit_full_perspective(uv, K, model)
        right += sk.rotation_error_deg(fp.R, R) < 0.5
    assert found >= 99 and right >= 95


def test_stop_reasons_and_iteration_caps(rng):
    X = rng.normal(size=(10, 3))
    uv = project(X, random_rotation(rng), np.array([0.0, 0.0, 8.0]), K) + rng.normal(size=(10, 2))
    capped = sk.fit_full_perspective(uv, K, sk.ShapeModel(X), max_iter=1, tol=0.0)
    assert capped.status == "max_iterations" and not capped.converged and capped.iterations <= 1
    fine = sk.fit_full_perspective(uv, K, sk.ShapeModel(X))
    assert fine.status == "converged" and fine.converged and "status=converged" in repr(fine)
    batch = sk.fit_full_perspective_batch(np.stack([uv, uv]), K, sk.ShapeModel(X))
    assert list(batch.status) == ["converged", "converged"] and batch.inliers.shape == (2, 10)


def test_coeff_std_is_the_prior_unit(rng):
    mean = rng.normal(size=(10, 3))
    basis = rng.normal(size=(2, 10, 3))
    c = np.array([0.8, -0.5])
    R = random_rotation(rng)
    uv = project_weak(mean + np.tensordot(c, basis, 1), R, 80.0, np.array([300.0, 200.0]))
    uv = uv + rng.normal(scale=2.0, size=uv.shape)
    a = 5.0
    plain = sk.fit_weak_perspective(uv, sk.ShapeModel(mean, basis), lam=4.0, robust=False)
    scaled = sk.ShapeModel(mean, basis * a, coeff_std=[1 / a, 1 / a])
    assert np.allclose(scaled.coeff_std, [0.2, 0.2])
    fit = sk.fit_weak_perspective(uv, scaled, lam=4.0, robust=False)
    assert sk.rotation_error_deg(fit.R, plain.R) < 1e-4
    assert np.allclose(fit.coeffs * a, plain.coeffs, atol=1e-5)
    for bad in ([1.0], [1.0, 0.0], [1.0, np.nan]):
        with pytest.raises(sk.SemkpError, match="coeff_std"):
            sk.ShapeModel(mean, basis, coeff_std=bad)


def test_estimated_prior_tracks_the_noise(rng):
    mean = rng.normal(size=(12, 3))
    basis = 0.2 * rng.normal(size=(2, 12, 3))
    model = sk.ShapeModel(mean, basis)
    for sigma in (1.0, 4.0):
        lams = []
        for _ in range(40):
            uv = project_weak(mean, random_rotation(rng), 100.0, np.array([320.0, 240.0]))
            lams.append(sk.fit_weak_perspective(uv + rng.normal(scale=sigma, size=uv.shape), model).lam)
        # λ = σ̂², the noise variance per keypoint of weight 1 (within sampling error).
        assert 0.5 * sigma**2 < np.median(lams) < 2.0 * sigma**2, (sigma, np.median(lams))


def test_bad_robust_options_are_typed_errors(rng):
    X = rng.normal(size=(6, 3))
    uv = project_weak(X, random_rotation(rng), 50.0, np.zeros(2))
    m = sk.ShapeModel(X)
    for kwargs in ({"robust_scale": 0.0}, {"robust_scale": -2.0}, {"robust": False, "robust_scale": 3.0}):
        with pytest.raises(sk.InvalidParameterError, match="robust_scale"):
            sk.fit_weak_perspective(uv, m, **kwargs)
    with pytest.raises(sk.InvalidParameterError, match="lam"):
        sk.fit_weak_perspective(uv, m, lam=-1.0)


def test_pascal3d_loader_reads_names_and_rejects_malformed_files(tmp_path):
    good = {
        "chair": {
            "02": {"a": [0, 0, 1], "b": [1, 0, 0], "c": [0, 1, 0]},
            "01": {"a": [1, 2, 3], "b": [4, 5, 6]},
        }
    }
    (tmp_path / "pascal3d_cad_keypoints.json").write_text(json.dumps(good))
    data = load_cad_keypoints(tmp_path)
    assert list(data["chair"]) == ["01", "02"]  # sorted models
    assert common_keypoints(data["chair"]) == ["a", "b"]
    arr = instance_array(data["chair"], ["a", "c"])
    assert (
        np.allclose(arr[0, 0], [1, 2, 3]) and np.isnan(arr[0, 1]).all() and np.allclose(arr[1, 1], [0, 1, 0])
    )
    with pytest.raises(sk.DatasetError, match="share no keypoint"):
        common_keypoints({"x": {"a": np.zeros(3)}, "y": {"b": np.zeros(3)}})
    for bad in (
        "not json",
        "[]",
        '{"c": {"m": {"k": [1, 2]}}}',
        '{"c": {"m": {"k": [1, 2, NaN]}}}',
        '{"c": 3}',
    ):
        (tmp_path / "pascal3d_cad_keypoints.json").write_text(bad)
        with pytest.raises(sk.DatasetError):
            load_cad_keypoints(tmp_path)
    with pytest.raises(sk.DatasetError, match="no such"):
        load_cad_keypoints(tmp_path / "missing.json")


@pytest.mark.skipif(not SHARED_CAD.exists(), reason="needs ../shared/data/pascal3d_cad")
def test_pascal3d_loader_on_the_real_file():
    data = load_cad_keypoints(SHARED_CAD)
    assert len(data) == 12 and len(data["car"]) == 5
    # Hand-checked against the file: car 01's left rear trunk corner and the monitor's corners.
    assert np.allclose(data["car"]["01"]["left_back_trunk"], [0.127, 0.404, 0.037], atol=1e-3)
    assert common_keypoints(data["tvmonitor"]) == [
        "front_bottom_left", "front_bottom_right", "front_top_left", "front_top_right",
    ]  # fmt: skip
    with pytest.raises(sk.DatasetError):
        common_keypoints(data["diningtable"])
