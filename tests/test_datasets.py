"""The BOP-format reader, on the generated fixture and (when present) on LM-O."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from semkp_rs.datasets import BopDataset
from semkp_rs.errors import DatasetError

LMO = Path(__file__).resolve().parents[2] / "shared" / "data" / "lmo"


def test_fixture_instances_and_projection(bop_fixture):
    ds = BopDataset(bop_fixture)
    assert ds.object_ids == [1, 2] and len(ds.instances) == 48
    inst = ds.instances[0]
    kp = ds.keypoints_2d(inst)
    assert kp.shape == (5, 2)
    x, y, w, h = inst.bbox_obj
    assert np.all((kp >= [x, y]) & (kp <= [x + w, y + h]))
    assert ds.object_name(1) == "obj_000001" and ds.keypoint_names[2] == [f"kp{i}" for i in range(6)]
    img = ds.load_rgb(inst.image_path)
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8


def test_split_holds_out_a_contiguous_id_range(bop_fixture):
    train, val = BopDataset(bop_fixture).split_by_image_id(0.25)
    train_ids, val_ids = {i.im_id for i in train}, {i.im_id for i in val}
    assert val_ids == set(range(18, 24)) and max(train_ids) < min(val_ids)


def test_missing_and_malformed_files(bop_fixture, tmp_path):
    with pytest.raises(DatasetError, match="no split folder"):
        BopDataset(tmp_path)
    broken = tmp_path / "broken"
    shutil.copytree(bop_fixture, broken)
    (broken / "kpts3d.json").write_text(json.dumps({"1": [[0, 0, 0]]}))
    with pytest.raises(DatasetError, match="malformed keypoints"):
        BopDataset(broken)
    (broken / "kpts3d.json").write_text("{not json")
    with pytest.raises(DatasetError, match="not valid JSON"):
        BopDataset(broken)
    (broken / "kpts3d.json").unlink()
    with pytest.raises(DatasetError, match="missing dataset file"):
        BopDataset(broken)


@pytest.mark.skipif(not LMO.is_dir(), reason="LM-O data not present")
def test_lmo_targets_and_keypoints_lie_on_the_objects():
    ds = BopDataset(LMO, targets_only=True)
    assert len(ds.instances) == 1105 and ds.object_name(8) == "driller"
    inside = []
    for inst in ds.instances[:200]:
        x, y, w, h = inst.bbox_obj
        kp = ds.keypoints_2d(inst)
        inside.append(np.mean((kp >= [x - 2, y - 2]) & (kp <= [x + w + 2, y + h + 2])))
    # Semantic keypoints sit on the object's surface, so they project inside its full box.
    assert np.mean(inside) > 0.99


def test_annotations_that_disagree_are_refused_not_dropped(tmp_path):
    """scene_gt_info with fewer entries than scene_gt would make evaluate score fewer instances."""
    from semkp_rs.cli import sample_dataset

    root = tmp_path / "ds"
    shutil.copytree(sample_dataset(), root)
    (scene,) = [p for p in (root / "test").iterdir() if p.is_dir()]
    original = (scene / "scene_gt_info.json").read_text()
    infos = json.loads(original)
    key = sorted(infos)[0]
    infos[key] = infos[key][:3]
    (scene / "scene_gt_info.json").write_text(json.dumps(infos))
    with pytest.raises(DatasetError, match="instances in scene_gt.json but 3"):
        BopDataset(root)
    (scene / "scene_gt_info.json").write_text(original)
    shutil.copytree(scene, root / "test" / "scene_two")
    with pytest.raises(DatasetError, match="named by its number"):
        BopDataset(root)
