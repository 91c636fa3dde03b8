"""Object detector, inference side: metadata, letterbox, CenterNet decoding, NMS and detection AP."""

import json

import numpy as np
import pytest

from semkp_rs.errors import ModelFileError
from semkp_rs.metrics import detection_ap
from semkp_rs.object_detector import (
    STRIDE,
    DetectorClass,
    DetectorModelInfo,
    box_iou,
    decode_detections,
    letterbox,
    nms,
)


def _info(**kw) -> DetectorModelInfo:
    base = dict(width=320, height=240, classes=(DetectorClass(1, "ape"), DetectorClass(8, "driller")))
    return DetectorModelInfo(**{**base, **kw})


def _plant(boxes, classes, matrix, num_classes=2, out_hw=(60, 80), scores=None):
    """Network outputs with one exact peak per box (image pixels), as a perfect network gives."""
    heat = np.zeros((num_classes, *out_hw), np.float32)
    size = np.zeros((2, *out_hw), np.float32)
    offset = np.zeros((2, *out_hw), np.float32)
    s = matrix[0, 0]
    for k, (box, c) in enumerate(zip(boxes, classes)):
        x, y, w, h = box
        cx = (s * (x + w / 2) + matrix[0, 2]) / STRIDE
        cy = (s * (y + h / 2) + matrix[1, 2]) / STRIDE
        ix, iy = int(cx), int(cy)
        heat[c, iy, ix] = 0.9 if scores is None else scores[k]
        size[:, iy, ix] = np.log([s * w, s * h])
        offset[:, iy, ix] = (cx - ix, cy - iy)
    return heat, size, offset


def test_letterbox_fits_the_whole_image_centred():
    m = letterbox((480, 640), (240, 320))
    np.testing.assert_allclose(m, [[0.5, 0, 0], [0, 0.5, 0]])
    m = letterbox((400, 400), (240, 320))  # square image: bars left and right
    corners = np.array([[0, 0], [400, 400]]) @ m[:, :2].T + m[:, 2]
    np.testing.assert_allclose(corners, [[40, 0], [280, 240]])


def test_decoding_recovers_planted_boxes_in_image_pixels():
    matrix = letterbox((480, 640), (240, 320))
    boxes = np.array([[100.5, 80.25, 60.0, 90.0], [400.0, 300.0, 120.0, 44.0], [10.0, 20.0, 30.0, 40.0]])
    classes = [0, 1, 1]
    heat, size, offset = _plant(boxes, classes, matrix, scores=[0.9, 0.8, 0.6])
    found = decode_detections(heat, size, offset, matrix, (480, 640), [1, 8], 0.3)
    assert [d.obj_id for d in found] == [1, 8, 8]
    assert [round(d.score, 6) for d in found] == [0.9, 0.8, 0.6]
    for d, b in zip(found, boxes):
        np.testing.assert_allclose(d.box, b, atol=1e-4)
    # Below the threshold: gone; max_detections caps the list, best first.
    assert len(decode_detections(heat, size, offset, matrix, (480, 640), [1, 8], 0.7)) == 2
    assert [d.score for d in decode_detections(heat, size, offset, matrix, (480, 640), [1, 8], 0.3, 1)] == [
        pytest.approx(0.9)
    ]


def test_decoding_keeps_local_maxima_only_and_clips_to_the_image():
    matrix = letterbox((480, 640), (240, 320))
    heat, size, offset = _plant([[560.0, 420.0, 100.0, 100.0]], [0], matrix)
    iy, ix = np.argwhere(heat[0] > 0)[0]
    heat[0, iy, ix + 1] = 0.5  # a shoulder of the same peak: not a maximum of its 3×3 neighbourhood
    found = decode_detections(heat, size, offset, matrix, (480, 640), [1, 8], 0.3)
    assert len(found) == 1
    x, y, w, h = found[0].box
    assert x + w <= 640 and y + h <= 480  # clipped to the image
    np.testing.assert_allclose([x, y, w, h], [560.0, 420.0, 80.0, 60.0], atol=1e-4)


def test_decoding_of_the_letterboxed_bars_maps_back():
    matrix = letterbox((300, 300), (240, 320))  # zoom 0.8, bars of 40 px left and right
    box = np.array([50.0, 60.0, 100.0, 80.0])
    heat, size, offset = _plant([box], [1], matrix)
    (d,) = decode_detections(heat, size, offset, matrix, (300, 300), [1, 8], 0.3)
    np.testing.assert_allclose(d.box, box, atol=1e-4)


