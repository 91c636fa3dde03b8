"""A class network's azimuth head resolves its left/right confusions: planted swapped keypoints
are fitted in the swap whose viewpoint the head finds likeliest."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import semkp_rs as sk
from semkp_rs.class_fit import azimuth_probability, symmetric_swaps
from semkp_rs.viewpoints import azimuth_bin_centres, viewpoint_rotation


def test_azimuth_probability_interpolates_between_bin_centres():
    probs = np.zeros(12)
    probs[2] = 1.0  # the bin centred on 60°
    assert azimuth_probability(probs, 60.0) == pytest.approx(1.0)
    assert azimuth_probability(probs, 75.0) == pytest.approx(0.5)
    assert azimuth_probability(probs, 90.0) == pytest.approx(0.0)
    probs = np.zeros(12)
    probs[0] = 1.0
    assert azimuth_probability(probs, 345.0) == pytest.approx(0.5)  # wraps round
    assert azimuth_bin_centres(12)[2] == 60.0


def test_the_car_swaps_left_and_right_only():
    car = sk.load_class_model("car")
    (lateral,) = symmetric_swaps(car.model.mean)
    names = car.keypoint_names
    for j, k in enumerate(lateral):
        if j != k:
            sides = {w for n in (names[j], names[k]) for w in n.split("_") if w in ("left", "right")}
            assert sides == {"left", "right"} and names[j].replace("left", "right") in (
                names[k], names[k].replace("left", "right")), (names[j], names[k])  # fmt: skip


@pytest.fixture(scope="module")
def estimator():
    return sk.ClassPoseEstimator(threads=1)


def _planted(estimator, monkeypatch, keypoints, probs):
    real = estimator.detector.detect_checked

    def planted(*args, **kwargs):
        (det,) = real(*args, **kwargs)
        return [replace(det, keypoints=keypoints, confidences=np.ones(len(keypoints)), azimuth_probs=probs)]

    monkeypatch.setattr(estimator.detector, "detect_checked", planted)


@pytest.mark.parametrize("azimuth", [60.0, 130.0, 240.0])
def test_a_left_right_confusion_is_undone_by_the_azimuth_head(estimator, monkeypatch, azimuth):
    cls = "car"
    obj_id, model = estimator.classes[cls]
    entry = estimator.estimator.objects[obj_id]
    (swap,) = entry.swaps
    R = viewpoint_rotation(azimuth, 15.0, 0.0)
    uv = 40.0 * (model.mean @ R.T)[:, :2] + [120.0, 110.0]
    confused = uv[swap]  # the network put each keypoint where its mirror partner is
    probs = np.full(12, 0.01)
    probs[int(round(azimuth / 30.0)) % 12] = 1.0
    probs /= probs.sum()
    image = np.zeros((240, 240, 3), np.uint8)
    box = [60, 50, 120, 120]
    _planted(estimator, monkeypatch, confused, probs)
    cued = estimator.estimate(image, box, cls)
    plain = sk.PoseEstimator(
        estimator.detector, catalogue=estimator.estimator.objects, viewpoint_cue=False
    ).estimate(image, [box], [cls], color="rgb")[0]

    def off(pose):
        d = abs(pose.viewpoint[0] - azimuth) % 360.0
        return min(d, 360.0 - d)

    assert off(cued) < 3.0 and np.array_equal(cued.keypoint_order, swap)
    assert off(plain) > 30.0 and plain.keypoint_order is None  # the mirrored view
    assert np.array_equal(cued.keypoints, confused)  # reported as detected


def test_without_an_azimuth_head_the_keypoints_are_fitted_as_found(estimator, monkeypatch):
    cls = "car"
    _, model = estimator.classes[cls]
    uv = 40.0 * (model.mean @ viewpoint_rotation(60.0, 15.0, 0.0).T)[:, :2] + [120.0, 110.0]
    _planted(estimator, monkeypatch, uv, None)
    pose = estimator.estimate(np.zeros((240, 240, 3), np.uint8), [60, 50, 120, 120], cls)
    assert pose.keypoint_order is None and abs(pose.viewpoint[0] - 60.0) < 3.0


def test_viewpoint_cue_is_a_bool(estimator):
    with pytest.raises(sk.InvalidParameterError, match="viewpoint_cue"):
        sk.PoseEstimator(estimator.detector, catalogue=estimator.estimator.objects, viewpoint_cue="yes")
