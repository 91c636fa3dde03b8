"""KeypointDetector.detect takes ObjectDetector's Detection list as it comes: boxes and object ids
from the detections; plain boxes still need their ids."""

from pathlib import Path

import cv2
import numpy as np
import pytest

import semkp_rs as sk

FRAME = Path(sk.__file__).parent / "assets" / "lmo_sample" / "test" / "000002" / "rgb" / "000750.png"


@pytest.fixture(scope="module")
def detector():
    return sk.KeypointDetector()


@pytest.fixture(scope="module")
def image():
    return cv2.imread(str(FRAME))


DETECTIONS = [
    sk.Detection(obj_id=8, box=np.array([322.0, 115.0, 138.0, 112.0]), score=0.9),
    sk.Detection(obj_id=9, box=np.array([319.6, 293.3, 74.0, 60.1]), score=0.8),
]


def test_detections_give_the_same_keypoints_as_their_boxes_and_ids(detector, image):
    got = detector.detect(image, DETECTIONS, color="bgr")
    want = detector.detect(image, [d.box for d in DETECTIONS], [d.obj_id for d in DETECTIONS], color="bgr")
    assert [k.obj_id for k in got] == [8, 9]
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a.keypoints, b.keypoints)
        np.testing.assert_array_equal(a.confidences, b.confidences)
    one = detector.detect(image, DETECTIONS[1], color="bgr")  # a single detection
    np.testing.assert_array_equal(one[0].keypoints, want[1].keypoints)
    batch, transforms = detector.crops(image, DETECTIONS, color="bgr")
    assert batch.shape[0] == len(transforms) == 2


def test_no_detections_give_no_keypoints(detector, image):
    assert detector.detect(image, [], color="bgr") == []


def test_detections_with_obj_ids_beside_them_are_refused(detector, image):
    with pytest.raises(sk.UnknownObjectError, match="carry their object ids: leave obj_ids out"):
        detector.detect(image, DETECTIONS, [8, 9], color="bgr")


def test_plain_boxes_still_need_their_ids(detector, image):
    with pytest.raises(sk.UnknownObjectError, match="obj_ids is missing beside plain boxes"):
        detector.detect(image, [[322, 115, 138, 112]], color="bgr")


def test_detections_mixed_with_plain_boxes_are_refused(detector, image):
    with pytest.raises(sk.InvalidBoxError, match="mix detections and plain"):
        detector.detect(image, [DETECTIONS[0], [1, 2, 3, 4]], color="bgr")


def test_a_detection_of_an_unknown_object_names_the_known_ones(detector, image):
    bad = sk.Detection(obj_id=99, box=np.array([10.0, 10.0, 20.0, 20.0]), score=0.5)
    with pytest.raises(sk.UnknownObjectError, match=r"object id 99 is not in this model"):
        detector.detect(image, [bad], color="bgr")
