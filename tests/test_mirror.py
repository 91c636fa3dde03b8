"""Mirror pairs from geometry, the flip augmentation that uses them, and the swap metric."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from semkp_rs.mirror import check_pairs, mirror_pairs

DATA = Path(__file__).parent / "data" / "pascal3d_renders"


def _fixture_renders():
    import json

    from semkp_rs.render.class_renders import check_class_renders

    raw = json.loads((DATA / "class_renders.json").read_text())
    return check_class_renders(raw, DATA, check_files=False)  # its meshes are not shipped


def _symmetric_class(rng, n_models=5):
    """A class of 'cars': 2 pairs mirrored in x, named like PASCAL3D+ (the second pair's names
    mirrored), and one keypoint on the symmetry plane. Rows: L wheel, R wheel, 'left' trunk (at +x),
    'right' trunk (at −x), roof centre."""
    models = []
    for _ in range(n_models):
        w, length, h = rng.uniform(0.8, 1.2, size=3)
        models.append(np.array([[-w, -length, 0], [w, -length, 0], [w, length, h], [-w, length, h],
                                [0, 0, 1.5 * h]]) + rng.normal(0, 0.01, (5, 3)) + [0.3, 0, 0])  # fmt: skip
    return models


def test_pairs_come_from_geometry_not_names_and_leave_plane_points_alone():
    models = _symmetric_class(np.random.default_rng(0))
    pairs = mirror_pairs(models)
    assert pairs.tolist() == [1, 0, 3, 2, 4]
    assert np.array_equal(pairs[pairs], np.arange(5)) and check_pairs(pairs, 5) is not None


def test_missing_keypoints_and_an_asymmetric_model_do_not_invent_pairs():
    rng = np.random.default_rng(1)
    models = _symmetric_class(rng)
    models[0][2] = np.nan  # one model lacks a keypoint: the others still decide
    assert mirror_pairs(models).tolist() == [1, 0, 3, 2, 4]
    skewed = [rng.normal(size=(6, 3)) for _ in range(4)]  # no lateral symmetry
    pairs = mirror_pairs(skewed)
    assert np.array_equal(pairs[pairs], np.arange(6))  # whatever it finds is self-inverse
    with pytest.raises(ValueError):
        mirror_pairs([np.zeros((3, 2))])
    for bad in ([1, 0, 0], [1, 2, 0], [0.0, 1.0, 2.0]):
        with pytest.raises(ValueError):
            check_pairs(np.array(bad), 3)


def test_pascal3d_car_pairs_follow_the_wheels_not_the_mirrored_rear_names():
    from semkp_rs.mirror import class_mirror_pairs

    rs = _fixture_renders()
    pairs = class_mirror_pairs([rs])
    names = rs.keypoint_names("car")
    by = {n: names[pairs["car"][i]] for i, n in enumerate(names)}
    assert by["left_front_wheel"] == "right_front_wheel" and by["left_back_trunk"] == "right_back_trunk"
    x = {n: np.nanmean([m[i, 0] for m in rs.classes["car"]["models"].values()]) for i, n in enumerate(names)}
    # The geometric partner lies on the other side: the names alone would pair the wrong ones.
    assert np.sign(x["left_back_trunk"]) == -np.sign(x["left_back_wheel"])
    assert np.sign(x["left_back_trunk"]) == -np.sign(x[by["left_back_trunk"]])
    aeroplane = rs.keypoint_names("aeroplane")
    unpaired = {aeroplane[i] for i, k in enumerate(pairs["aeroplane"]) if k == i}
    assert {"noselanding", "tail"} <= unpaired


def test_the_flip_mirrors_the_crop_and_swaps_the_paired_channels_only():
    pytest.importorskip("torch")
    from dataclasses import replace

    from semkp_rs.mirror import class_mirror_pairs
    from semkp_rs.training.class_loop import ClassTrainConfig, class_model_info
    from semkp_rs.training.data import Augmentation, ClassCropSampler

    rs = _fixture_renders()
    info = class_model_info([rs], ClassTrainConfig(renders=str(DATA), out="unused"))
    pairs = class_mirror_pairs([rs])
    sampler = ClassCropSampler([(rs, r) for r in rs.renders], info, pairs)
    plain, flipped = Augmentation.none(), replace(Augmentation.none(), flip_prob=1.0)
    checked = 0
    for i, r in enumerate(sampler.renders):
        ch = info.object(next(o.id for o in info.objects if o.name == r.cls))
        crop, targets, kp, az = sampler.sample(i, plain, np.random.default_rng(0))
        crop_f, targets_f, kp_f, az_f = sampler.sample(i, flipped, np.random.default_rng(0))
        assert np.array_equal(crop_f, crop[:, ::-1])
        p = pairs[r.cls]
        own = targets[ch.start : ch.stop]
        assert np.allclose(targets_f[ch.start : ch.stop], own[p][:, :, ::-1], atol=1e-6)
        assert np.allclose(kp_f[:, 1], kp[p, 1]) and np.allclose(kp_f[:, 0], info.heatmap_size - kp[p, 0])
        if rs.image_azimuth(r) is None:  # a body of revolution (the bottle): no azimuth to teach
            assert np.isnan(az) and np.isnan(az_f)
        else:
            assert az == pytest.approx(r.viewpoint[0])
            assert az_f == pytest.approx((-r.viewpoint[0]) % 360.0)
        checked += int((p != np.arange(len(p))).any())
    assert checked >= 10  # most classes have pairs
    # Without pairs (an LM-O object, an unknown class) nothing is flipped.
    bare = ClassCropSampler([(rs, r) for r in rs.renders[:1]], info)
    a = bare.sample(0, plain, np.random.default_rng(0))[0]
    assert np.array_equal(bare.sample(0, flipped, np.random.default_rng(0))[0], a)


def test_on_another_keypoint_counts_swaps_not_plain_misses():
    pytest.importorskip("torch")
    from semkp_rs.training.loop import on_another_keypoint

    truth = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    pred = np.array([[10.2, 0.1], [10.0, 0.5], [30.0, 30.0]])  # a swap, a hit, a plain miss
    assert on_another_keypoint(pred, truth, radius=1.0).tolist() == [True, False, False]


def test_a_class_without_mirror_pairs_is_never_flipped():
    from types import SimpleNamespace

    from semkp_rs.mirror import class_mirror_pairs

    rng = np.random.default_rng(3)
    lopsided = {f"{i:02d}": rng.normal(size=(5, 3)) + [[3, 0, 0]] * 5 for i in range(4)}
    cars = {f"{i:02d}": m for i, m in enumerate(_symmetric_class(rng))}
    rs = SimpleNamespace(classes={"blob": {"models": lopsided}, "car": {"models": cars}})
    pairs = class_mirror_pairs([rs])
    assert "blob" not in pairs and pairs["car"].tolist() == [1, 0, 3, 2, 4]


def test_the_mirrored_viewpoint_is_the_view_the_flipped_image_shows():
    """For each class with mirror pairs: the flipped projection of the model's keypoints is the
    projection at the mirrored viewpoint with the partners exchanged (the azimuth label of a
    flipped crop is its true azimuth)."""
    from semkp_rs.mirror import class_mirror_pairs
    from semkp_rs.viewpoints import mirrored_viewpoint, viewpoint_rotation

    rs = _fixture_renders()
    pairs = class_mirror_pairs([rs])
    rng = np.random.default_rng(3)
    checked = 0
    for cls, p in pairs.items():
        for X in rs.classes[cls]["models"].values():
            X = np.asarray(X, dtype=np.float64)
            X = X - X.mean(axis=0)
            mirrored = X * [-1.0, 1.0, 1.0]
            # Only models whose mirror image is (nearly) themselves: the pairs map them onto it.
            if np.abs(mirrored[p] - X).max() > 0.05 * np.abs(X).max():
                continue
            view = (rng.uniform(0, 360), rng.uniform(-10, 40), rng.uniform(-15, 15))
            uv = (viewpoint_rotation(*view) @ X.T).T[:, :2]
            uv_flipped = uv * [-1.0, 1.0]
            uv_mirror_view = (viewpoint_rotation(*mirrored_viewpoint(*view)) @ X[p].T).T[:, :2]
            assert np.allclose(uv_flipped, uv_mirror_view, atol=0.05 * np.abs(X).max())
            checked += 1
    assert checked >= 5
