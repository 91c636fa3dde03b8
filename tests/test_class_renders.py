"""Class renders: viewpoint conventions, the held-out rule, annotations checked against geometry
(projections, boxes, self-occlusion of convex solids), the file's paired save / load / check."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from cad_fixture import write_cad_fixture

import semkp_rs as sk
from semkp_rs.render.class_renders import (
    ClassRenderConfig,
    load_class_renders,
    split_models,
    viewpoint_of,
    viewpoint_rotation,
    write_class_renders,
)


def test_viewpoint_convention():
    R = viewpoint_rotation(0.0, 0.0, 0.0)
    # Azimuth 0 looks at the front (−y faces the camera), +x to the right, +z up in the image.
    np.testing.assert_allclose(R @ [0, -1, 0], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(R @ [1, 0, 0], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(R @ [0, 0, 1], [0, -1, 0], atol=1e-12)
    # Azimuth 90: the camera sees the +x side; elevation 30: it looks down on the model.
    np.testing.assert_allclose(viewpoint_rotation(90.0, 0.0) @ [1, 0, 0], [0, 0, -1], atol=1e-12)
    down = viewpoint_rotation(0.0, 30.0) @ [0, 0, 1]
    assert down[2] < 0 and down[1] < 0  # the top faces the camera and points up in the image
    rng = np.random.default_rng(0)
    for _ in range(200):
        view = (rng.uniform(0, 360), rng.uniform(-80, 80), rng.uniform(-170, 170))
        R = viewpoint_rotation(*view)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        a, e, th = viewpoint_of(R)
        assert min(abs(a - view[0]), 360 - abs(a - view[0])) < 1e-7
        assert e == pytest.approx(view[1], abs=1e-7) and th == pytest.approx(view[2], abs=1e-7)


def test_split_models_holds_out_every_fourth():
    for n, held in ((4, ["04"]), (5, ["04"]), (7, ["04"]), (8, ["04", "08"]), (10, ["04", "08"])):
        names = [f"{i + 1:02d}" for i in range(n)][::-1]  # any order in, name order out
        train, test = split_models(names)
        assert test == held
        assert sorted(train + test) == sorted(names) and len(train) >= 3


@pytest.fixture(scope="module")
def cad(tmp_path_factory):
    return write_cad_fixture(tmp_path_factory.mktemp("cad"))


@pytest.fixture(scope="module")
def renders(cad, tmp_path_factory):
    pytest.importorskip("moderngl")
    out = tmp_path_factory.mktemp("renders") / "set"
    # Not bent along the modes: the self-occlusion check needs the boxes convex and axis-aligned.
    cfg = ClassRenderConfig(size=96, occluder_prob=0.0, shape_modes=0.0)
    try:
        return write_class_renders(out, cad, per_model=6, cfg=cfg, split="all", progress=False)
    except sk.RenderError as e:
        pytest.skip(f"no headless OpenGL here: {e}")


def test_annotations_match_the_geometry(renders, cad):
    rs = renders
    assert sorted(rs.classes) == ["box", "wedge"]
    assert len(rs.renders) == 6 * 8
    cfg = rs.config
    inside = 0
    for r in rs.renders:
        kp3 = rs.render_keypoints_3d(r)  # the model's keypoints, stretched as it was rendered
        assert r.keypoints_3d is None  # not bent in this set
        np.testing.assert_allclose(kp3, rs.keypoints_3d(r.cls, r.model) * r.shape_scale)
        assert np.all((r.shape_scale >= 0.8 - 1e-12) & (r.shape_scale <= 1.25 + 1e-12))
        cam = kp3 @ r.R.T + r.t
        uv = cam @ r.K.T
        np.testing.assert_allclose(r.keypoints_2d, uv[:, :2] / uv[:, 2:], atol=1e-9)
        a, e, th = r.viewpoint
        assert cfg["elevation_deg"][0] <= e <= cfg["elevation_deg"][1]
        assert abs(th) <= 15.0
        np.testing.assert_allclose(viewpoint_rotation(*r.viewpoint), r.R, atol=1e-12)
        # The box is the rendered silhouette, whose extreme points are corners of these convex
        # solids: their span gives it within the ~2 px a sharp apex loses to pixel sampling.
        x, y, w, h = r.box
        lo, hi = r.keypoints_2d.min(0), r.keypoints_2d.max(0)
        if lo.min() >= 0 and hi.max() <= 96:  # an object the centre jitter pushed over the edge is cut
            np.testing.assert_allclose(lo, [x, y], atol=2.0)
            np.testing.assert_allclose(hi, [x + w + 1, y + h + 1], atol=2.0)
            inside += 1
        span = np.ptp(r.keypoints_2d, axis=0).max()
        assert cfg["fill"][0] * 96 - 1.5 <= span <= cfg["fill"][1] * 96 + 1.5
        assert r.visib_fract == 1.0  # no occluders in this set
        image = rs.load_rgb(r)
        assert image.shape == (96, 96, 3)
    assert inside >= 0.9 * len(rs.renders)
    assert np.ptp(np.array([r.shape_scale for r in rs.renders]), axis=0).min() > 0.2  # every axis stretched


def test_self_occlusion_of_convex_boxes(renders):
    """A cuboid's corner is hidden exactly when its three faces all face away from the camera."""
    checked = 0
    for r in renders.of_class("box"):
        C = -r.R.T @ r.t  # camera centre in the (stretched) model's coordinates
        names = renders.keypoint_names("box")
        for name, p, hidden in zip(names, renders.render_keypoints_3d(r), r.self_occluded):
            # The corner's faces, one per axis on the side it lies on: front-facing when the camera
            # is beyond the face's plane; the cosine of the view to the outward normal.
            cos = [np.sign(p[k]) * (C[k] - p[k]) / np.linalg.norm(C - p) for k in range(3)]
            if min(abs(c) for c in cos) < 0.1:
                continue  # a grazing face: either answer is right within the depth tolerance
            assert hidden == (not any(c > 0 for c in cos)), (r.index, name)
            checked += 1
    assert checked > 100


