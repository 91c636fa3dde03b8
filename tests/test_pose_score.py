"""The pose score: features, the calibration (fit, file round trip, malformed files), the pipeline's
scores, the second look, and ``semkp calibrate-score``."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from test_hypotheses import K, _base, _scene

import semkp_rs as sk
from semkp_rs.cli import main, sample_dataset
from semkp_rs.hypotheses import pose_agreement, score_pose
from semkp_rs.model_info import KeypointModelInfo
from semkp_rs.pose_score import FEATURES, PoseScoreCalibration, box_agreement, fit_calibration
from semkp_rs.score_calibration import calibrate, roc_auc, write_calibrated_model


def _planted(n=3000, seed=0):
    """Features, labels drawn from a known logistic model with per-object offsets, and the truth."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, len(FEATURES))) * [0.3, 0.1, 0.1, 0.2, 0.05] + [-0.7, 0.8, 0.6, 0.7, 0.95]
    obj = rng.choice([1, 5, 9], size=n)
    w = np.array([1.0, 2.0, 0.0, -1.0, 0.5])
    offsets = {1: -1.0, 5: 0.5, 9: 0.0}
    z = ((X - X.mean(0)) / X.std(0)) @ w + np.array([offsets[o] for o in obj])
    p = 1 / (1 + np.exp(-z))
    return X, rng.random(n) < p, obj, p


def test_a_calibration_recovers_a_planted_logistic_model():
    X, y, obj, p = _planted()
    cal = fit_calibration(X, y, obj, "planted")
    got = np.array([cal.probability(x, o) for x, o in zip(X, obj)])
    assert np.corrcoef(got, p)[0, 1] > 0.98 and abs(got.mean() - y.mean()) < 0.01
    assert np.allclose(cal.weights, [1.0, 2.0, 0.0, -1.0, 0.5], atol=0.2)
    assert cal.object_offsets[5] > cal.object_offsets[9] > cal.object_offsets[1]
    assert abs(roc_auc(got, y) - roc_auc(p, y)) < 0.01
    # An object it never saw gets the common offset; a probability stays in [0, 1] for any input.
    assert cal.probability(X[0], 77) == pytest.approx(
        1 / (1 + np.exp(-(np.dot(cal.weights, (X[0] - cal.mean) / np.asarray(cal.scale)) + cal.offset)))
    )
    assert (
        0.0 <= cal.probability(np.full(5, 1e9), 1) <= 1.0
        and 0.0 <= cal.probability(np.full(5, -1e9), 1) <= 1.0
    )


def test_the_calibration_round_trips_through_the_network_metadata():
    X, y, obj, _ = _planted(500)
    cal = fit_calibration(X, y, obj, "planted")
    info = sk.KeypointDetector(threads=1).info
    again = KeypointModelInfo.from_json(dataclasses.replace(info, pose_score=cal).to_json())
    assert again.pose_score == cal
    plain = KeypointModelInfo.from_json(dataclasses.replace(info, pose_score=None).to_json())
    assert plain.pose_score is None and "pose_score" not in json.loads(plain.to_json())


@pytest.mark.parametrize(
    "change",
    [
        {"features": ["heatmap_score"]},
        {"weights": [1.0, 2.0, float("nan"), 0.0, 0.0]},
        {"scale": [1.0, 1.0, 0.0, 1.0, 1.0]},
        {"mean": [1.0, 2.0]},
        {"offset": "x"},
        {"object_offsets": {"a": 1.0}},
        {"object_offsets": [1, 2]},
    ],
)
def test_a_malformed_calibration_in_a_model_file_is_refused(change):
    X, y, obj, _ = _planted(300)
    d = fit_calibration(X, y, obj).to_dict() | change
    with pytest.raises(sk.ModelFileError, match="pose-score calibration"):
        PoseScoreCalibration.from_dict(d)
    info = json.loads(sk.KeypointDetector(threads=1).info.to_json())
    info["pose_score"] = d
    with pytest.raises(sk.ModelFileError):
        KeypointModelInfo.from_json(json.dumps(info))


def test_a_calibration_needs_right_and_wrong_finite_poses():
    X, y, obj, _ = _planted(50)
    for labels in (np.ones(50, bool), np.zeros(50, bool)):
        with pytest.raises(ValueError, match="right and wrong"):
            fit_calibration(X, labels, obj)
    with pytest.raises(ValueError, match="finite"):
        fit_calibration(np.where(np.arange(5) == 0, np.nan, X), y, obj)
    with pytest.raises(ValueError, match="n labels"):
        fit_calibration(X[:, :3], y, obj)
    from semkp_rs.score_calibration import ScoredPoses

    one_kind = ScoredPoses(X, np.ones(50, bool), obj, np.zeros(50), np.array(["visib"] * 50))
    with pytest.raises(sk.DatasetError, match="cannot calibrate"):
        calibrate(one_kind, "")


