"""Bodies of revolution: found from the geometry, labelled as the image shows them, scored by the
axis (semkp_rs.class_symmetry), through the renders, the class models and the estimator."""

from __future__ import annotations

import json

import numpy as np
import pytest
from cad_fixture import CAN_SIZES, can, cuboid, wedge, write_cad_fixture

import semkp_rs as sk
from semkp_rs._core import rotation_error_deg
from semkp_rs.class_models import build_bundled, load_class_models, save_class_models
from semkp_rs.class_symmetry import (
    REVOLUTION_TOLERANCE,
    axis_centre,
    class_is_revolution,
    is_revolution,
    revolution_asymmetry,
    revolution_rotation_error_deg,
    turn_about_axis,
    viewer_relative_keypoints,
)
from semkp_rs.mesh import Mesh
from semkp_rs.viewpoints import viewpoint_rotation


def _mesh(made) -> Mesh:
    verts, faces, _ = made
    return Mesh(verts, faces)


def test_the_geometry_tells_a_body_of_revolution():
    cylinder = _mesh(can((0.3, 1.0)))
    assert revolution_asymmetry(cylinder.vertices, cylinder.faces) < REVOLUTION_TOLERANCE
    assert is_revolution(cylinder)
    # A square footprint is 4-fold symmetric, not a body of revolution: a 37° turn shows it.
    for other in (cuboid((1.0, 1.0, 2.0)), cuboid((0.8, 0.5, 0.4)), wedge((0.6, 0.8, 0.5))):
        m = _mesh(other)
        assert revolution_asymmetry(m.vertices, m.faces) > 1.5 * REVOLUTION_TOLERANCE
        assert not is_revolution(m)
    # Off the origin, the axis is found where the model stands.
    shifted = Mesh(cylinder.vertices + [2.0, -1.0, 0.5], cylinder.faces)
    assert is_revolution(shifted)
    cans = [_mesh(can(s)) for s in CAN_SIZES]
    boxes = [_mesh(cuboid(s)) for s in ((0.8, 0.5, 0.4), (1.0, 0.45, 0.5), (0.7, 0.6, 0.35))]
    assert class_is_revolution(cans) and not class_is_revolution(boxes)
    assert class_is_revolution(cans[:3] + boxes[:1]) and not class_is_revolution(cans[:2] + boxes[:2])
    assert not class_is_revolution([])


def _project(X, R, t, K):
    cam = X @ R.T + t
    uv = cam @ K.T
    return uv[:, :2] / uv[:, 2:]


def test_viewer_relative_labels_are_a_function_of_the_image():
    """Seen from any azimuth at one elevation, the turned keypoints project to the same pixels
    (the image is the same), the front keypoints nearest the camera, left on the image's left."""
    _, _, names = can((0.3, 1.0))
    X = np.stack(list(names.values()))
    order = list(names)
    K = np.array([[200.0, 0, 64], [0, 200.0, 64], [0, 0, 1]])
    t = np.array([0.0, 0.0, 4.0])
    seen = []
    for azimuth in (0.0, 37.0, 90.0, 181.0, 300.0):
        R = viewpoint_rotation(azimuth, 20.0, 5.0)
        turned = viewer_relative_keypoints(X, R, t, axis_centre(can((0.3, 1.0))[0]))
        uv = _project(turned, R, t, K)
        seen.append(uv)
        depth = (turned @ R.T + t)[:, 2]
        assert depth[order.index("top_front")] < min(
            depth[order.index("top_left")], depth[order.index("top_right")]
        )
        assert (
            uv[order.index("top_left"), 0] < uv[order.index("top_front"), 0] < uv[order.index("top_right"), 0]
        )
        # Turned about the axis only: heights and distances to the axis are kept.
        np.testing.assert_allclose(turned[:, 2], X[:, 2])
        np.testing.assert_allclose(np.linalg.norm(turned[:, :2], axis=1), np.linalg.norm(X[:, :2], axis=1))
    for uv in seen[1:]:
        np.testing.assert_allclose(uv, seen[0], atol=1e-9)
    # From straight above the axis every turn looks alike: the keypoints are kept as they are.
    above = viewpoint_rotation(0.0, 90.0)
    np.testing.assert_array_equal(viewer_relative_keypoints(X, above, t, [0.0, 0.0]), X)
    # The axis of a shifted can is where it stands, not the keypoints' mean (no back keypoint).
    verts = can((0.3, 1.0))[0] + [1.0, 2.0, 0.0]
    np.testing.assert_allclose(axis_centre(verts), [1.0, 2.0], atol=1e-12)


