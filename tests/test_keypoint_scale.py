"""The keypoint-scale calibration: decoded keypoints spread about the crop's centre by a factor
fitted where the network did not train, stored in the file, applied by every reader of the
heatmaps alike."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import semkp_rs as sk
from semkp_rs.cli import main, sample_dataset
from semkp_rs.codec import HeatmapCodec
from semkp_rs.errors import DatasetError, ModelFileError
from semkp_rs.evaluation.diagnostics import spread_ratio
from semkp_rs.model_info import KeypointModelInfo, KeypointScale
from semkp_rs.score_calibration import keypoint_scale, measure_spread


def test_the_codec_spreads_decoded_keypoints_about_the_crop_centre_and_back():
    plain, spread = HeatmapCodec(128, 32), HeatmapCodec(128, 32, keypoint_scale=1.03)
    crop = plain.crop([100.0, 80.0, 60.0, 90.0], rotation_deg=20.0)
    heat = np.random.default_rng(0).uniform(0, 32, (9, 2))
    a, b = plain.to_image(crop, heat), spread.to_image(crop, heat)
    assert spread_ratio(b, a) == pytest.approx(1.03)
    # The crop's centre (the box's) stays where it is.
    centre = np.array([[16.0, 16.0]])
    assert np.allclose(plain.to_image(crop, centre), spread.to_image(crop, centre))
    assert np.allclose(spread.to_heatmap(crop, b), heat)  # the inverse, for the pose's agreement
    assert np.allclose(plain.to_heatmap(crop, a), heat)


def test_a_scale_is_stored_in_the_metadata_and_checked_when_read():
    info = sk.KeypointDetector(threads=1).info
    scaled = dataclasses.replace(info, keypoint_scale=KeypointScale(1.02, "renders"))
    assert KeypointModelInfo.from_json(scaled.to_json()) == scaled
    assert scaled.codec.keypoint_scale == 1.02
    assert "keypoint_scale" not in dataclasses.replace(info, keypoint_scale=None).to_json()
    for bad in (0.5, 2.0, float("nan"), float("inf")):
        text = dataclasses.replace(info, keypoint_scale=KeypointScale(bad, "x")).to_json()
        with pytest.raises(ModelFileError, match="keypoint scale"):
            KeypointModelInfo.from_json(text)


def test_the_scale_is_the_inverse_median_ratio_under_the_current_scale():
    ratios = np.r_[np.full(15, 0.97), np.full(10, 1.2)]
    assert keypoint_scale(ratios, None, "x").factor == pytest.approx(1 / 0.97)
    # Measured under a scale already: the raw ratios are these over it.
    assert keypoint_scale(ratios, KeypointScale(1.01, "y"), "x").factor == pytest.approx(1.01 / 0.97)
    with pytest.raises(DatasetError, match="20 or more"):
        keypoint_scale(ratios[:5], None, "x")
    with pytest.raises(DatasetError, match="retrain"):
        keypoint_scale(np.full(30, 0.5), None, "x")


def test_measured_spread_follows_the_files_scale():
    detector = sk.KeypointDetector(threads=1)
    detector.info = dataclasses.replace(detector.info, keypoint_scale=None)  # the raw keypoints
    raw = measure_spread(sample_dataset(), detector, progress=False)
    assert len(raw) == 22 and 0.85 < np.median(raw) < 1.15
    detector.info = dataclasses.replace(detector.info, keypoint_scale=KeypointScale(1.05, "test"))
    scaled = measure_spread(sample_dataset(), detector, progress=False)
    assert np.allclose(scaled, 1.05 * raw)


def test_calibrate_score_can_keep_or_drop_the_scale(tmp_path, capsys):
    base = ["calibrate-score", "--dataset", str(sample_dataset()), "--threads", "1", "--hypotheses", "4",
            "--boxes", "visib"]  # fmt: skip
    assert main([*base, "--out", str(tmp_path / "none.onnx"), "--keypoint-scale", "none"]) == 0
    assert sk.KeypointDetector(tmp_path / "none.onnx", threads=1).info.keypoint_scale is None
    assert main([*base, "--out", str(tmp_path / "fit.onnx")]) == 0
    fitted = sk.KeypointDetector(tmp_path / "fit.onnx", threads=1).info.keypoint_scale
    assert fitted is not None and 0.9 < fitted.factor < 1.1
    model = ["--model", str(tmp_path / "fit.onnx")]
    assert main([*base, *model, "--out", str(tmp_path / "kept.onnx"), "--keypoint-scale", "keep"]) == 0
    assert sk.KeypointDetector(tmp_path / "kept.onnx", threads=1).info.keypoint_scale == fitted
    # Refitted from a scaled file: the same factor again (the ratios are measured under it).
    assert main([*base, *model, "--out", str(tmp_path / "refit.onnx")]) == 0
    refit = sk.KeypointDetector(tmp_path / "refit.onnx", threads=1).info.keypoint_scale
    assert refit.factor == pytest.approx(fitted.factor, rel=1e-9)
    with pytest.raises(SystemExit) as stop:
        main([*base, "--out", str(tmp_path / "bad.onnx"), "--keypoint-scale", "maybe"])
    assert stop.value.code == 2 and not (tmp_path / "bad.onnx").exists()
    capsys.readouterr()


def test_calibrate_score_without_onnx_says_so_before_posing_anything(tmp_path, capsys, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "onnx", None)  # import onnx now raises ImportError
    args = ["calibrate-score", "--dataset", str(sample_dataset()), "--out", str(tmp_path / "c.onnx")]
    assert main(args) == 2
    captured = capsys.readouterr()
    assert "pip install 'semkp[train]'" in captured.err and len(captured.err.strip().splitlines()) == 1
    assert "calibration frames" not in captured.err and not (tmp_path / "c.onnx").exists()


def test_a_collapsed_network_is_told_to_retrain():
    with pytest.raises(DatasetError, match="retrain"):
        keypoint_scale(np.zeros(30), None, "x")
    with pytest.raises(DatasetError, match="keep"):
        keypoint_scale(np.ones(3), None, "x")
