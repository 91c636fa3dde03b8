"""Class-level shape models: loaders (PASCAL3D+, KeypointNet), PCA per class, save/load/check,
the bundled set, typed errors."""

import json
from pathlib import Path

import numpy as np
import pytest

import semkp_rs as sk
from semkp_rs.class_models import build_class_model, check_class_models, load_class_models, save_class_models
from semkp_rs.datasets.keypointnet import load_keypointnet
from semkp_rs.datasets.pascal3d import common_keypoints, load_cad_keypoints
from semkp_rs.errors import DatasetError

DATA = Path(__file__).parent / "data"


def test_keypointnet_loader_against_the_hand_checked_first_chair():
    models = load_keypointnet(DATA / "keypointnet_chair_one.json")
    (kps,) = models.values()
    assert list(models) == ["8d458ab12073c371caa2c06fded3ca21"]
    np.testing.assert_allclose(
        kps["semantic_0"], [0.14091572622464787, 0.4226130447403096, 0.14109252524853533]
    )
    np.testing.assert_allclose(
        kps["semantic_1"], [-0.15260529948083268, 0.4234767944138027, 0.1412396632360413]
    )
    assert len(kps) == 17  # this chair carries 17 of KeypointNet's semantic ids


def test_pascal3d_loader_against_the_hand_checked_car():
    car = load_cad_keypoints(DATA / "pascal3d_car_two.json")["car"]
    assert list(car) == ["01", "03"]
    np.testing.assert_allclose(car["01"]["left_back_trunk"][:2], [0.1272, 0.4043], atol=5e-5)
    # PASCAL3D+'s mirrored rear naming is kept as it is.
    assert "upper_left_rearwindow" in car["01"] and "left_back_trunk" in car["03"]


def test_a_class_model_recovers_a_planted_basis_and_drops_keypoints_some_models_lack(rng):
    mean = rng.normal(size=(7, 3))
    mode = rng.normal(size=(7, 3))
    names = [f"k{i}" for i in range(7)]
    models = {
        f"m{a}": {n: mean[j] + c * mode[j] for j, n in enumerate(names)}
        for a, c in enumerate(np.linspace(-1, 1, 9))
    }
    del models["m3"]["k6"]  # one model lacks one keypoint: the class model drops it
    cm = build_class_model("toy", models, "planted", n_components=1)
    assert cm.keypoint_names == names[:6] and cm.model.num_components == 1
    # Each instance is normalised to unit spread first, so the planted line bends a little.
    assert cm.explained_variance[0] > 0.9 and len(cm.instances) == 9
    basis = cm.model.basis[0].ravel()
    truth = (mode[:6] - mode[:6].mean(0)).ravel()
    assert abs(basis @ truth) / (np.linalg.norm(basis) * np.linalg.norm(truth)) > 0.99
    # min_share: keypoints most models have, the models lacking them left out.
    cm = build_class_model("toy", models, "planted", min_share=0.8)
    assert cm.keypoint_names == names and "m3" not in cm.instances and len(cm.instances) == 8


def test_leave_one_out_fit_recovers_the_rotation_of_a_model_in_the_span(rng):
    """Noiseless projections of a held-out model that lies in the span of the others' basis."""
    mean = rng.normal(size=(8, 3)) * 30
    modes = rng.normal(size=(2, 8, 3)) * 5
    names = [f"k{i}" for i in range(8)]
    coeffs = rng.normal(size=(7, 2))
    models = {f"m{a}": dict(zip(names, mean + np.tensordot(c, modes, 1))) for a, c in enumerate(coeffs)}
    held_out = models.pop("m0")
    cm = build_class_model("toy", models, "planted", n_components=2)
    X = np.array([held_out[n] for n in cm.keypoint_names])
    R = sk.project_to_so3(rng.normal(size=(3, 3)))
    uv = (X @ R.T)[:, :2] * 3.0 + [320, 240]
    fit = sk.fit_weak_perspective(uv, cm.model, lam=0.0)
    assert sk.rotation_error_deg(fit.R, R) < 1e-3


def test_save_load_check_round_trip_and_malformed_files(tmp_path, rng):
    models = {f"m{a}": {f"k{j}": rng.normal(size=3) for j in range(5)} for a in range(4)}
    cm = build_class_model("toy", models, "random")
    path = save_class_models(tmp_path / "c.json", {"toy": cm}, {"none": "no keypoint in common"})
    back = load_class_models(path)["toy"]
    np.testing.assert_array_equal(back.model.mean, cm.model.mean)
    np.testing.assert_array_equal(back.model.basis, cm.model.basis)
    np.testing.assert_array_equal(back.explained_variance, cm.explained_variance)
    assert back.instances == cm.instances and back.keypoint_names == cm.keypoint_names
    with pytest.raises(DatasetError, match="no model: no keypoint in common"):
        sk.load_class_model("none", path)
    raw = json.loads(path.read_text())
    raw["classes"]["toy"]["mean"][0][0] = float("nan")
    with pytest.raises(DatasetError, match="malformed"):
        check_class_models(json.loads(json.dumps(raw)))
    with pytest.raises(DatasetError, match="not a semkp-class-models"):
        check_class_models({"classes": {}})


def test_bundled_class_models_cover_the_pascal3d_classes_and_keypointnet_chairs():
    models = sk.load_class_models()
    pascal = {
        "aeroplane",
        "bicycle",
        "boat",
        "bottle",
        "bus",
        "car",
        "chair",
        "motorbike",
        "sofa",
        "train",
        "tvmonitor",
    }
    assert set(models) == pascal | {"keypointnet_chair"}
    counts = {"aeroplane": 8, "bicycle": 11, "boat": 4, "bottle": 9, "bus": 12, "car": 10, "chair": 6,
              "motorbike": 10, "sofa": 10, "train": 6, "tvmonitor": 4}  # fmt: skip
    for name, n in counts.items():
        assert models[name].model.num_keypoints == n, name
        assert models[name].explained_variance.sum() >= 0.95 - 1e-9
    assert len(models["keypointnet_chair"].instances) == 920
    with pytest.raises(DatasetError, match="diningtable.*share no keypoint"):
        sk.load_class_model("diningtable")
    with pytest.raises(DatasetError, match="no class model 'cat'"):
        sk.load_class_model("cat")


def test_empty_intersections_and_bad_files_are_typed(tmp_path):
    with pytest.raises(DatasetError, match="share no keypoint"):
        common_keypoints({"a": {"x": np.zeros(3)}, "b": {"y": np.zeros(3)}})
    with pytest.raises(DatasetError, match="PCA needs 2"):
        build_class_model("one", {"a": {f"k{i}": np.ones(3) * i for i in range(5)}}, "x")
    (tmp_path / "k.json").write_text(
        json.dumps([{"model_id": "a", "keypoints": [{"xyz": [1, 2], "semantic_id": 0}]}])
    )
    with pytest.raises(DatasetError, match="semantic_id and xyz"):
        load_keypointnet(tmp_path / "k.json")
    with pytest.raises(DatasetError, match="no such KeypointNet"):
        load_keypointnet(tmp_path / "missing.json")