def test_the_axis_error_is_the_least_error_over_the_turns():
    rng = np.random.default_rng(3)
    for _ in range(20):
        R_gt = viewpoint_rotation(*rng.uniform([0, -10, -15], [360, 40, 15]))
        R_est = viewpoint_rotation(*rng.uniform([0, -10, -15], [360, 40, 15]))
        # The turns of the ground truth about the model's vertical axis, sampled finely.
        turns = [
            R_gt @ turn_about_axis(np.eye(3), np.radians(a), [0.0, 0.0]).T for a in np.arange(0, 360, 0.25)
        ]
        least = min(rotation_error_deg(R_est, T) for T in turns)
        assert revolution_rotation_error_deg(R_est, R_gt) == pytest.approx(least, abs=0.2)
        assert revolution_rotation_error_deg(R_est, R_gt) <= rotation_error_deg(R_est, R_gt) + 1e-9


@pytest.fixture(scope="module")
def cans(tmp_path_factory):
    pytest.importorskip("moderngl")
    from semkp_rs.render.class_renders import ClassRenderConfig, write_class_renders

    cad = write_cad_fixture(tmp_path_factory.mktemp("cad"), with_can=True)
    cfg = ClassRenderConfig(size=96, occluder_prob=0.0)
    try:
        rs = write_class_renders(
            tmp_path_factory.mktemp("r") / "set", cad, 4, cfg, ["box", "can"], "all", progress=False
        )
    except sk.RenderError as e:
        pytest.skip(f"no headless OpenGL here: {e}")
    return cad, rs


def test_renders_know_their_bodies_of_revolution(cans):
    from semkp_rs.training.class_loop import class_model_info
    from semkp_rs.training.configs import ClassTrainConfig
    from semkp_rs.training.data import ClassCropSampler

    _, rs = cans
    assert rs.is_revolution("can") and not rs.is_revolution("box")
    raw = json.loads((rs.root / "class_renders.json").read_text())
    assert raw["classes"]["can"]["revolution"] is True and raw["classes"]["box"]["revolution"] is False
    names = rs.keypoint_names("can")
    for r in rs.of_class("can"):
        assert r.shape_scale[0] == r.shape_scale[1]  # stretched alike in x and y: still a body of revolution
        assert rs.image_azimuth(r) is None
        labels = rs.image_keypoints(r)
        assert (
            labels[names.index("top_left"), 0]
            < labels[names.index("top_front"), 0]
            < labels[names.index("top_right"), 0]
        )
        # The labels are the turned keypoints' projections, on the rendered can.
        X = viewer_relative_keypoints(rs.render_keypoints_3d(r), r.R, r.t, [0.0, 0.0])  # the cans stand on z
        np.testing.assert_allclose(labels, _project(X, r.R, r.t, r.K), atol=1e-9)
        x, y, w, h = r.box
        assert np.all((labels >= [x - 2, y - 2]) & (labels <= [x + w + 2, y + h + 2]))
    for r in rs.of_class("box"):
        np.testing.assert_array_equal(rs.image_keypoints(r), r.keypoints_2d)
        assert rs.image_azimuth(r) == r.viewpoint[0]
    cfg = ClassTrainConfig(
        renders=str(rs.root), out="unused", arch="hourglass", width=16, stacks=1, input_size=64
    )
    sampler = ClassCropSampler([(rs, r) for r in rs.renders], class_model_info([rs], cfg))
    for k, r in enumerate(rs.renders):
        np.testing.assert_array_equal(sampler.labels[k], rs.image_keypoints(r))


def test_class_models_and_the_estimator_carry_the_symmetry(cans, tmp_path):
    cad, rs = cans
    models, left_out = build_bundled(cad, None)
    assert models["can"].revolution and not models["box"].revolution and not models["wedge"].revolution
    path = save_class_models(tmp_path / "models.json", models, left_out)
    again = load_class_models(path)
    assert again["can"].revolution and not again["box"].revolution
    raw = json.loads(path.read_text())
    raw["classes"]["can"]["revolution"] = "yes"
    path.write_text(json.dumps(raw))
    with pytest.raises(sk.DatasetError, match="revolution must be true or false"):
        load_class_models(path)
    del raw["classes"]["can"]["revolution"]  # a file from before: not one
    path.write_text(json.dumps(raw))
    assert not load_class_models(path)["can"].revolution
