"""The shipped object detector and the image-only pipeline: API, CLI, evaluation, typed errors."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import semkp_rs as sk
from semkp_rs.bop_results import read_detections
from semkp_rs.cli import main, sample_dataset
from semkp_rs.datasets import BopDataset
from semkp_rs.object_detector import DetectorClass, box_iou

SAMPLE = sample_dataset()
FRAME = SAMPLE / "test" / "000002" / "rgb" / "000750.png"
K_ARG = "572.4114,573.57043,325.2611,242.04899"
#: Two frames rendered by ``semkp render`` (seed 7, not a training seed) from LM-O's coloured meshes.
RENDERS = Path(__file__).parent / "data" / "lmo_render"
#: Share of the well-visible (≥ 50 %) objects of the bundled held-out frames found at IoU ≥ 0.5
#: (the shipped detector: 18 of 18).
RECALL_HELD_OUT = 0.9


@pytest.fixture(scope="module")
def detector():
    return sk.ObjectDetector(threads=1)


@pytest.fixture(scope="module")
def estimator():
    return sk.PoseEstimator.from_files(threads=1)


def _truth(root: Path, split: str):
    ds = BopDataset(root, split=split, min_visib=0.0)
    frames: dict = {}
    for inst in ds.instances:
        frames.setdefault(inst.image_path, []).append(inst)
    return frames


def test_shipped_detector_finds_the_visible_objects_of_held_out_frames(detector):
    """Frames 750, 801, 850: held out from the detector's training (ids < 750)."""
    hits, total = 0, 0
    for path, insts in _truth(SAMPLE, "test").items():
        found = detector.detect(BopDataset.load_rgb(path))
        assert all(found[k].score >= found[k + 1].score for k in range(len(found) - 1))
        for inst in insts:
            if inst.visib_fract < 0.5:
                continue
            total += 1
            mine = [d.box for d in found if d.obj_id == inst.obj_id]
            hits += bool(mine) and box_iou(inst.bbox_visib, np.array(mine)).max() >= 0.5
    assert total >= 15 and hits / total >= RECALL_HELD_OUT


def test_rendered_objects_get_tight_boxes(detector):
    ious = []
    for path, insts in _truth(RENDERS, "train").items():
        found = detector.detect(BopDataset.load_rgb(path))
        for inst in insts:
            if inst.visib_fract < 0.9:
                continue
            mine = [d.box for d in found if d.obj_id == inst.obj_id]
            ious.append(box_iou(inst.bbox_visib, np.array(mine)).max() if mine else 0.0)
    # The shipped detector: median IoU 0.81, 9 of 10 at IoU ≥ 0.5 (the 0.9 is not reached).
    assert len(ious) >= 8 and np.median(ious) > 0.75 and np.mean(np.array(ious) >= 0.5) >= 0.8


def test_image_only_estimate_returns_every_object_found_with_its_score(estimator):
    image = BopDataset.load_rgb(FRAME)
    K = np.array([[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]])
    poses = estimator.estimate(image, color="rgb", K=K)
    assert len(poses) >= 4
    assert all(p.score is not None and 0 < p.score <= 1 and p.box.shape == (4,) for p in poses)
    assert [p.score for p in poses] == sorted((p.score for p in poses), reverse=True)
    assert all(p.t is not None and "detect" in p.timing_ms for p in poses)
    given = estimator.estimate(image, [poses[0].box], [poses[0].obj_id], color="rgb", K=K)
    np.testing.assert_array_equal(given[0].R, poses[0].R)  # same box, same pose
    assert given[0].score is None
    # BGR in, same detections.
    bgr = estimator.estimate(image[..., ::-1].copy(), color="bgr", K=K)
    assert [p.obj_id for p in bgr] == [p.obj_id for p in poses]


