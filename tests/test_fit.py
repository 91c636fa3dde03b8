"""Recovery of known poses: noiseless exactness, noise, outliers, and OpenCV's PnP as a peer."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import semkp_rs as sk
from conftest import K, project, project_weak, random_rotation


def deformable(rng, p, k, size=50.0):
    mean = rng.normal(scale=size, size=(p, 3))
    basis = rng.normal(scale=0.2 * size, size=(k, p, 3))
    return sk.ShapeModel(mean, basis if k else None)


def rigid_object(rng, p=10):
    return sk.ShapeModel(rng.normal(scale=50.0, size=(p, 3)))


def random_pose(rng, size=50.0):
    t = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(8, 14)]) * size
    return random_rotation(rng), t


@pytest.mark.parametrize("p,k", [(6, 0), (10, 0), (10, 2), (12, 3), (15, 2)])
def test_weak_perspective_is_exact_on_noiseless_scaled_orthographic_data(rng, p, k):
    errors = []
    for _ in range(40):
        m = deformable(rng, p, k)
        c = rng.normal(size=k)
        R = random_rotation(rng)
        s, t = rng.uniform(0.5, 3.0), rng.uniform(100, 500, size=2)
        r = sk.fit_weak_perspective(project_weak(m.shape(c), R, s, t), m, lam=0.0)
        errors.append(sk.rotation_error_deg(r.R, R))
        if errors[-1] < 0.01:
            assert r.converged
            np.testing.assert_allclose(r.scale, s, rtol=1e-7)
            np.testing.assert_allclose(r.t, t, atol=1e-6)
            np.testing.assert_allclose(r.coeffs, c, atol=1e-6)
            assert r.residual < 1e-9
    errors = np.array(errors)
    # Rigid fits are exact every time; deformable ones may (rarely) land in a local minimum.
    assert np.mean(errors < 0.01) >= (1.0 if k == 0 else 0.95), errors


@pytest.mark.parametrize("p,k", [(6, 0), (10, 0), (10, 2), (12, 3)])
def test_full_perspective_is_exact_on_noiseless_perspective_data(rng, p, k):
    for _ in range(40):
        m = deformable(rng, p, k)
        c = rng.normal(size=k)
        R, t = random_pose(rng)
        r = sk.fit_full_perspective(project(m.shape(c), R, t), K, m, lam=0.0)
        assert r.converged and r.points_behind_camera == 0
        assert sk.rotation_error_deg(r.R, R) < 0.01
        np.testing.assert_allclose(r.t, t, atol=1e-7 * np.linalg.norm(t))
        np.testing.assert_allclose(r.coeffs, c, atol=1e-6)
        X = m.shape(c) @ R.T + t
        np.testing.assert_allclose(r.depths, X[:, 2], rtol=1e-7)


def test_full_perspective_from_caller_rotation(rng):
    m = deformable(rng, 10, 2)
    c = rng.normal(size=2)
    R, t = random_pose(rng)
    R0 = sk.project_to_so3(R + rng.normal(scale=0.1, size=(3, 3)))
    r = sk.fit_full_perspective(project(m.shape(c), R, t), K, m, lam=0.0, R0=R0)
    assert r.converged and sk.rotation_error_deg(r.R, R) < 0.01


def _noisy_scene(rng, m, c, sigma, outliers):
    R, t = random_pose(rng)
    uv = project(m.shape(c), R, t)
    uv = uv + rng.normal(scale=sigma, size=uv.shape)
    w = np.ones(len(uv))
    bad = rng.choice(len(uv), size=outliers, replace=False)
    uv[bad] += rng.normal(scale=60.0, size=(outliers, 2))
    w[bad] = 0.05
    return R, t, uv, w


def test_weights_beat_uniform_weights_with_outliers(rng):
    # Plain least squares: the confidence weights alone must tame low-confidence outliers.
    weighted, uniform = [], []
    for i in range(100):
        m = deformable(rng, 10, 2)
        c = rng.normal(size=2)
        R, _, uv, w = _noisy_scene(rng, m, c, sigma=2.0, outliers=1 + i % 2)
        for out, weights in ((weighted, w), (uniform, None)):
            fit = sk.fit_full_perspective(uv, K, m, weights=weights, lam=4.0, robust=False)
            out.append(sk.rotation_error_deg(fit.R, R))
    assert np.median(weighted) < 0.5 * np.median(uniform)


def test_robust_default_needs_no_weights_against_outliers(rng):
    # The same scenes at uniform weight: the robust loss finds the outliers the weights marked.
    robust, plain, found = [], [], 0
    for i in range(100):
        m = deformable(rng, 10, 2)
        c = rng.normal(size=2)
        R, _, uv, w = _noisy_scene(rng, m, c, sigma=2.0, outliers=1 + i % 2)
        r = sk.fit_full_perspective(uv, K, m)
        robust.append(sk.rotation_error_deg(r.R, R))
        plain.append(sk.rotation_error_deg(sk.fit_full_perspective(uv, K, m, robust=False).R, R))
        assert r.inliers.dtype == bool and r.inliers.shape == (10,)
        found += int(np.all(r.inliers == (w == 1.0)))
        assert r.robust_scale > 0 and r.status in ("converged", "stalled", "max_iterations", "no_descent")
    assert np.median(robust) < 0.5 * np.median(plain)
    assert found >= 60, found


def test_full_perspective_beats_weak_perspective_on_perspective_data(rng):
    fp, wp = [], []
    for _ in range(100):
        m = deformable(rng, 10, 2)
        c = rng.normal(size=2)
        R, _, uv, w = _noisy_scene(rng, m, c, sigma=1.0, outliers=0)
        fp.append(sk.rotation_error_deg(sk.fit_full_perspective(uv, K, m, lam=1.0).R, R))
        wp.append(sk.rotation_error_deg(sk.fit_weak_perspective(uv, m, lam=1.0).R, R))
    assert np.median(fp) < np.median(wp)


@pytest.mark.parametrize("sigma", [1.0, 3.0])
def test_full_perspective_with_exact_rigid_shape_matches_or_beats_opencv(rng, sigma):
    ours, robust, epnp, sqpnp = [], [], [], []
    for _ in range(300):
        m = rigid_object(rng)
        R, t = random_pose(rng)
        X = m.mean
        uv = project(X, R, t) + rng.normal(scale=sigma, size=(10, 2))
        # Least squares is the maximum-likelihood fit under Gaussian noise; the robust default
        # must not cost accuracy on such data either.
        fit = sk.fit_full_perspective(uv, K, m, robust=False)
        ours.append(sk.rotation_error_deg(fit.R, R))
        robust.append(sk.rotation_error_deg(sk.fit_full_perspective(uv, K, m).R, R))
        reprojection = np.linalg.norm(project(X, fit.R, fit.t) - uv)
        for flag, out in [(cv2.SOLVEPNP_EPNP, epnp), (cv2.SOLVEPNP_SQPNP, sqpnp)]:
            ok, rvec, tvec = cv2.solvePnP(X, uv, K, None, flags=flag)
            assert ok
            Rc = cv2.Rodrigues(rvec)[0]
            out.append(sk.rotation_error_deg(Rc, R))
            # Ours is the maximum-likelihood fit: never a worse reprojection error than either.
            assert reprojection <= np.linalg.norm(project(X, Rc, tvec.ravel()) - uv) + 1e-9
    assert np.median(ours) < np.median(epnp)
    assert np.median(ours) <= 1.05 * np.median(sqpnp)
    assert np.median(robust) <= 1.05 * np.median(sqpnp)


def test_batches_match_single_fits(rng):
    m = deformable(rng, 10, 2)
    scenes = [_noisy_scene(rng, m, rng.normal(size=2), 1.0, 1) for _ in range(50)]
    uv = np.stack([s[2] for s in scenes])
    w = np.stack([s[3] for s in scenes])
    fb = sk.fit_full_perspective_batch(uv, K, m, weights=w)
    wb = sk.fit_weak_perspective_batch(uv, m, weights=w)
    assert len(fb) == 50 and fb.R.shape == (50, 3, 3) and fb.t.shape == (50, 3) and wb.t.shape == (50, 2)
    assert fb.coeffs.shape == (50, 2) and wb.scale.shape == (50,) and fb.converged.dtype == bool
    for i in (0, 17, 49):
        single = sk.fit_full_perspective(uv[i], K, m, weights=w[i])
        np.testing.assert_allclose(fb.R[i], single.R, atol=1e-12)
        np.testing.assert_allclose(fb[i].t, single.t, rtol=1e-12)
        ws = sk.fit_weak_perspective(uv[i], m, weights=w[i])
        np.testing.assert_allclose(wb.scale[i], ws.scale, rtol=1e-12)


def test_one_result_class_over_both_projections(rng):
    """Both fits return a FitResult; ``projection`` says which, and the other projection's own
    attributes raise AttributeError (so ``getattr(r, "scale", None)`` works on either)."""
    m = deformable(rng, 10, 2)
    _, _, uv, w = _noisy_scene(rng, m, rng.normal(size=2), 1.0, 0)
    wp, fp = sk.fit_weak_perspective(uv, m, weights=w), sk.fit_full_perspective(uv, K, m, weights=w)
    batch = sk.fit_weak_perspective_batch(np.stack([uv, uv]), m)
    assert type(wp) is type(fp) is type(batch[1]) is sk.FitResult
    assert (wp.projection, fp.projection) == ("weak", "full")
    assert batch.projection == batch[-1].projection == "weak"
    assert wp.t.shape == (2,) and fp.t.shape == (3,) and fp.depths.shape == (10,) and wp.scale > 0
    assert repr(wp).startswith("FitResult(weak perspective, scale=") and "full perspective, t=[" in repr(fp)
    for result, name in [(fp, "scale"), (wp, "depths"), (wp, "points_behind_camera")]:
        other = "full" if result is fp else "weak"
        with pytest.raises(AttributeError, match=f"a {other}-perspective result has no {name}"):
            getattr(result, name)
        assert getattr(result, name, None) is None
    assert all("scale" in a for a in wp.alternatives) and not any("scale" in a for a in fp.alternatives)


def test_rotation_error_definition():
    def rot_z(a):
        return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])

    for deg in [0.0, 1e-6, 0.5, 30.0, 90.0, 179.9, 180.0]:
        assert sk.rotation_error_deg(np.eye(3), rot_z(np.radians(deg))) == pytest.approx(deg, abs=1e-9)
