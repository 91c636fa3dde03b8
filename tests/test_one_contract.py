"""One contract for every entry point: the same bad argument gets the same exception type from the
fits, PoseEstimator, ClassPoseEstimator and the CLI (an ArgumentError, raised before any work);
a fit the data does not allow is a failed pose from both estimators (a FitError's kind in
``failure``), never raised."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import semkp_rs as sk
from semkp_rs.cli import main
from semkp_rs.fitting import check_K, fit_object
from semkp_rs.poses import Method, Status, Weighting

CLASS_DATA = Path(__file__).parent / "data" / "pascal3d_renders"
K_GOOD = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])

#: (what, K, exception, message fragment): bad intrinsics, the same for every entry point.
BAD_K = [
    ("2x2", np.eye(2), sk.InvalidIntrinsicsError, "K must have shape"),
    ("NaN", np.where(np.eye(3) > 0, np.nan, 0.0), sk.InvalidIntrinsicsError, None),
    ("negative focal", np.diag([-100.0, 100.0, 1.0]), sk.InvalidIntrinsicsError, None),
]
#: (options, message fragment): bad fit options, to a FitOptions or either estimator.
BAD_OPTIONS = [
    (dict(lam=float("nan")), "lam"),
    (dict(lam=-1.0), "lam"),
    (dict(robust_scale=-1.0), "robust_scale"),
    (dict(robust_scale=float("inf")), "robust_scale"),
    (dict(robust="yes"), "robust"),
    (dict(robust=False, robust_scale=3.0), "robust_scale"),
]


@pytest.fixture(scope="module")
def lmo():
    est = sk.PoseEstimator.from_files(threads=1)
    frame = sk.BopDataset(sk.files.asset_path("lmo_sample"), split="test")
    inst = frame.instances[0]
    return est, frame.load_rgb(inst.image_path), inst


@pytest.fixture(scope="module")
def classes():
    from semkp_rs.render.class_renders import check_class_renders

    raw = json.loads((CLASS_DATA / "class_renders.json").read_text())
    rs = check_class_renders(raw, CLASS_DATA, check_files=False)
    return sk.ClassPoseEstimator(threads=1), rs.load_rgb(rs.renders[0]), rs.renders[0]


def _model(rng):
    return sk.ShapeModel(rng.normal(scale=50.0, size=(8, 3)), rng.normal(scale=5.0, size=(1, 8, 3)))


@pytest.mark.parametrize("what,K,exc,match", BAD_K, ids=[b[0] for b in BAD_K])
def test_a_bad_K_is_the_same_error_everywhere(what, K, exc, match, lmo, classes, rng, capsys):
    est, image, inst = lmo
    with pytest.raises(exc, match=match):
        est.estimate(image, [inst.bbox_visib], [inst.obj_id], color="rgb", K=K)
    with pytest.raises(exc, match=match):
        est.fit(inst.obj_id, np.zeros((8, 2)), np.ones(8), K=K)
    cls_est, cls_image, r = classes
    with pytest.raises(exc, match=match):
        cls_est.estimate(cls_image, r.box, r.cls, K=K)
    m = _model(rng)
    with pytest.raises(exc, match=match):
        sk.fit_full_perspective(rng.normal(size=(8, 2)), K, m)
    # A batch's one camera is the call's error, not "instance 0: …".
    with pytest.raises(exc, match=match) as caught:
        sk.fit_full_perspective_batch(rng.normal(size=(3, 8, 2)), K, m)
    assert "instance" not in str(caught.value)
    assert issubclass(exc, sk.ArgumentError)


@pytest.mark.parametrize("options,name", BAD_OPTIONS, ids=[str(o) for o, _ in BAD_OPTIONS])
def test_bad_fit_options_are_the_same_error_everywhere(options, name, rng):
    with pytest.raises(sk.InvalidParameterError, match=name):
        sk.FitOptions(**options)
    with pytest.raises(sk.InvalidParameterError, match=name):
        sk.fit_weak_perspective(rng.normal(size=(8, 2)), _model(rng), **options)
    det = sk.KeypointDetector(threads=1)
    with pytest.raises(sk.InvalidParameterError, match=name):
        sk.PoseEstimator(det, {}, **options)
    if set(options) == {"robust"}:
        with pytest.raises(sk.InvalidParameterError, match=name):
            sk.ClassPoseEstimator(threads=1, **options)


def test_bad_method_and_weighting_are_parameter_errors(lmo, classes):
    est, image, inst = lmo
    for kwargs in (dict(method="ransac"), dict(weighting="loud"), dict(method="fp")):  # fp: no K
        with pytest.raises(sk.ArgumentError):
            est.estimate(image, [inst.bbox_visib], [inst.obj_id], color="rgb", **kwargs)
    cls_est, cls_image, r = classes
    with pytest.raises(sk.InvalidParameterError, match="weighting"):
        cls_est.estimate(cls_image, r.box, r.cls, weighting="loud")


def test_cli_reports_a_bad_K_in_one_line(tmp_path, capsys):
    image = next((sk.files.asset_path("lmo_sample") / "test").rglob("*.png"))
    rc = main(["predict", str(image), "--K=-1,572,325,242", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "K" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_fit_options_round_trip_and_are_held_once():
    o = sk.FitOptions(lam=2.0, robust_scale=3.0)
    assert (o.lam, o.robust, o.robust_scale, o.max_iter, o.tol) == (2.0, True, 3.0, 200, 1e-8)
    import pickle

    assert pickle.loads(pickle.dumps(o)) == o and hash(pickle.loads(pickle.dumps(o))) == hash(o)
    assert "lam=2.0" in repr(o)
    det = sk.KeypointDetector(threads=1)
    assert sk.PoseEstimator(det, {}, fit_options=o).fit_options is o
    assert sk.PoseEstimator(det, {}, robust=False).fit_options == sk.FitOptions(robust=False)
    with pytest.raises(sk.InvalidParameterError, match="not both"):
        sk.PoseEstimator(det, {}, lam=1.0, fit_options=o)
    with pytest.raises(sk.InvalidParameterError, match="FitOptions"):
        sk.PoseEstimator(det, {}, fit_options={"lam": 1.0})
    # A fit given options= and a scalar is refused: one source of truth.
    m = sk.ShapeModel(np.random.default_rng(0).normal(size=(6, 3)))
    with pytest.raises(sk.InvalidParameterError, match="not both"):
        sk.fit_weak_perspective(np.zeros((6, 2)), m, lam=1.0, options=o)
    # Same options, same result, by either route.
    uv = np.random.default_rng(1).normal(scale=30.0, size=(6, 2))
    a = sk.fit_weak_perspective(uv, m, lam=2.0, robust_scale=3.0)
    b = sk.fit_weak_perspective(uv, m, options=o)
    assert np.array_equal(a.R, b.R) and a.residual == b.residual


@pytest.mark.parametrize("method", [Method.WP, Method.FP])
def test_collinear_keypoints_are_a_failed_pose_not_an_error(method, rng):
    m = _model(rng)
    line = np.stack([np.linspace(100, 300, 8), np.linspace(50, 150, 8)], axis=1)
    pose = fit_object(
        3, m, line, np.ones(8), K=check_K(K_GOOD) if method is Method.FP else None, dist=None,
        method=method, weighting=Weighting.CONFIDENCE, options=sk.FitOptions(), name="thing",
    )  # fmt: skip
    assert pose.status is Status.FAILED and pose.pose is None and not pose.converged
    assert pose.failure.kind == "DegenerateInputError" and "DegenerateInputError: " in str(pose.failure)
    assert (pose.obj_id, pose.name) == (3, "thing")


def test_the_class_estimator_reports_a_failed_fit(classes, monkeypatch):
    """Before the one contract, collinear class keypoints raised DegenerateInputError here while
    PoseEstimator gave status 'failed'; now both give the failed pose."""
    cls_est, image, r = classes
    real = cls_est.detector.detect_checked

    def collinear(*args, **kwargs):
        out = real(*args, **kwargs)
        p = len(out[0].keypoints)
        line = np.stack([np.linspace(10, 60, p), np.linspace(10, 60, p)], axis=1)
        from dataclasses import replace

        return [replace(out[0], keypoints=line)]

    monkeypatch.setattr(cls_est.detector, "detect_checked", collinear)
    # One fit per box: pose hypotheses from the heatmaps' peaks would replace the failed fit.
    monkeypatch.setattr(cls_est.estimator, "hypotheses", 0)
    pose = cls_est.estimate(image, r.box, r.cls)
    assert pose.status == "failed" and pose.viewpoint is None and pose.cls == r.cls
    assert pose.failure.kind == "DegenerateInputError"


def test_a_class_pose_is_an_object_pose(classes):
    cls_est, image, r = classes
    pose = cls_est.estimate(image, r.box, r.cls)
    assert isinstance(pose, sk.ObjectPose) and sk.ClassPose is sk.ObjectPose
    assert pose.cls == r.cls and pose.method == "wp" and pose.status in set(Status)
    assert pose.scale > 0 and pose.translation_2d.shape == (2,) and pose.t is None
    assert len(pose.viewpoint) == 3 and pose.coeffs.ndim == 1
    fp = cls_est.estimate(image, r.box, r.cls, K=r.K)
    assert fp.method == "fp" and fp.t.shape == (3,) and fp.scale is None
    assert str(Status.CONVERGED) == "converged" and f"{Status.FAILED:<8}|" == "failed  |"


def test_fit_options_replace_keeps_what_it_is_not_told():
    o = sk.FitOptions(lam=2.0, max_iter=50, robust_scale=3.0)
    assert o.replace() == o and o.replace(tol=1e-5) == sk.FitOptions(
        lam=2.0, max_iter=50, tol=1e-5, robust_scale=3.0
    )
    assert o.replace(lam=None).lam is None and o.replace(lam=None).robust_scale == 3.0
    # Plain least squares: the robust loss's scale goes with it unless given again.
    assert o.replace(robust=False) == sk.FitOptions(lam=2.0, max_iter=50, robust=False)
    with pytest.raises(sk.InvalidParameterError, match='no option "lamda"'):
        o.replace(lamda=1.0)
    for bad in ({"max_iter": 0}, {"tol": float("nan")}, {"robust": "yes"}, {"lam": -1.0}, {"max_iter": 2.5}):
        with pytest.raises(sk.InvalidParameterError):
            o.replace(**bad)
    with pytest.raises(sk.InvalidParameterError):
        o.replace(robust=False, robust_scale=2.0)  # a scale without the robust loss, as the constructor says
