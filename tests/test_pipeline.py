"""PoseEstimator's fits on exact keypoints with known pose, distortion, and bad input."""

import cv2
import numpy as np
import pytest

import semkp_rs as sk
from semkp_rs.camera import project
from semkp_rs.pipeline import PoseEstimator, ray_rotation
from semkp_rs.synthetic import random_rotation

K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def estimator():
    return PoseEstimator.from_files(threads=1)


def _scene(estimator, rng, obj_id=8):
    X = estimator.shape_models[obj_id].mean
    R = random_rotation(rng)
    t = np.array([rng.uniform(-150, 150), rng.uniform(-100, 100), rng.uniform(700, 1100)])
    return X, R, t, project(X, R, t, K)


def test_shipped_estimator_has_every_lmo_object(estimator):
    assert sorted(estimator.shape_models) == [1, 5, 6, 8, 9, 10, 11, 12]
    assert all(
        m.num_keypoints == estimator.detector.objects[o].num_keypoints
        for o, m in estimator.shape_models.items()
    )


def test_fits_recover_the_pose_from_exact_keypoints(estimator, rng):
    for _ in range(10):
        X, R, t, uv = _scene(estimator, rng)
        conf = rng.uniform(0.2, 1.0, len(uv))
        fp = estimator.fit(8, uv, conf, K=K, method="fp")
        assert fp.converged and sk.rotation_error_deg(fp.R, R) < 1e-3 and np.linalg.norm(fp.t - t) < 1e-2
        ep = estimator.fit(8, uv, conf, K=K, method="epnp")
        assert sk.rotation_error_deg(ep.R, R) < 0.1
        # Weak perspective, turned along the viewing ray: a few degrees of perspective error remain.
        wp = estimator.fit(8, uv, conf, K=K, method="wp")
        assert wp.t is None and wp.scale > 0 and sk.rotation_error_deg(wp.R, R) < 8.0


def test_ray_rotation_maps_the_optical_axis_to_the_ray():
    Rr = ray_rotation(600.0, 100.0, K)
    ray = np.linalg.solve(K, [600.0, 100.0, 1.0])
    assert np.allclose(Rr @ [0, 0, 1], ray / np.linalg.norm(ray))
    assert np.allclose(ray_rotation(K[0, 2], K[1, 2], K), np.eye(3))


def test_distorted_keypoints_are_undistorted_before_the_fit(estimator, rng):
    X, R, t, _ = _scene(estimator, rng)
    dist = np.array([-0.25, 0.08, 0.001, -0.002, 0.0])
    rvec = cv2.Rodrigues(R)[0]
    # OpenCV projects in pixel-centre coordinates; K here is in the [i, i+1) convention: shift by ½.
    K_cv = K.copy()
    K_cv[:2, 2] -= 0.5
    uv = cv2.projectPoints(X, rvec, t, K_cv, dist)[0].reshape(-1, 2) + 0.5
    naive = estimator.fit(8, uv, np.ones(len(uv)), K=K, method="fp")
    fixed = estimator.fit(8, uv, np.ones(len(uv)), K=K, dist=dist, method="fp")
    assert np.linalg.norm(fixed.t - t) < 0.5 < np.linalg.norm(naive.t - t)


