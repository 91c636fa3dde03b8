"""Every class of bad input raises its typed exception, naming the problem; fuzzing finds no crash."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import semkp_rs as sk
from conftest import K, project, random_rotation


@pytest.fixture
def scene(rng):
    m = sk.ShapeModel(rng.normal(scale=50.0, size=(8, 3)), rng.normal(scale=5.0, size=(2, 8, 3)))
    uv = project(m.mean, random_rotation(rng), np.array([0.0, 0.0, 600.0]))
    return m, uv


def test_hierarchy():
    """Argument errors (the caller's) apart from fit failures (the data's)."""
    for exc in (sk.FitError, sk.ArgumentError, sk.ShapeModelError):
        assert issubclass(exc, sk.SemkpError) and issubclass(exc, ValueError)
    arguments = (sk.InvalidInputError, sk.InvalidIntrinsicsError, sk.InvalidParameterError,
                 sk.InvalidImageError, sk.InvalidBoxError, sk.UnknownObjectError)  # fmt: skip
    for exc in arguments:
        assert issubclass(exc, sk.ArgumentError) and not issubclass(exc, sk.FitError)
    for exc in (sk.InvalidWeightsError, sk.DegenerateInputError):
        assert issubclass(exc, sk.FitError) and not issubclass(exc, sk.ArgumentError)
    assert sk.FitError.__module__ == "semkp_rs" and sk.ArgumentError.__module__ == "semkp_rs"


@pytest.mark.parametrize(
    "mutate,exc,match",
    [
        (lambda uv, w: (uv[:5], w), sk.InvalidInputError, r"keypoints must have shape \(8, 2\)"),
        (lambda uv, w: (uv.T, w), sk.InvalidInputError, "keypoints must have shape"),
        (lambda uv, w: (uv.astype(complex), w), sk.InvalidInputError, "real numeric"),
        (lambda uv, w: (np.array([["a", "b"]] * 8), w), sk.InvalidInputError, "real numeric"),
        (
            lambda uv, w: (np.where(np.arange(16).reshape(8, 2) == 3, np.nan, uv), w),
            sk.InvalidInputError,
            "non-finite",
        ),
        (
            lambda uv, w: (np.where(np.arange(16).reshape(8, 2) == 0, np.inf, uv), w),
            sk.InvalidInputError,
            "non-finite",
        ),
        (lambda uv, w: (uv, w[:3]), sk.InvalidInputError, "weights must have shape"),
        (
            lambda uv, w: (uv, np.where(np.arange(8) == 2, np.nan, w)),
            sk.InvalidInputError,
            "weights contains a non-finite",
        ),
        (
            lambda uv, w: (uv, np.where(np.arange(8) == 2, -0.5, w)),
            sk.InvalidWeightsError,
            r"weights\[2\] = -0.5",
        ),
        (lambda uv, w: (uv, np.zeros(8)), sk.InvalidWeightsError, "all weights are zero"),
        (
            lambda uv, w: (uv, np.array([1, 1, 1, 0, 0, 0, 0, 0.0])),
            sk.InvalidWeightsError,
            "at least 4 .* got 3",
        ),
        (
            lambda uv, w: (np.stack([np.arange(8.0), 2 * np.arange(8.0) + 1], axis=1), w),
            sk.DegenerateInputError,
            "collinear",
        ),
        (lambda uv, w: (np.ones((8, 2)), w), sk.DegenerateInputError, "collinear or coincide"),
    ],
)
def test_bad_keypoints_and_weights(scene, mutate, exc, match):
    m, uv = scene
    kp, w = mutate(uv, np.ones(8))
    with pytest.raises(exc, match=match):
        sk.fit_weak_perspective(kp, m, weights=w)
    with pytest.raises(exc, match=match):
        sk.fit_full_perspective(kp, K, m, weights=w)


@pytest.mark.parametrize(
    "bad_k,match",
    [
        (np.diag([0.0, 0.0, 1.0]), "focal lengths must be positive"),
        (np.diag([500.0, -500.0, 1.0]), "focal lengths must be positive"),
        (np.array([[500.0, 0, 320], [0, 500, 240], [0.1, 0, 1]]), "upper-triangular"),
        (np.diag([500.0, 500.0, 0.0]), r"K\[2,2\] must be positive"),
        (np.full((3, 3), np.nan), "non-finite"),
        (np.eye(2), r"K must have shape \(3, 3\)"),
    ],
)
def test_bad_intrinsics(scene, bad_k, match):
    """Every malformed K, its shape and NaN included, is the one InvalidIntrinsicsError."""
    m, uv = scene
    with pytest.raises(sk.InvalidIntrinsicsError, match=match):
        sk.fit_full_perspective(uv, bad_k, m)


def test_bad_parameters(scene):
    m, uv = scene
    for kwargs, match in [
        ({"lam": -1.0}, "lam"),
        ({"lam": np.nan}, "lam"),
        ({"max_iter": 0}, "max_iter"),
        ({"max_iter": -5}, "max_iter"),
        ({"tol": -1e-3}, "tol"),
    ]:
        with pytest.raises(sk.InvalidParameterError, match=match):
            sk.fit_weak_perspective(uv, m, **kwargs)
    with pytest.raises(sk.InvalidParameterError, match="R0.*rotation"):
        sk.fit_full_perspective(uv, K, m, R0=np.diag([1.0, 1.0, -1.0]))


def test_bad_shape_models(rng):
    with pytest.raises(sk.ShapeModelError, match=r"basis must have shape \(k, 6, 3\)"):
        sk.ShapeModel(rng.normal(size=(6, 3)), rng.normal(size=(2, 5, 3)))
    with pytest.raises(sk.ShapeModelError, match="at least 4 keypoints"):
        sk.ShapeModel(rng.normal(size=(3, 3)))
    with pytest.raises(sk.ShapeModelError, match="collinear"):
        sk.ShapeModel(np.outer(np.arange(6.0), [1.0, 2.0, 3.0]))
    with pytest.raises(sk.ShapeModelError, match="non-finite"):
        sk.ShapeModel(np.full((6, 3), np.inf))
    with pytest.raises(sk.ShapeModelError, match="keypoint names"):
        sk.ShapeModel(rng.normal(size=(6, 3)), keypoint_names=["a"])
    with pytest.raises(sk.ShapeModelError, match="present in every instance"):
        inst = rng.normal(size=(5, 6, 3))
        inst[0, :3] = np.nan
        sk.ShapeModel.from_instances(inst)
    with pytest.raises(sk.ShapeModelError, match=r"\(n, p, 3\)"):
        sk.ShapeModel.from_instances(rng.normal(size=(5, 6, 2)))


def test_degenerate_model_points_under_the_weights(rng):
    mean = rng.normal(size=(8, 3))
    mean[:5] = np.outer(np.arange(5.0), [1.0, 0.5, 0.2])
    m = sk.ShapeModel(mean)
    uv = rng.normal(scale=50, size=(8, 2)) + 300
    with pytest.raises(sk.DegenerateInputError, match="shape model"):
        sk.fit_weak_perspective(uv, m, weights=np.array([1, 1, 1, 1, 1, 0, 0, 0.0]))


def test_batch_errors_name_the_instance(scene):
    m, uv = scene
    kps = np.stack([uv, uv, uv])
    w = np.ones((3, 8))
    w[1] = 0
    with pytest.raises(sk.InvalidWeightsError, match="instance 1: all weights are zero"):
        sk.fit_full_perspective_batch(kps, K, m, weights=w)
    with pytest.raises(sk.InvalidInputError, match=r"weights must have shape \(3, 8\)"):
        sk.fit_weak_perspective_batch(kps, m, weights=np.ones((2, 8)))


def test_rotation_error_rejects_non_rotations():
    with pytest.raises(sk.InvalidInputError, match="R2 is not a rotation"):
        sk.rotation_error_deg(np.eye(3), 2 * np.eye(3))


finite = st.floats(-1e6, 1e6, allow_nan=False)
anything = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    kp=hnp.arrays(np.float64, (6, 2), elements=st.one_of(finite, anything)),
    w=st.one_of(st.none(), hnp.arrays(np.float64, (6,), elements=st.one_of(st.floats(0, 10), anything))),
    mean=hnp.arrays(np.float64, (6, 3), elements=st.floats(-1e3, 1e3)),
    kdiag=st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4)),
    lam=st.floats(0, 1e3),
)
def test_fuzz_fits_raise_typed_errors_or_return_finite_results(kp, w, mean, kdiag, lam):
    try:
        m = sk.ShapeModel(mean)
    except sk.ShapeModelError:
        return
    cam = np.array([[kdiag[0], 0, 320.0], [0, kdiag[1], 240.0], [0, 0, 1.0]])
    for fit in (
        lambda: sk.fit_weak_perspective(kp, m, weights=w, lam=lam),
        lambda: sk.fit_full_perspective(kp, cam, m, weights=w, lam=lam, max_iter=50),
    ):
        try:
            r = fit()
        except sk.SemkpError:
            continue
        assert np.isfinite(r.R).all() and np.isfinite(r.t).all() and np.isfinite(r.residual)
        assert abs(np.linalg.det(r.R) - 1) < 1e-9
