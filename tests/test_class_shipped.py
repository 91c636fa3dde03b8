"""The shipped class network and the bundled class models on renders of held-out CAD models
(``tests/data/pascal3d_renders``: 2 renders per class of the models the network never saw)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import semkp_rs as sk
from semkp_rs.evaluation import viewpoint_truth
from semkp_rs.render.class_renders import check_class_renders

DATA = Path(__file__).parent / "data" / "pascal3d_renders"


@pytest.fixture(scope="module")
def renders():
    raw = json.loads((DATA / "class_renders.json").read_text())
    return check_class_renders(raw, DATA, check_files=False)  # meshes are not shipped


@pytest.fixture(scope="module")
def estimator():
    return sk.ClassPoseEstimator(threads=1)


def test_fixture_is_self_consistent(renders):
    """Exact keypoints and the exact CAD keypoints give the rendered rotation back (K known)."""
    from semkp_rs.class_pose import fit_class

    for r in renders.renders:
        model = sk.ShapeModel(renders.keypoints_3d(r.cls, r.model))
        fit = fit_class(r.keypoints_2d, model, K=r.K)
        assert sk.rotation_error_deg(fit.R, r.R) < 1e-4


def test_every_class_has_a_network_range_and_a_model(estimator, renders):
    assert set(renders.classes) <= set(estimator.classes)
    for cls in renders.classes:
        obj_id, model = estimator.classes[cls]
        assert list(model.keypoint_names) == renders.keypoint_names(cls)
        assert estimator.detector.objects[obj_id].name == cls


def test_keypoints_and_viewpoints_on_held_out_renders(estimator, renders):
    """The shipped network's keypoints on models it never saw: 60 % of them within 0.1 of the
    box side when it shipped (its third run, against the labels the image shows; the second had
    54 %, the hourglass 43 %; a network or decoding that is off gets ~5 %). Its viewpoints are
    far from the paper's (docs/class-models.md): the fits get valid rotations, not good ones."""
    hits = []
    for r in renders.renders:
        image = renders.load_rgb(r)
        pose = estimator.estimate(image, r.box, r.cls)
        assert pose.method == "wp" and pose.keypoints.shape == r.keypoints_2d.shape
        np.testing.assert_allclose(pose.R @ pose.R.T, np.eye(3), atol=1e-9)
        truth = viewpoint_truth(r.R, r.t, r.K, renders.keypoints_3d(r.cls, r.model).mean(0))
        assert 0.0 <= sk.rotation_error_deg(pose.R, truth) <= 180.0
        # Against the labels the image shows (a bottle's keypoints turned to face the camera).
        labels = renders.image_keypoints(r)
        hits += list(np.linalg.norm(pose.keypoints - labels, axis=1) < 0.1 * max(r.box[2:]))
    assert renders.is_revolution("bottle") and not renders.is_revolution("car")
    assert np.mean(hits) >= 0.52, np.mean(hits)


def test_class_estimator_errors(estimator, renders):
    r = renders.renders[0]
    image = renders.load_rgb(r)
    with pytest.raises(sk.UnknownObjectError, match="no class 'diningtable'"):
        estimator.estimate(image, r.box, "diningtable")
    with pytest.raises(sk.UnknownObjectError, match="no class"):
        estimator.estimate(image, r.box, ["car"])
    with pytest.raises(sk.InvalidBoxError):
        estimator.estimate(image, [0, 0, 10], r.cls)
    with pytest.raises(sk.InvalidIntrinsicsError, match="K must have shape"):
        estimator.estimate(image, r.box, r.cls, K=np.eye(2))
    with pytest.raises(sk.InvalidIntrinsicsError):
        estimator.estimate(image, r.box, r.cls, K=np.diag([-100.0, 100.0, 1.0]))
    with pytest.raises(sk.InvalidParameterError, match="planar"):
        estimator.estimate(image, r.box, r.cls, planar="flip")
    with pytest.raises(sk.InvalidParameterError, match="weighting"):
        estimator.estimate(image, r.box, r.cls, weighting="loud")
    with pytest.raises(sk.InvalidImageError):
        estimator.estimate(image[..., 0], r.box, r.cls)
    with pytest.raises(sk.ModelFileError, match="no class model"):
        sk.ClassPoseEstimator(class_models={})
    with pytest.raises(sk.InvalidParameterError, match="robust"):
        sk.ClassPoseEstimator(robust="yes")


def test_class_pose_hypotheses_are_deterministic_scored_and_validated(renders):
    """Hypotheses for classes (the default): deterministic, each pose scored, at least as well
    explained by the heatmaps as the single fit where the keypoint order is the same."""
    single = sk.ClassPoseEstimator(threads=1, hypotheses=0)
    with_h = sk.ClassPoseEstimator(threads=1)
    assert with_h.estimator.hypotheses == 64 and single.estimator.hypotheses == 0
    for r in renders.renders[:6]:
        image = renders.load_rgb(r)
        a, b, plain = (e.estimate(image, r.box, r.cls) for e in (with_h, with_h, single))
        assert np.array_equal(a.R, b.R) and a.pose_score == b.pose_score and 0 <= a.pose_score <= 1
        same_order = (a.keypoint_order is None) == (plain.keypoint_order is None) and (
            a.keypoint_order is None or np.array_equal(a.keypoint_order, plain.keypoint_order)
        )
        if same_order:
            assert a.heatmap_score >= plain.heatmap_score - 0.05
    for bad in (-1, 2.5, "8"):
        with pytest.raises(sk.InvalidParameterError, match="hypotheses"):
            sk.ClassPoseEstimator(threads=1, hypotheses=bad)