def test_predict_without_a_box_detects_and_draws_the_boxes(tmp_path, capsys):
    out = tmp_path / "pred"
    argv = ["predict", str(FRAME), "--K", K_ARG, "--out", str(out), "--threads", "1", "--json", "-"]
    assert main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    assert len(result["objects"]) >= 4
    assert all(0 < o["box_score"] <= 1 and len(o["box"]) == 4 for o in result["objects"])
    assert (out / "000750_poses.png").stat().st_size > 0
    assert len(list(out.glob("000750_*_*.png"))) == len(result["objects"])


def test_evaluate_with_detected_boxes_scores_detection_and_poses(estimator, tmp_path):
    from semkp_rs.bop_results import read_results
    from semkp_rs.evaluation import evaluate, read_summary

    summary = evaluate(
        SAMPLE, tmp_path, estimator, boxes="detect", overlays=1, progress=False, methods=("fp",)
    )
    det = summary["detection"]["objects"]
    assert 0.0 <= det["all"]["ap50"] <= 1.0 and det["all"]["n"] >= 20
    assert summary["variants"]["fp"]["all"]["n"] == 22  # every target, found or not
    assert read_summary(tmp_path / "summary.json")["detection"] == json.loads(
        json.dumps(summary["detection"])
    )
    detections = read_detections(tmp_path / "detections.json")
    assert detections and all(d.time > 0 for d in detections)
    best: dict = {}  # the pose of an object uses its best-scoring detection in the image
    for d in detections:
        if d.score > best.get((d.im_id, d.obj_id), (0.0,))[0]:
            best[(d.im_id, d.obj_id)] = (d.score, d.bbox)
    rows = read_results(tmp_path / "results.csv")
    # The score column is the pose's own score (of the pose from that box), not the box's.
    frames = {i.im_id: i for i in BopDataset(SAMPLE, targets_only=True).instances}
    assert rows
    for e in rows:
        box_score, box = best[(e.im_id, e.obj_id)]
        frame = frames[e.im_id]
        (pose,) = estimator.estimate(
            BopDataset.load_rgb(frame.image_path), [box], [e.obj_id], color="rgb", K=frame.K
        )
        assert abs(e.score - pose.pose_score) < 1e-4 and 0.0 <= pose.pose_score <= 1.0
    assert any(abs(e.score - best[(e.im_id, e.obj_id)][0]) > 1e-3 for e in rows)
    assert list((tmp_path / "overlays").glob("scene_*.png"))


def test_bad_input_to_the_detector_is_typed(detector, estimator):
    image = BopDataset.load_rgb(FRAME)
    with pytest.raises(sk.InvalidImageError, match="uint8"):
        detector.detect(image.astype(np.float32))
    with pytest.raises(sk.InvalidImageError):
        detector.detect(image[..., 0])
    with pytest.raises(sk.InvalidParameterError, match="score_threshold"):
        detector.detect(image, score_threshold=1.5)
    with pytest.raises(sk.InvalidParameterError, match="max_detections"):
        detector.detect(image, max_detections=0)
    with pytest.raises(sk.ModelFileError, match="not found"):
        sk.ObjectDetector("missing.onnx")
    with pytest.raises(sk.ModelFileError, match="detector metadata"):
        sk.ObjectDetector(sk.default_model_path())  # the keypoint network is not a detector


def test_a_detector_whose_classes_the_keypoint_model_lacks_is_refused(estimator):
    other = sk.ObjectDetector(threads=1)
    for classes in ((DetectorClass(3, "bowl"),), (DetectorClass(8, "drill"),)):
        other.info = replace(other.info, classes=classes)
        with pytest.raises(sk.ModelFileError, match="not an object of the keypoint model"):
            sk.PoseEstimator(estimator.detector, estimator.shape_models, object_detector=other)
    without = sk.PoseEstimator(estimator.detector, estimator.shape_models)
    with pytest.raises(sk.InvalidParameterError, match="no object detector"):
        without.estimate(BopDataset.load_rgb(FRAME), color="rgb")