def test_training_targets_decode_back_to_their_boxes():
    from semkp_rs.training.detector_data import gaussian_targets

    boxes = np.array([[20.0, 30.0, 40.0, 50.0], [150.0, 100.0, 90.0, 60.0], [161.0, 101.0, 20.0, 20.0]])
    heat, size, offset, mask = gaussian_targets(boxes, np.array([0, 1, 0]), 2, (60, 80))
    assert mask.sum() == 3 and heat.max() == 1.0 and (heat == 1.0).sum() == 3
    found = decode_detections(
        heat, size, offset, np.array([[1.0, 0, 0], [0, 1.0, 0]]), (240, 320), [1, 8], 0.5
    )
    assert len(found) == 3
    for b in boxes:
        assert max(box_iou(b, np.array([d.box for d in found]))) > 1 - 1e-6


def test_nms_suppresses_overlaps_within_a_class_only():
    boxes = np.array([[0, 0, 10, 10], [1, 1, 10, 10], [50, 50, 10, 10], [0, 0, 10, 9.5]], float)
    keep = nms(boxes, np.array([0.9, 0.8, 0.7, 0.95]), 0.5)
    assert keep.tolist() == [3, 2]
    assert nms(boxes, np.array([0.9, 0.8, 0.7, 0.95]), 0.99).tolist() == [3, 0, 1, 2]
    # decode_detections applies it per class: the same box in two classes stays twice.
    matrix = letterbox((240, 320), (240, 320))
    heat, size, offset = _plant([[100, 100, 40, 40], [100, 100, 40, 40]], [0, 1], matrix)
    assert len(decode_detections(heat, size, offset, matrix, (240, 320), [1, 8], 0.3)) == 2


def test_box_iou_by_hand():
    assert box_iou(np.array([0, 0, 10, 10.0]), np.array([[5, 0, 10, 10.0]]))[0] == pytest.approx(50 / 150)
    assert box_iou(np.array([0, 0, 10, 10.0]), np.array([[20, 20, 5, 5.0]]))[0] == 0.0


def test_detection_ap_by_hand():
    gt = {"a": [(np.array([0, 0, 10, 10.0]), False)], "b": [(np.array([0, 0, 10, 10.0]), False)]}
    dets = [
        ("a", 0.9, np.array([0, 0, 10, 10.0])),  # TP
        ("a", 0.8, np.array([0, 0, 10, 10.0])),  # duplicate: FP
        ("b", 0.7, np.array([1, 1, 10, 10.0])),  # TP (IoU 0.68)
    ]
    s = detection_ap(dets, gt, 0.5, operating_score=0.75)
    # Precision envelope: 1.0 up to recall 0.5, then 2/3 up to recall 1.0.
    expected = (51 * 1.0 + 50 * (2 / 3)) / 101
    assert s.ap == pytest.approx(expected)
    assert s.recall == 0.5 and s.precision == 0.5 and s.num_gt == 2
    assert detection_ap(dets, gt, 0.7).ap < s.ap  # b's box misses at IoU 0.7


def test_detection_ap_ignores_boxes_marked_ignore():
    gt = {"a": [(np.array([0, 0, 10, 10.0]), False), (np.array([50, 50, 10, 10.0]), True)]}
    hit_ignored = [("a", 0.9, np.array([50, 50, 10, 10.0])), ("a", 0.5, np.array([0, 0, 10, 10.0]))]
    s = detection_ap(hit_ignored, gt)
    assert s.ap == pytest.approx(1.0) and s.num_gt == 1 and s.num_detections == 1
    assert np.isnan(detection_ap([], {"a": []}).ap)


def test_metadata_round_trip_and_checks():
    info = _info()
    assert DetectorModelInfo.from_json(info.to_json()) == info
    assert info.class_index(8) == 1 and info.class_index(5) is None and info.output_size == (60, 80)
    bad = [
        {"classes": (DetectorClass(1, "a"), DetectorClass(1, "b"))},
        {"classes": ()},
        {"std": (0.5, 0.0, 0.5)},
        {"mean": (float("nan"), 0.5, 0.5)},
        {"score_threshold": 1.5},
        {"width": 322},
        {"color": "hsv"},
    ]
    for kw in bad:
        with pytest.raises(ModelFileError):
            DetectorModelInfo.from_json(_info(**kw).to_json())
    for text in ("null", "[]", json.dumps({"format": "semkp-keypoints/1"}), "{"):
        with pytest.raises(ModelFileError):
            DetectorModelInfo.from_json(text)


def test_network_shapes_are_checked_against_the_metadata():
    info = _info()
    info.check_network(["N", 3, 240, 320], [["N", 2, 60, 80], ["N", 2, 60, 80], ["N", 2, 60, 80]])
    with pytest.raises(ModelFileError, match="input"):
        info.check_network(["N", 3, 256, 320], [["N", 2, 60, 80]] * 3)
    with pytest.raises(ModelFileError, match="outputs"):
        info.check_network(["N", 3, 240, 320], [["N", 3, 60, 80], ["N", 2, 60, 80], ["N", 2, 60, 80]])
    with pytest.raises(ModelFileError, match="outputs"):
        info.check_network(["N", 3, 240, 320], [["N", 2, 60, 80]])