def test_roc_auc_counts_ties_half():
    rng = np.random.default_rng(3)
    s, y = rng.integers(0, 4, 200).astype(float), rng.random(200) < 0.4
    pos, neg = s[y], s[~y]
    brute = (pos[:, None] > neg[None]).mean() + 0.5 * (pos[:, None] == neg[None]).mean()
    assert roc_auc(s, y) == pytest.approx(brute) and np.isnan(roc_auc(s, np.ones(200, bool)))


def test_box_agreement():
    pts = np.array([[10.0, 10.0], [30.0, 50.0], [np.nan, np.nan]])
    assert box_agreement(pts, [10, 10, 20, 40]) == pytest.approx(1.0)
    assert box_agreement(pts, [100, 100, 5, 5]) == 0.0 and box_agreement(pts[2:], [0, 0, 1, 1]) == 0.0


@pytest.mark.parametrize("seed", [0, 1])
def test_the_score_orders_a_planted_right_pose_above_a_wrong_one(seed):
    model, R, t, uv, codec, crop, maps = _scene(seed, wrong=0)
    right = dataclasses.replace(_base(model, codec, crop, maps), box=np.r_[uv.min(0), uv.max(0) - uv.min(0)])
    wrong = dataclasses.replace(right, pose=sk.MetricPose(R @ np.diag([-1.0, -1.0, 1.0]), t))
    X, y, obj, _ = _planted(500)
    for calibration in (None, fit_calibration(X, y, obj)):
        a = score_pose(right, model, maps, crop, codec, K, None, calibration)
        b = score_pose(wrong, model, maps, crop, codec, K, None, calibration)
        assert (
            a.heatmap_score > b.heatmap_score + 1.0 and a.heatmap_score > -0.3
        )  # bilinear samples of σ = 1 Gaussians
        if calibration is None:  # the geometric mean of the heatmaps at the reprojected keypoints
            assert a.pose_score == pytest.approx(np.exp(a.heatmap_score)) and a.pose_score > b.pose_score
    failed = dataclasses.replace(right, pose=None)
    assert score_pose(failed, model, maps, crop, codec, K, None, None) is failed


def test_the_shipped_network_scores_its_poses_with_its_calibration():
    ds = sk.BopDataset(sample_dataset(), split="test")
    insts = [i for i in ds.instances if i.im_id == ds.instances[0].im_id]
    est = sk.PoseEstimator.from_files(threads=1)
    cal = est.detector.info.pose_score
    # Fitted on renders no network trained on (docs/evaluation.md), with the keypoint scale.
    assert cal is not None and "lmo_calib600_s3" in cal.calibrated_on
    assert est.detector.info.keypoint_scale is not None
    image = ds.load_rgb(insts[0].image_path)
    boxes, ids = [i.bbox_visib for i in insts], [i.obj_id for i in insts]
    poses = est.estimate(image, boxes, ids, color="rgb", K=insts[0].K, return_heatmaps=True)
    codec = est.detector.info.codec
    for p in poses:
        model = est.shape_models[p.obj_id]
        _, features = pose_agreement(p, model, p.heatmaps, codec.crop(p.box), codec, insts[0].K, None)
        assert p.pose_score == pytest.approx(cal.probability(features, p.obj_id)) and 0 <= p.pose_score <= 1
        assert p.box_score is None and p.score is None  # given boxes have no detector score
    assert len({round(p.pose_score, 3) for p in poses}) > 1


def test_the_second_look_keeps_the_better_scoring_pose_and_is_validated():
    ds = sk.BopDataset(sample_dataset(), split="test")
    insts = [i for i in ds.instances if i.im_id == ds.instances[0].im_id]
    args = (ds.load_rgb(insts[0].image_path), [i.bbox_visib for i in insts], [i.obj_id for i in insts])
    first = sk.PoseEstimator.from_files(threads=1).estimate(*args, color="rgb", K=insts[0].K)
    twice = sk.PoseEstimator.from_files(threads=1, second_look=True)
    looked = twice.estimate(*args, color="rgb", K=insts[0].K)
    for a, b in zip(first, looked):
        assert b.pose_score >= a.pose_score and "second_look" in b.timing_ms
        assert (b.pose_score == a.pose_score) == np.array_equal(b.box, a.box)
    assert any(not np.array_equal(a.box, b.box) for a, b in zip(first, looked))
    for bad in (1, "yes", None):
        with pytest.raises(sk.InvalidParameterError, match="second_look"):
            sk.PoseEstimator(sk.KeypointDetector(threads=1), {}, second_look=bad)


