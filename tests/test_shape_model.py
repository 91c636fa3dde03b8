"""PCA shape models: planted bases, missing keypoints, explained variance."""

from __future__ import annotations

import numpy as np
import pytest

import semkp_rs as sk


def _normalised(inst):
    c = inst - inst.mean(axis=0)
    return c / c.std(axis=0).mean(), c.std(axis=0).mean()


def test_pca_recovers_a_planted_basis(rng):
    p, k, n = 12, 2, 400
    base = rng.normal(scale=40.0, size=(p, 3))
    modes = rng.normal(size=(k, p, 3)) * np.array([8.0, 3.0])[:, None, None]
    coeffs = rng.normal(size=(n, k))
    instances = base + np.einsum("nk,kpd->npd", coeffs, modes)
    m = sk.ShapeModel.from_instances(instances, n_components=3)
    # Per-instance scale normalisation bends the planted modes slightly, so a third mode appears:
    # the planted two are spanned by the learned three, and those explain nearly everything.
    assert m.explained_variance.sum() > 0.999
    planted = np.stack([_normalised(base + modes[i])[0] - _normalised(base)[0] for i in range(k)])
    learned = m.basis.reshape(3, -1)
    flat = planted.reshape(k, -1)
    residual = flat - flat @ np.linalg.pinv(learned) @ learned
    assert np.linalg.norm(residual) < 0.02 * np.linalg.norm(flat)


def test_pca_matches_numpy_on_the_normalised_instances(rng):
    p, n = 10, 200
    instances = rng.normal(scale=40.0, size=(p, 3)) + rng.normal(scale=5.0, size=(n, p, 3))
    m = sk.ShapeModel.from_instances(instances, n_components=4)
    normed = np.stack([_normalised(x)[0] for x in instances]).reshape(n, -1)
    centred = normed - normed.mean(axis=0)
    np.testing.assert_allclose(m.mean.ravel(), normed.mean(axis=0), atol=1e-12)
    _, sv, vt = np.linalg.svd(centred, full_matrices=False)
    np.testing.assert_allclose(m.explained_variance, (sv**2 / (sv**2).sum())[:4], rtol=1e-9)
    learned = m.basis.reshape(4, -1)
    # Same subspace, and each mode is its principal direction scaled by its standard deviation.
    for i in range(4):
        np.testing.assert_allclose(abs(learned[i] @ vt[i]), sv[i] / np.sqrt(n - 1), rtol=1e-9)
    scores = centred @ np.linalg.pinv(learned)
    np.testing.assert_allclose(scores.std(axis=0, ddof=1), 1.0, rtol=1e-9)
    np.testing.assert_allclose(m.scale, np.mean([_normalised(x)[1] for x in instances]), rtol=1e-12)


def test_variance_threshold_and_explicit_count(rng):
    p, n = 10, 100
    base = rng.normal(scale=40.0, size=(p, 3))
    modes = rng.normal(size=(3, p, 3)) * np.array([10.0, 4.0, 0.5])[:, None, None]
    inst = base + np.einsum("nk,kpd->npd", rng.normal(size=(n, 3)), modes)
    m95 = sk.ShapeModel.from_instances(inst, variance=0.95)
    cum = np.cumsum(sk.ShapeModel.from_instances(inst, n_components=3).explained_variance)
    assert m95.num_components == int(np.searchsorted(cum, 0.95) + 1)
    assert sk.ShapeModel.from_instances(inst, n_components=0).num_components == 0
    # Out-of-range options are parameter errors, not model errors (one error bridge).
    with pytest.raises(sk.InvalidParameterError, match="variance"):
        sk.ShapeModel.from_instances(inst, variance=1.5)
    with pytest.raises(sk.InvalidParameterError, match="n_components"):
        sk.ShapeModel.from_instances(inst, n_components=100)


def test_missing_keypoints_are_dropped_and_reported(rng):
    p, n = 8, 30
    inst = rng.normal(scale=30.0, size=(n, p, 3))
    inst[3, 2, :] = np.nan
    inst[7, 5, 1] = np.nan
    names = [f"kp{i}" for i in range(p)]
    m = sk.ShapeModel.from_instances(inst, n_components=2, keypoint_names=names)
    assert m.kept_keypoints == [0, 1, 3, 4, 6, 7]
    assert m.keypoint_names == ["kp0", "kp1", "kp3", "kp4", "kp6", "kp7"]
    assert m.mean.shape == (6, 3) and m.basis.shape == (2, 6, 3)


def test_single_instance_is_a_rigid_model_in_normalised_units(rng):
    inst = rng.normal(scale=30.0, size=(1, 9, 3))
    m = sk.ShapeModel.from_instances(inst, n_components=0)  # asked for: the default says so instead
    assert m.num_components == 0
    normed, scale = _normalised(inst[0])
    np.testing.assert_allclose(m.mean, normed, atol=1e-12)
    assert m.scale == pytest.approx(scale)


def test_direct_model_keeps_units_and_names(rng):
    mean = rng.normal(size=(5, 3))
    basis = rng.normal(size=(2, 5, 3))
    m = sk.ShapeModel(mean, basis, keypoint_names=list("abcde"))
    np.testing.assert_array_equal(m.mean, mean)
    np.testing.assert_array_equal(m.basis, basis)
    assert m.scale == 1.0 and m.keypoint_names == list("abcde") and len(m.explained_variance) == 0
    np.testing.assert_allclose(m.shape(np.array([1.0, -2.0])), mean + basis[0] - 2 * basis[1])


def test_instances_that_do_not_vary_say_so_instead_of_giving_a_noise_mode(rng):
    X = rng.normal(size=(6, 3))
    for instances in (np.stack([X] * 5), np.stack([X, 2 * X + 1]), X[None]):
        with pytest.raises(sk.ShapeModelError, match="n_components=0"):
            sk.ShapeModel.from_instances(instances)
        assert sk.ShapeModel.from_instances(instances, n_components=0).num_components == 0
