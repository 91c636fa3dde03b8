"""KeypointDetector on the shipped LM-O model: real frames, batching, bad input (no torch needed)."""

from pathlib import Path

import numpy as np
import pytest

from semkp_rs.datasets import BopDataset
from semkp_rs.datasets.bop import nearest_copy
from semkp_rs.detector import KeypointDetector, default_model_path
from semkp_rs.errors import InvalidBoxError, InvalidImageError, ModelFileError, UnknownObjectError

LMO = Path(__file__).resolve().parents[2] / "shared" / "data" / "lmo"
LMO_IDS = [1, 5, 6, 8, 9, 10, 11, 12]


@pytest.fixture(scope="module")
def detector():
    return KeypointDetector(threads=1)


def test_shipped_model_describes_the_lmo_objects(detector):
    assert default_model_path().stat().st_size < 20e6
    assert sorted(detector.objects) == LMO_IDS
    assert detector.objects[8].name == "driller" and detector.objects[8].num_keypoints == 11
    assert detector.info.num_heatmaps == 76 and detector.info.input_size == 128


def test_batch_colour_order_and_heatmaps(detector, rng):
    img = rng.integers(0, 255, size=(240, 320, 3), dtype=np.uint8)
    boxes = [[20, 30, 60, 80], [150, 100, 90, 50]]
    res = detector.detect(img, boxes, [1, 8], color="rgb", return_heatmaps=True)
    assert [r.keypoints.shape for r in res] == [(9, 2), (11, 2)]
    assert res[1].heatmaps.shape == (11, 32, 32) and np.all(res[1].confidences >= 0)
    single = detector.detect(img, boxes[1], 8, color="rgb")[0]
    assert np.allclose(single.keypoints, res[1].keypoints, atol=1e-3)
    assert single.heatmaps is None
    bgr = detector.detect(np.ascontiguousarray(img[..., ::-1]), boxes[1], 8, color="bgr")[0]
    assert np.allclose(bgr.keypoints, single.keypoints, atol=1e-3)
    # The confidences are the heatmap peaks of the object's own channels.
    assert np.allclose(res[1].confidences, np.clip(res[1].heatmaps.max(axis=(1, 2)), 0, None), atol=1e-6)


@pytest.mark.skipif(not LMO.is_dir(), reason="LM-O data not present")
def test_shipped_model_finds_keypoints_on_held_out_lmo_frames(detector):
    ds = BopDataset(LMO, min_visib=0.5)
    _, val = ds.split_by_image_id(0.2)  # the training run's held-out frames
    hits = []
    for inst in val[::4]:
        img = ds.load_rgb(inst.image_path)
        kp = detector.detect(img, inst.bbox_visib, inst.obj_id, color="rgb")[0].keypoints
        err = np.linalg.norm(kp - nearest_copy(kp, ds.keypoints_2d_copies(inst)), axis=1)
        hits += (err < 0.1 * inst.bbox_visib[2:].max()).tolist()
    assert np.mean(hits) > 0.5


def test_missing_corrupt_and_bare_model_files(tmp_path):
    with pytest.raises(ModelFileError, match="not found"):
        KeypointDetector(tmp_path / "nope.onnx")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"\x08\x07garbage" * 10)
    with pytest.raises(ModelFileError, match="cannot load"):
        KeypointDetector(bad)


@pytest.mark.parametrize(
    "image, boxes, ids, color, error, message",
    [
        (np.zeros((48, 64, 3), np.float32), [1, 1, 10, 10], 1, "rgb", InvalidImageError, "uint8"),
        (np.zeros((48, 64), np.uint8), [1, 1, 10, 10], 1, "rgb", InvalidImageError, "H×W×3"),
        (np.zeros((48, 64, 3), np.uint8), [1, 1, 10, 10], 1, "hsv", InvalidImageError, "'rgb' or 'bgr'"),
        (np.zeros((48, 64, 3), np.uint8), [100, 1, 10, 10], 1, "rgb", InvalidBoxError, "outside"),
        (np.zeros((48, 64, 3), np.uint8), [1, 1, 0, 10], 1, "rgb", InvalidBoxError, "zero"),
        (np.zeros((48, 64, 3), np.uint8), [1, 1, 10, 10], 3, "rgb", UnknownObjectError, "object id 3"),
        (np.zeros((48, 64, 3), np.uint8), [[1, 1, 10, 10]], [1, 5], "rgb", ValueError, "1 boxes but 2"),
    ],
)
def test_bad_input(detector, image, boxes, ids, color, error, message):
    with pytest.raises(error, match=message):
        detector.detect(image, boxes, ids, color=color)


def _with_metadata(tmp_path, edit, name="lie.onnx"):
    import json

    onnx = pytest.importorskip("onnx")
    from semkp_rs.detector import default_model_path
    from semkp_rs.model_info import METADATA_KEY

    model = onnx.load(str(default_model_path()))
    (prop,) = [p for p in model.metadata_props if p.key == METADATA_KEY]
    meta = json.loads(prop.value)
    prop.value = json.dumps(edit(meta))
    path = tmp_path / name
    onnx.save(model, str(path))
    return path


def _set(**kw):
    return lambda m: {**m, **kw}


def _objects(change):
    def edit(m):
        objs = [dict(o) for o in m["objects"]]
        change(objs)
        return {**m, "objects": objs}

    return edit


@pytest.mark.parametrize(
    "edit, message",
    [
        (_set(heatmap_size=16), "heatmap size 16"),
        (_set(input_size=96), "input"),
        (_set(crop_margin=0.0), "crop_margin"),
        (_set(crop_margin=float("nan")), "crop_margin"),
        (_set(std=[0.2, 0.0, 0.2]), "std"),
        (_set(mean=[float("nan"), 0.4, 0.4]), "finite"),
        (_set(heatmap_size=0), "heatmap_size"),
        (_objects(lambda o: o[1].update(id=o[0]["id"])), "duplicate object ids"),
        (_objects(lambda o: o[-1].update(stop=o[-1]["stop"] + 40)), "channels"),
        (lambda m: None, "malformed"),
    ],
)
def test_model_metadata_that_lies_is_refused_at_load(tmp_path, edit, message):
    with pytest.raises(ModelFileError, match=message):
        KeypointDetector(_with_metadata(tmp_path, edit))