def test_calibrate_score_writes_a_network_that_scores_with_its_calibration(tmp_path, capsys):
    out = tmp_path / "calibrated.onnx"
    args = ["calibrate-score", "--dataset", str(sample_dataset()), "--out", str(out), "--threads", "1",
            "--hypotheses", "8"]  # fmt: skip
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "ROC AUC" in printed and str(out) in printed
    det = sk.KeypointDetector(out, threads=1)
    shipped = sk.KeypointDetector(threads=1)
    assert det.info.pose_score is not None and det.info.pose_score != shipped.info.pose_score
    # The keypoint scale is fitted on the same frames (the default --keypoint-scale fit).
    assert det.info.keypoint_scale is not None and "keypoint sets" in det.info.keypoint_scale.calibrated_on
    assert "keypoint scale" in printed
    assert dataclasses.replace(det.info, pose_score=None, keypoint_scale=None) == dataclasses.replace(
        shipped.info, pose_score=None, keypoint_scale=None
    )
    batch = np.random.default_rng(0).normal(size=(2, 3, 128, 128)).astype(np.float32)
    assert np.array_equal(det.heatmaps(batch), shipped.heatmaps(batch))  # the graph is untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calibrated.onnx"]  # nothing else written
    assert main(args) == 0  # a rerun replaces the file
    capsys.readouterr()


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--boxes", "visib,visib"], "--boxes"),
        (["--boxes", "gt"], "--boxes"),
        (["--boxes", ""], "--boxes"),
        (["--out", "{tmp}/x.txt"], "--out"),
        (["--out", "{tmp}"], "--out"),
        (["--image-ids", "5:1"], "--image-ids"),
        (["--boxes", "visib", "--detector", "x.onnx"], "--detector"),
        (["--image-ids", "0:10"], "no target instances"),
        (["--hypotheses", "-1"], "hypotheses"),
    ],
)
def test_calibrate_score_refuses_bad_arguments_in_one_line(tmp_path, capsys, extra, message):
    args = ["calibrate-score", "--dataset", str(sample_dataset()), "--out", str(tmp_path / "c.onnx"),
            "--threads", "1"]  # fmt: skip
    extra = [e.replace("{tmp}", str(tmp_path)) for e in extra]
    if "--out" in extra:
        args = args[:4] + args[6:]
    assert main(args + extra) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "c.onnx").exists()


def test_a_file_that_is_not_a_network_is_not_calibrated(tmp_path):
    bogus = tmp_path / "bogus.onnx"
    bogus.write_bytes(b"not a network")
    X, y, obj, _ = _planted(100)
    with pytest.raises(sk.ModelFileError):
        write_calibrated_model(bogus, tmp_path / "out.onnx", fit_calibration(X, y, obj))
    assert not (tmp_path / "out.onnx").exists()


def test_cli_hypotheses_switches(tmp_path, capsys):
    from semkp_rs.cli import build_parser

    parse = build_parser().parse_args
    base = ["evaluate", "--dataset", "d", "--out", "o"]
    assert parse(base).hypotheses == sk.limits.DEFAULT_HYPOTHESES and parse(base).second_look is False
    assert parse(base + ["--no-hypotheses"]).hypotheses == 0
    assert parse(base + ["--hypotheses", "16", "--second-look"]).second_look is True
    assert parse(["predict", "x.png", "--no-hypotheses"]).hypotheses == 0


def test_a_calibration_of_extreme_numbers_is_refused_and_no_score_is_nan():
    from semkp_rs.pose_score import CALIBRATION_LIMIT, FEATURES, PoseScoreCalibration

    n = len(FEATURES)
    good = {"features": list(FEATURES), "mean": [0.0] * n, "scale": [1.0] * n, "weights": [1.0] * n,
            "offset": 0.0, "object_offsets": {"1": 0.5}, "calibrated_on": "test"}  # fmt: skip
    cal = PoseScoreCalibration.from_dict(good)
    assert 0 < cal.probability(np.zeros(n), 1) < 1
    assert cal.probability(np.full(n, np.nan), 1) == 0.0
    assert cal.probability(np.full(n, np.inf), 1) == 0.0
    for key, value in (("weights", [1e308, -1e308] + [0.0] * (n - 2)), ("scale", [1e-320] * n),
                       ("mean", [10 * CALIBRATION_LIMIT] * n), ("offset", 1e300)):  # fmt: skip
        with pytest.raises(sk.ModelFileError, match="pose-score calibration"):
            PoseScoreCalibration.from_dict({**good, key: value})
