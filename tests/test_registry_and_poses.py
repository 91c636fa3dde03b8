"""The keypoint contract by name (semkp_rs.registry) and the pose types (semkp_rs.poses)."""

import numpy as np
import pytest

import semkp_rs as sk
from conftest import K, project, random_rotation
from semkp_rs.errors import ModelFileError
from semkp_rs.poses import Method, MetricPose, ObjectPose, WeakPerspectivePose, Weighting, parse_method
from semkp_rs.registry import align_shape_model, build_registry


@pytest.fixture(scope="module")
def estimator():
    return sk.PoseEstimator.from_files(threads=1)


def test_a_permuted_model_is_reordered_to_the_network_by_name(estimator, rng):
    entry = estimator.objects[8]
    names = list(entry.keypoint_names)
    X = entry.keypoints_3d
    perm = rng.permutation(len(names))
    shuffled = sk.ShapeModel(X[perm], keypoint_names=[names[i] for i in perm])
    est = sk.PoseEstimator(estimator.detector, {8: shuffled})
    np.testing.assert_array_equal(est.objects[8].keypoints_3d, X)
    # Same keypoints in, same pose out as the model in channel order.
    R, t = random_rotation(rng), np.array([30.0, -20.0, 800.0])
    uv = project(X, R, t)
    a = est.fit(8, uv, np.ones(len(X)), K=K)
    b = estimator.fit(8, uv, np.ones(len(X)), K=K)
    np.testing.assert_allclose(a.R, b.R, atol=1e-9)
    np.testing.assert_allclose(a.t, b.t, atol=1e-6)


def test_a_deformable_model_is_reordered_with_its_basis(rng):
    X = rng.normal(size=(6, 3))
    basis = rng.normal(size=(2, 6, 3))
    names = list("abcdef")
    model = sk.ShapeModel(X, basis, keypoint_names=names, coeff_std=[1.0, 0.5])
    order = ("c", "a", "b", "f", "e", "d")
    aligned = align_shape_model(model, order, "test")
    idx = [names.index(n) for n in order]
    np.testing.assert_array_equal(aligned.mean, X[idx])
    np.testing.assert_array_equal(aligned.basis, basis[:, idx])
    np.testing.assert_array_equal(aligned.coeff_std, [1.0, 0.5])
    np.testing.assert_allclose(aligned.shape([0.3, -1]), model.shape([0.3, -1])[idx])
    pca = sk.ShapeModel.from_instances(
        X + rng.normal(size=(9, 6, 3)) * 0.1, n_components=2, keypoint_names=names
    )
    moved = align_shape_model(pca, order, "pca")  # keeps what a PCA model knows of itself
    assert moved.scale == pca.scale and np.array_equal(moved.explained_variance, pca.explained_variance)
    assert moved.kept_keypoints == idx


def test_keypoint_names_that_differ_are_an_error_naming_them(estimator):
    entry = estimator.objects[8]
    names = list(entry.keypoint_names)
    renamed = sk.ShapeModel(entry.keypoints_3d, keypoint_names=["tip", *names[1:]])
    with pytest.raises(ModelFileError, match=r"driller.*'kp0'.*'tip'"):
        build_registry(estimator.detector.info, {8: renamed})
    with pytest.raises(ModelFileError, match="keypoints, the network"):
        build_registry(estimator.detector.info, {8: sk.ShapeModel(entry.keypoints_3d[:5])})
    with pytest.raises(ModelFileError, match="does not know"):
        build_registry(estimator.detector.info, {3: sk.ShapeModel(entry.keypoints_3d)})
    # Without names, channel order is taken as it is.
    plain = build_registry(estimator.detector.info, {8: sk.ShapeModel(entry.keypoints_3d)})
    assert plain[8].keypoint_names == tuple(names) and plain[8].name == "driller"


def test_weak_perspective_to_camera_places_a_distant_object(rng):
    """Far away, perspective is nearly weak: the camera pose from a WP fit is close to the truth."""
    X = rng.uniform(-20, 20, size=(10, 3))
    R = random_rotation(rng)
    t = np.array([150.0, -90.0, 8000.0])
    r = sk.fit_weak_perspective(project(X, R, t), sk.ShapeModel(X))
    cam = WeakPerspectivePose(r.R, r.scale, r.t).to_camera(K)
    assert np.linalg.norm(cam.t - t) / np.linalg.norm(t) < 0.01
    assert sk.rotation_error_deg(cam.R, R) < 0.5
    np.testing.assert_allclose(project(X, cam.R, cam.t), project(X, R, t), atol=0.2)


def test_object_pose_reads_its_pose_by_kind():
    R, t = np.eye(3), np.array([1.0, 2.0, 500.0])
    common = dict(
        obj_id=1, keypoints=np.zeros((4, 2)), confidences=np.ones(4), weights=np.ones(4), residual=0.0
    )
    metric = ObjectPose(method=Method.FP, pose=MetricPose(R, t), **common)
    assert metric.t is t and metric.scale is None and metric.camera_pose() is metric.pose and metric.converged
    weak = ObjectPose(method=Method.WP, pose=WeakPerspectivePose(R, 2.0, np.array([325.3, 242.0])), **common)
    assert weak.t is None and weak.scale == 2.0 and weak.R is R  # no K: the fit's own rotation
    with pytest.raises(sk.InvalidIntrinsicsError):
        weak.camera_pose()
    on_axis = weak.camera_pose(K)
    np.testing.assert_allclose(on_axis.t, [0.0, 0.0, 0.5 * (K[0, 0] + K[1, 1]) / 2.0], atol=1e-9)
    failed = ObjectPose(method=Method.FP, pose=None, status="failed", failure="x", **common)
    assert failed.R is None and failed.camera_pose() is None and not failed.converged


def test_methods_and_weightings_are_enums_that_accept_strings(estimator):
    assert (
        Method.FP == "fp"
        and parse_method("epnp") is Method.EPNP
        and Weighting("uniform") is Weighting.UNIFORM
    )
    with pytest.raises(sk.InvalidParameterError, match="method must be one of"):
        parse_method("pnp")
    X = estimator.objects[8].keypoints_3d
    uv = project(X, np.eye(3), np.array([0.0, 0.0, 700.0]))
    pose = estimator.fit(8, uv, np.ones(len(X)), K=K, method="fp", weighting="uniform")
    assert pose.method is Method.FP and isinstance(pose.pose, MetricPose)


def test_every_stop_reason_of_the_rust_fits_has_its_status():
    from semkp_rs import _core
    from semkp_rs.poses import Status

    stops = ["converged", "max_iterations", "stalled", "no_descent", "points_behind_camera"]
    assert _core.FIT_STATUSES == stops
    for name in _core.FIT_STATUSES:
        assert Status(name).value == name  # ValueError names a stop reason Status lacks