def test_estimate_reports_keypoints_timing_and_weights(estimator, rng):
    img = rng.integers(0, 255, size=(480, 640, 3), dtype=np.uint8)
    poses = estimator.estimate(img, [[200, 150, 120, 100], [400, 200, 60, 80]], [8, 1], color="rgb", K=K)
    assert [p.method for p in poses] == ["fp", "fp"] and [len(p.keypoints) for p in poses] == [11, 9]
    assert set(poses[0].timing_ms) == {"crop", "network", "decode", "fit", "total"}
    assert np.all(poses[0].weights > 0) and poses[0].weights.max() == pytest.approx(
        poses[0].confidences.max()
    )
    wp = estimator.estimate(img, [200, 150, 120, 100], 8, color="rgb")[0]
    assert wp.method == "wp" and wp.t is None
    uni = estimator.estimate(img, [200, 150, 120, 100], 8, color="rgb", K=K, weighting="uniform")[0]
    assert np.all(uni.weights == 1.0)
    # Each pose carries the network's crop of its box: the region its heatmaps and overlays cover.
    codec = estimator.detector.info.codec
    for pose, box in zip(poses, [[200, 150, 120, 100], [400, 200, 60, 80]]):
        assert np.array_equal(pose.box, box) and np.array_equal(pose.crop.matrix, codec.crop(box).matrix)
    assert estimator.fit(8, poses[0].keypoints, poses[0].confidences, K=K).crop is None


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        ({"method": "dlt"}, sk.InvalidParameterError, "method must be one of"),
        ({"method": "fp", "K": None}, sk.InvalidIntrinsicsError, "needs the intrinsics"),
        ({"K": np.eye(2)}, sk.InvalidIntrinsicsError, r"shape \(3, 3\)"),
        ({"K": -K}, sk.InvalidIntrinsicsError, "upper-triangular|focal lengths must be positive|K\\[2,2\\]"),
        # The core's rules, checked once for the call (before: a failure per object, exit 0).
        ({"K": [[500, 0, 320], [1, 500, 240], [0, 0, 1]]}, sk.InvalidIntrinsicsError, "upper-triangular"),
        ({"weighting": "softmax"}, sk.InvalidParameterError, "weighting"),
        ({"K": K, "dist": [0.1, 0.2]}, sk.InvalidIntrinsicsError, "distortion"),
        ({"dist": [0.1, 0.0, 0.0, 0.0]}, sk.InvalidIntrinsicsError, "need the intrinsics K"),
    ],
)
def test_bad_options(estimator, kwargs, error, message):
    img = np.zeros((100, 100, 3), np.uint8)
    with pytest.raises(error, match=message):
        estimator.estimate(img, [10, 10, 50, 50], 8, color="rgb", **kwargs)


def test_shape_models_must_match_the_network(estimator):
    with pytest.raises(sk.ModelFileError, match="keypoints"):
        PoseEstimator(estimator.detector, {8: sk.ShapeModel(np.random.default_rng(0).normal(size=(5, 3)))})
    with pytest.raises(sk.ModelFileError, match="does not know"):
        PoseEstimator(estimator.detector, {3: sk.ShapeModel(np.random.default_rng(0).normal(size=(5, 3)))})


def test_robust_pipeline_drops_a_wrong_keypoint_and_reports_it(estimator, rng):
    robust = PoseEstimator(estimator.detector, estimator.shape_models)
    plain = PoseEstimator(estimator.detector, estimator.shape_models, robust=False)
    errs_r, errs_p = [], []
    for _ in range(20):
        X, R, t, uv = _scene(estimator, rng)
        uv = uv + rng.normal(scale=1.0, size=uv.shape)
        uv[2] += [60.0, -45.0]  # a confident detection on the wrong part of the object
        conf = np.full(len(uv), 0.9)
        r = robust.fit(8, uv, conf, K=K, method="fp")
        p = plain.fit(8, uv, conf, K=K, method="fp")
        assert not r.inliers[2] and r.inliers.sum() == len(uv) - 1 and r.status in ("converged", "stalled")
        assert p.inliers.all()
        errs_r.append(sk.rotation_error_deg(r.R, R))
        errs_p.append(sk.rotation_error_deg(p.R, R))
    assert np.median(errs_r) < 0.3 * np.median(errs_p)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"lam": -1.0}, "lam"),
        ({"robust_scale": 0.0}, "robust_scale"),
        ({"robust": False, "robust_scale": 2.0}, "robust_scale"),
    ],
)
def test_bad_fit_options_fail_at_construction(estimator, kwargs, message):
    with pytest.raises(sk.InvalidParameterError, match=message):
        PoseEstimator(estimator.detector, estimator.shape_models, **kwargs)