def test_save_load_check_round_trip(renders, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(renders.root, copy)
    again = load_class_renders(copy)
    assert len(again.renders) == len(renders.renders)
    np.testing.assert_array_equal(again.renders[5].R, renders.renders[5].R)
    index = copy / "class_renders.json"
    raw = json.loads(index.read_text())
    raw["renders"][3]["keypoints_2d"] = raw["renders"][3]["keypoints_2d"][:-1]
    index.write_text(json.dumps(raw))
    with pytest.raises(sk.DatasetError, match="render 3: keypoints_2d"):
        load_class_renders(copy)
    raw["renders"][3]["keypoints_2d"] = [[0.0, 0.0]] * 8
    raw["renders"][3]["cls"] = "sofa"
    index.write_text(json.dumps(raw))
    with pytest.raises(sk.DatasetError, match="unknown class/model sofa"):
        load_class_renders(copy)
    raw["renders"][3]["cls"] = "box"
    index.write_text(json.dumps(raw))
    (copy / raw["renders"][0]["image"]).unlink()
    with pytest.raises(sk.DatasetError, match="is missing"):
        load_class_renders(copy)
    with pytest.raises(sk.DatasetError, match="no class_renders.json"):
        load_class_renders(tmp_path)
    index.write_text("{")
    with pytest.raises(sk.DatasetError, match="not readable JSON"):
        load_class_renders(copy)


def test_bad_requests_are_typed_errors(cad, tmp_path):
    with pytest.raises(sk.DatasetError, match="no CAD models of class"):
        write_class_renders(tmp_path / "a", cad, 1, classes=["sofa"], progress=False)
    with pytest.raises(sk.RenderError, match="split must be"):
        write_class_renders(tmp_path / "b", cad, 1, split="val", progress=False)
    with pytest.raises(sk.RenderError, match="elevation_deg"):
        write_class_renders(
            tmp_path / "c", cad, 1, ClassRenderConfig(elevation_deg=(40, -10)), progress=False
        )
    with pytest.raises(sk.RenderError, match="per_model"):
        write_class_renders(tmp_path / "d", cad, 0, progress=False)
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("")
    with pytest.raises(sk.RenderError, match="not an empty folder"):
        write_class_renders(tmp_path / "full", cad, 1, progress=False)
    with pytest.raises(sk.DatasetError, match="no such PASCAL3D"):
        write_class_renders(tmp_path / "e", tmp_path / "nowhere", 1, progress=False)


def test_held_out_split_renders_only_held_out_models(cad, tmp_path):
    pytest.importorskip("moderngl")
    try:
        rs = write_class_renders(
            tmp_path / "t", cad, 2, ClassRenderConfig(size=64), split="test", progress=False
        )
    except sk.RenderError as e:
        pytest.skip(f"no headless OpenGL here: {e}")
    assert {(r.cls, r.model) for r in rs.renders} == {("box", "04"), ("wedge", "04")}
    assert sorted(p.name for p in (rs.root / "meshes" / "box").iterdir()) == ["04.off"]


def test_models_bent_along_their_class_modes_keep_exact_labels(cad, tmp_path):
    """A thin-plate spline takes the keypoints exactly where the class's PCA modes move them (an
    affine map it reproduces everywhere); the rendered keypoints are the bent model's."""
    from semkp_rs.render.class_renders import class_modes, thin_plate_warp

    rng = np.random.default_rng(0)
    src = rng.normal(size=(8, 3))
    A, b = np.eye(3) + 0.2 * rng.normal(size=(3, 3)), rng.normal(size=3)
    pts = rng.normal(size=(50, 3))
    np.testing.assert_allclose(thin_plate_warp(src, src @ A.T + b, pts), pts @ A.T + b, atol=1e-9)
    dst = src + 0.1 * rng.normal(size=src.shape)
    np.testing.assert_allclose(thin_plate_warp(src, dst, src), dst, atol=1e-9)
    pytest.importorskip("moderngl")
    cfg = ClassRenderConfig(size=96, occluder_prob=0.0, shape_modes=1.0, shape_scale=(1.0, 1.0))
    try:
        rs = write_class_renders(tmp_path / "bent", cad, per_model=4, cfg=cfg, split="all", progress=False)
    except sk.RenderError as e:
        pytest.skip(f"no headless OpenGL here: {e}")
    bent = [r for r in rs.renders if r.keypoints_3d is not None]
    assert len(bent) == len(rs.renders)  # both fixture classes have modes
    moved = [np.abs(r.keypoints_3d - rs.keypoints_3d(r.cls, r.model)).max() for r in bent]
    assert min(moved) > 1e-3
    for r in bent:
        cam = rs.render_keypoints_3d(r) @ r.R.T + r.t
        uv = cam @ r.K.T
        np.testing.assert_allclose(r.keypoints_2d, uv[:, :2] / uv[:, 2:], atol=1e-9)
    models = {(c, m): rs.keypoints_3d(c, m) for c in rs.classes for m in rs.classes[c]["models"]}
    assert sorted(class_modes(models, revolution=["wedge"])) == ["box"]  # a body of revolution stays one
    with pytest.raises(sk.RenderError, match="shape_modes"):
        ClassRenderConfig(shape_modes=-1.0)
    with pytest.raises(sk.RenderError, match="shape_modes"):
        ClassRenderConfig(shape_modes=float("nan"))
