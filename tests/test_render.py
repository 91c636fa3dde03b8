"""Headless renderer and synthetic BOP datasets (the ``render`` extra: moderngl + EGL)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from semkp_rs.camera import project
from semkp_rs.datasets import BopDataset
from semkp_rs.errors import DatasetError, RenderError
from semkp_rs.mesh import Mesh, load_mesh

moderngl = pytest.importorskip("moderngl")

from semkp_rs.render import Renderer  # noqa: E402
from semkp_rs.render.synthesis import SynthesisConfig, write_dataset  # noqa: E402
from semkp_rs.synthetic import random_rotation  # noqa: E402

K = np.array([[500.0, 0.0, 160.0], [0.0, 480.0, 120.0], [0.0, 0.0, 1.0]])
W, H = 320, 240
SAMPLE = Path(__file__).resolve().parents[1] / "python" / "semkp_rs" / "assets" / "lmo_sample"


def cube(half: float = 20.0) -> Mesh:
    """An axis-aligned cube centred at the origin, faces wound counter-clockwise seen from outside."""
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * half
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = [(a, b, c) for a, b, c, d in quads] + [(a, c, d) for a, b, c, d in quads]
    return Mesh(v, np.array(faces, np.int64), np.full((8, 3), 0.8, np.float32))


@pytest.fixture(scope="module")
def renderer():
    try:
        r = Renderer(W, H)
    except RenderError as e:
        pytest.skip(f"no headless OpenGL here: {e}")
    r.add_mesh("cube", cube())
    yield r
    r.close()


def test_cube_face_on_matches_the_projection_exactly(renderer):
    t = np.array([3.0, -5.0, 400.0])
    out = renderer.render(K, [("cube", np.eye(3), t)])
    # The front face z = -20 projects to a rectangle; pixel i is covered when its centre i + ½ is inside.
    corners = project(np.array([[-20, -20, -20], [20, 20, -20]], float), np.eye(3), t, K)
    (u0, v0), (u1, v1) = corners
    cols = np.arange(W) + 0.5
    rows = np.arange(H) + 0.5
    expected = ((rows >= v0) & (rows < v1))[:, None] & ((cols >= u0) & (cols < u1))[None, :]
    assert np.array_equal(out.mask > 0, expected)
    # Depth is the front face's camera z, to well under a millimetre.
    assert np.abs(out.depth[expected] - (t[2] - 20.0)).max() < 1e-3
    assert out.depth[~expected].max() == 0.0 and out.rgb[expected].min() > 0


def test_visible_vertices_fall_in_the_mask_with_their_depth(renderer, rng):
    for _ in range(5):
        R = random_rotation(rng)
        t = np.array([*rng.uniform(-30, 30, size=2), rng.uniform(300, 500)])
        out = renderer.render(K, [("cube", R, t)])
        mesh = cube()
        uv = project(mesh.vertices, R, t, K)
        z = (mesh.vertices @ R.T + t)[:, 2]
        # A vertex is visible when it is not behind the cube's centre (convex body, 8 corners);
        # probe just inside the silhouette, towards the projected centre.
        centre = project(np.zeros((1, 3)), R, t, K)[0]
        probe = uv + 1.5 * (centre - uv) / np.linalg.norm(centre - uv, axis=1, keepdims=True)
        px = np.floor(probe).astype(int)
        assert np.all(out.mask[px[:, 1], px[:, 0]] == 1)
        front = z < t[2] - 1.0
        assert np.all(np.abs(out.depth[px[front, 1], px[front, 0]] - z[front]) < 2.0)


def test_one_pass_gives_occlusion_masks_and_depth(renderer):
    near = ("cube", np.eye(3), np.array([0.0, 0.0, 300.0]))
    far = ("cube", np.eye(3), np.array([15.0, 0.0, 400.0]))
    out = renderer.render(K, [far, near])
    alone = renderer.render(K, [far]).mask > 0
    visible = out.mask == 1
    assert visible.sum() < alone.sum() and np.all(alone[visible])
    assert np.all(out.mask[renderer.render(K, [near]).mask > 0] == 2)  # the near cube hides the far one


def test_renderer_matches_lmo_boxes_for_ground_truth_poses(renderer):
    ds = BopDataset(SAMPLE)
    r = Renderer(640, 480)
    try:
        diffs = []
        for inst in ds.instances:
            key = inst.obj_id
            r.add_mesh(key, load_mesh(SAMPLE / "models_eval" / f"obj_{key:06d}.ply"))
            full = r.render(inst.K, [(key, inst.R, inst.t)]).mask > 0
            ys, xs = np.nonzero(full)
            if xs.min() == 0 or ys.min() == 0 or xs.max() == 639 or ys.max() == 479:
                continue  # truncated at the border: BOP's box extends past the image
            box = np.array([xs.min(), ys.min(), xs.max() - xs.min(), ys.max() - ys.min()])
            diffs.append(np.abs(box - inst.bbox_obj).max())
    finally:
        r.close()
    # models_eval meshes are resampled, so allow a pixel; BOP's own box convention is w = max − min.
    assert len(diffs) >= 15 and np.median(diffs) <= 1 and max(diffs) <= 2


def test_bad_render_input_is_typed(renderer):
    with pytest.raises(RenderError, match="no mesh"):
        renderer.render(K, [("sphere", np.eye(3), np.array([0, 0, 300.0]))])
    with pytest.raises(RenderError, match="K is not a valid intrinsics"):
        renderer.render(np.eye(2), [])
    with pytest.raises(RenderError, match="finite"):
        renderer.render(K, [("cube", np.eye(3), np.array([0, np.nan, 300.0]))])
    with pytest.raises(RenderError, match="image width"):
        Renderer(0, 10)
    with pytest.raises(RenderError, match="8192"):
        Renderer(10, 100_000)


def test_missing_egl_says_what_to_install(monkeypatch):
    def fail(*args, **kwargs):
        raise Exception("eglGetDisplay failed")

    monkeypatch.setattr(moderngl, "create_standalone_context", fail)
    with pytest.raises(RenderError, match="apt-get install libegl1"):
        Renderer(8, 8)


# --- mesh files ---------------------------------------------------------------------------------


def test_mesh_formats_load_with_their_appearance(tmp_path):
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    (tmp_path / "quad.off").write_text(
        "OFF\n4 1 0\n" + "".join(f"{a} {b} {c}\n" for a, b, c in v) + "4 0 1 2 3\n"
    )
    off = load_mesh(tmp_path / "quad.off")
    assert np.allclose(off.vertices, v) and off.faces.tolist() == [[0, 1, 2], [0, 2, 3]]

    head = "ply\nformat {}\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
    head += "property uchar red\nproperty uchar green\nproperty uchar blue\nelement face 2\n"
    head += "property list uchar int vertex_indices\nend_header\n"
    colours = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 255]], np.uint8)
    body = "".join(f"{a} {b} {c} {r} {g} {bl}\n" for (a, b, c), (r, g, bl) in zip(v, colours))
    (tmp_path / "a.ply").write_text(head.format("ascii 1.0") + body + "3 0 1 2\n3 0 2 3\n")
    vert = np.zeros(4, [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")])
    for k, c in enumerate("xyz"):
        vert[c] = v[:, k]
    for k, c in enumerate("rgb"):
        vert[c] = colours[:, k]
    faces = np.array([(3, (0, 1, 2)), (3, (0, 2, 3))], [("n", "u1"), ("i", "<i4", 3)])
    binary_head = head.replace("red", "r").replace("green", "g").replace("blue", "b")
    (tmp_path / "b.ply").write_bytes(
        binary_head.format("binary_little_endian 1.0").encode() + vert.tobytes() + faces.tobytes()
    )
    for name in ("a.ply", "b.ply"):
        m = load_mesh(tmp_path / name)
        assert np.allclose(m.vertices, v) and m.faces.tolist() == [[0, 1, 2], [0, 2, 3]]
        assert np.allclose(m.colors, colours / 255.0)

    import cv2

    tex = np.zeros((4, 4, 3), np.uint8)
    tex[:, :, 1] = 200
    cv2.imwrite(str(tmp_path / "tex.png"), tex)
    (tmp_path / "q.mtl").write_text("newmtl m\nmap_Kd tex.png\n")
    obj = "mtllib q.mtl\n" + "".join(f"v {a} {b} {c}\n" for a, b, c in v)
    obj += "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf 1/1 2/2 3/3 4/4\n"
    (tmp_path / "q.obj").write_text(obj)
    m = load_mesh(tmp_path / "q.obj")
    assert m.texture is not None and m.texture[0, 0].tolist() == [0, 200, 0]
    assert m.uvs.shape == (4, 2) and len(m.faces) == 2


@pytest.mark.parametrize(
    "name, text, match",
    [
        ("x.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n1\n", "malformed"),
        ("x.ply", "not a ply", "not a PLY"),
        ("x.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n", "truncated"),
        ("x.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n", "refers to vertex"),
        ("x.stl", "solid", "unsupported"),
    ],
)
def test_malformed_meshes_raise_dataset_errors(tmp_path, name, text, match):
    (tmp_path / name).write_text(text)
    with pytest.raises(DatasetError, match=match):
        load_mesh(tmp_path / name)
    with pytest.raises(DatasetError, match="cannot read"):
        load_mesh(tmp_path / "missing.ply")


# --- synthetic datasets -------------------------------------------------------------------------


def _tiny_models(tmp_path: Path) -> tuple[Path, Path]:
    models = tmp_path / "models"
    models.mkdir()
    for oid, half in ((1, 20.0), (2, 30.0)):
        c = cube(half)
        (models / f"obj_{oid:06d}.off").write_text(
            f"OFF\n{len(c.vertices)} {len(c.faces)} 0\n"
            + "".join(f"{a} {b} {cc}\n" for a, b, cc in c.vertices)
            + "".join(f"3 {a} {b} {cc}\n" for a, b, cc in c.faces)
        )
    kp = {
        str(o): (np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]]) * h).tolist()
        for o, h in ((1, 20), (2, 30))
    }
    (tmp_path / "kpts3d.json").write_text(json.dumps({"cubes": kp}))
    return models, tmp_path / "kpts3d.json"


TINY = SynthesisConfig(width=160, height=120, K=[[150.0, 0, 80.0], [0, 150.0, 60.0], [0, 0, 1]],
                       depth_range=(250.0, 400.0), objects_per_frame=(2, 2))  # fmt: skip


def test_synthetic_dataset_is_bop_and_its_visibility_is_consistent(tmp_path):
    import cv2

    models, kp = _tiny_models(tmp_path)
    cfg = SynthesisConfig(**{**TINY.__dict__, "occluders": (2, 3), "cluster_prob": 1.0})
    out = write_dataset(tmp_path / "synth", models, kp, 6, cfg, progress=False, seed=3)
    ds = BopDataset(out, split="train")
    assert {i.obj_id for i in ds.instances} == {1, 2} and len(ds.instances) >= 6
    scene = out / "train" / "000000"
    gts = json.loads((scene / "scene_gt.json").read_text())
    infos = json.loads((scene / "scene_gt_info.json").read_text())
    alone = Renderer(160, 120)
    for oid in (1, 2):
        alone.add_mesh(oid, load_mesh(models / f"obj_{oid:06d}.off"))
    hidden = 0
    try:
        for im_key, objs in infos.items():
            masks = [cv2.imread(str(scene / "mask_visib" / f"{int(im_key):06d}_{k:06d}.png"), 0) > 0
                     for k in range(len(objs))]  # fmt: skip
            assert not np.any(masks[0] & masks[1])  # one visible object per pixel
            for k, info in enumerate(objs):
                gt = gts[im_key][k]
                R, t = np.array(gt["cam_R_m2c"]).reshape(3, 3), np.array(gt["cam_t_m2c"])
                full = alone.render(np.array(TINY.K), [(gt["obj_id"], R, t)]).mask > 0
                assert full.sum() == info["px_count_all"] and np.all(full[masks[k]])  # visible ⊆ silhouette
                assert masks[k].sum() == info["px_count_visib"]
                assert info["visib_fract"] == pytest.approx(
                    info["px_count_visib"] / max(1, info["px_count_all"])
                )
                hidden += info["px_count_all"] - info["px_count_visib"]
                ys, xs = np.nonzero(full)
                assert info["bbox_obj"] == [xs.min(), ys.min(), xs.max() - xs.min(), ys.max() - ys.min()]
    finally:
        alone.close()
    assert hidden > 0  # clustered objects and occluders do hide pixels
    # keypoints (cube corners) of objects inside the image project inside (or at) their object boxes
    inside = [i for i in ds.instances if i.bbox_obj[0] > 0 and i.bbox_obj[1] > 0
              and i.bbox_obj[0] + i.bbox_obj[2] < 159 and i.bbox_obj[1] + i.bbox_obj[3] < 119]  # fmt: skip
    assert inside
    for inst in inside:
        uv = ds.keypoints_2d(inst)
        x, y, w, h = inst.bbox_obj
        assert np.all(
            (uv[:, 0] > x - 2) & (uv[:, 0] < x + w + 2) & (uv[:, 1] > y - 2) & (uv[:, 1] < y + h + 2)
        )
    assert (out / "models" / "obj_000001.off").exists() and (out / "kpts3d.json").exists()
    with pytest.raises(RenderError, match="not an empty folder"):
        write_dataset(out, models, kp, 1, TINY, progress=False)


def test_synthetic_dataset_is_deterministic_per_seed(tmp_path):
    import cv2

    models, kp = _tiny_models(tmp_path)
    a = write_dataset(tmp_path / "a", models, kp, 12, TINY, progress=False, seed=1)
    b = write_dataset(tmp_path / "b", models, kp, 12, TINY, progress=False, seed=1, workers=2)
    c = write_dataset(tmp_path / "c", models, kp, 12, TINY, progress=False, seed=2)
    gt = [json.loads((d / "train" / "000000" / "scene_gt.json").read_text()) for d in (a, b, c)]
    assert gt[0] == gt[1] and gt[0] != gt[2]
    for k in range(12):
        ia = cv2.imread(str(a / "train" / "000000" / "rgb" / f"{k:06d}.jpg"))
        ib = cv2.imread(str(b / "train" / "000000" / "rgb" / f"{k:06d}.jpg"))
        assert np.array_equal(ia, ib)


def test_upper_views_and_real_backgrounds_with_a_subset_of_objects(tmp_path):
    models, kp = _tiny_models(tmp_path)
    real = write_dataset(tmp_path / "real", models, kp, 4, TINY, progress=False, seed=5)
    cfg = SynthesisConfig(**{**TINY.__dict__, "views": "upper", "elevation_deg": (20.0, 50.0),
                             "real_background_prob": 1.0, "background_photo_prob": 0.0})  # fmt: skip
    # Object 1 only, on frames whose objects 1 and 2 are painted over.
    out = write_dataset(
        tmp_path / "up", models, kp, 4, cfg, real_dataset=real, object_ids=[1], progress=False
    )
    for objs in json.loads((out / "train" / "000000" / "scene_gt.json").read_text()).values():
        for g in objs:
            R, t = np.array(g["cam_R_m2c"]).reshape(3, 3), np.array(g["cam_t_m2c"])
            to_camera = -R.T @ t / np.linalg.norm(t)
            assert g["obj_id"] == 1 and 20.0 - 1e-6 <= np.degrees(np.arcsin(to_camera[2])) <= 50.0 + 1e-6


def test_back_faces_and_metre_units_render(renderer):
    flipped = cube()
    flipped = Mesh(flipped.vertices, flipped.faces[:, ::-1].copy(), flipped.colors)
    renderer.add_mesh("flipped", flipped)
    t = np.array([3.0, -5.0, 400.0])
    a = renderer.render(K, [("cube", np.eye(3), t)])
    b = renderer.render(K, [("flipped", np.eye(3), t)])
    assert np.array_equal(a.mask > 0, b.mask > 0) and np.allclose(a.depth, b.depth)
    small = Renderer(W, H, near=0.01, far=10.0)  # a mesh in metres
    try:
        c = cube()
        small.add_mesh("m", Mesh(c.vertices / 1000.0, c.faces, c.colors))
        m = small.render(K, [("m", np.eye(3), t / 1000.0)])
        assert np.array_equal(m.mask > 0, a.mask > 0) and np.abs(m.depth[m.mask > 0] - 0.38).max() < 1e-6
    finally:
        small.close()


def test_synthesis_bad_input_is_typed(tmp_path):
    models, kp = _tiny_models(tmp_path)
    with pytest.raises(DatasetError, match="no keypoints"):
        write_dataset(tmp_path / "o", models, kp, 1, TINY, object_ids=[7], progress=False)
    with pytest.raises(DatasetError, match="does not exist"):
        write_dataset(tmp_path / "o", tmp_path / "nowhere", kp, 1, TINY, progress=False)
    (models / "obj_000002.off").write_text("OFF\n3 1 0\n0 0 0\n")
    with pytest.raises(DatasetError, match="truncated"):
        write_dataset(tmp_path / "o", models, kp, 1, TINY, progress=False)
    with pytest.raises(RenderError, match="frames"):
        write_dataset(tmp_path / "o", models, kp, 0, TINY, progress=False)
    # With worker processes a bad mesh is reported once, before any frame, not retried forever.
    with pytest.raises(DatasetError, match="truncated"):
        write_dataset(tmp_path / "o2", models, kp, 4, TINY, progress=False, workers=2)
    with pytest.raises(RenderError, match="K is not a valid intrinsics"):
        write_dataset(tmp_path / "o3", models, kp, 1, SynthesisConfig(K=[[0, 0, 1], [0, 0, 1], [0, 0, 1]]))


# --- the custom-object recipe, end to end: render → train → export → predict -------------------


def test_render_train_export_predict_round_trip(tmp_path, bop_fixture, capsys):
    pytest.importorskip("torch")
    pytest.importorskip("onnx")
    from semkp_rs.cli import main

    models, kp = _tiny_models(tmp_path)
    synth = tmp_path / "synth"
    render_args = ["render", "--models", str(models), "--keypoints", str(kp), "--frames", "6",
                   "--workers", "1", "--K", "150,150,80,60", "--size", "160x120", "--depth", "250:400",
                   "--out"]  # fmt: skip
    assert main([*render_args, str(synth)]) == 0
    assert main([*render_args, str(tmp_path / "synth2"), "--seed", "1"]) == 0
    run = tmp_path / "run"
    train_args = ["train", "--input-size", "32", "--width", "16", "--batch-size", "4", "--val-every", "3",
                  "--threads", "1"]  # fmt: skip
    assert main([*train_args, "--dataset", str(synth), "--out", str(run), "--steps", "3"]) == 0
    # Fine-tune on two datasets mixed 1:3, validating on the second's last image ids.
    tuned = tmp_path / "tuned"
    assert main([*train_args, "--dataset", str(synth), "--dataset", str(tmp_path / "synth2"), "--mix", "1,3",
                 "--val-dataset", str(tmp_path / "synth2"), "--init", str(run / "last.pt"),
                 "--out", str(tuned), "--steps", "3"]) == 0  # fmt: skip
    cfg = json.loads((tuned / "train_config.json").read_text())
    assert cfg["mix"] == [1.0, 3.0] and cfg["init"] == str(run / "last.pt")
    onnx_path = tmp_path / "cubes.onnx"
    assert main(["export", str(tuned / "last.pt"), str(onnx_path)]) == 0
    frame = synth / "train" / "000000" / "rgb" / "000000.jpg"
    inst = next(i for i in BopDataset(synth, split="train").instances if i.im_id == 0)
    box = ",".join(str(v) for v in inst.bbox_visib)
    capsys.readouterr()
    assert main(["predict", str(frame), "--box", box, "--object", str(inst.obj_id),
                 "--model", str(onnx_path), "--keypoints", str(kp), "--K", "150,150,80,60",
                 "--out", str(tmp_path / "pred"), "--json", "-"]) == 0  # fmt: skip
    record = json.loads(capsys.readouterr().out)["objects"][0]
    assert record["object"] == inst.obj_id and len(record["keypoints"]) == 4
    assert np.allclose(np.asarray(record["R"]) @ np.asarray(record["R"]).T, np.eye(3), atol=1e-6)
    # A dataset whose objects carry other keypoints cannot be mixed in.
    assert main([*train_args, "--dataset", str(synth), "--dataset", str(bop_fixture), "--out",
                 str(tmp_path / "bad"), "--steps", "1"]) == 2  # fmt: skip
    assert "keypoints of" in capsys.readouterr().err
    # --init with another architecture is refused with a one-line error.
    wide = [a if a != "16" else "32" for a in train_args]
    assert main([*wide, "--dataset", str(synth), "--init", str(run / "last.pt"), "--out", str(tmp_path / "w"),
                 "--steps", "1"]) == 2  # fmt: skip
    assert "architecture" in capsys.readouterr().err


def test_upper_views_see_the_model_from_above_with_its_up_axis_up(rng):
    from semkp_rs.render.synthesis import upper_view_rotation

    for k in range(200):
        ray = np.array([*rng.uniform(-0.4, 0.4, size=2), 1.0]) if k % 2 else np.array([0.0, 0.0, 1.0])
        R = upper_view_rotation(rng, ray, (10.0, 60.0), 15.0)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1.0)
        to_camera = -R.T @ ray / np.linalg.norm(ray)  # model frame
        elevation = np.degrees(np.arcsin(to_camera[2]))
        assert 10.0 - 1e-9 <= elevation <= 60.0 + 1e-9
        if k % 2 == 0:  # on the optical axis the model's +z points up in the image (−y) ± the roll
            up = R @ np.array([0.0, 0.0, 1.0])
            assert up[1] < 0 and np.degrees(np.arctan2(abs(up[0]), -up[1])) <= 15.0 + 1e-9


def test_textured_ply_loads_its_texture_file(tmp_path):
    import cv2

    tex = np.zeros((2, 2, 3), np.uint8)
    tex[..., 2] = 255  # BGR: red
    cv2.imwrite(str(tmp_path / "t.png"), tex)
    head = ("ply\nformat ascii 1.0\ncomment TextureFile t.png\nelement vertex 3\nproperty float x\n"
            "property float y\nproperty float z\nproperty float texture_u\nproperty float texture_v\n"
            "element face 1\nproperty list uchar int vertex_indices\nend_header\n")  # fmt: skip
    (tmp_path / "t.ply").write_text(head + "0 0 0 0 0\n1 0 0 1 0\n0 1 0 0 1\n3 0 1 2\n")
    m = load_mesh(tmp_path / "t.ply")
    assert m.texture[0, 0].tolist() == [255, 0, 0] and m.uvs.shape == (3, 2)
    (tmp_path / "t.png").unlink()
    with pytest.raises(DatasetError, match="cannot read texture"):
        load_mesh(tmp_path / "t.ply")


def test_two_renderers_in_one_thread_keep_their_own_contexts(renderer):
    t = np.array([0.0, 0.0, 400.0])
    first = renderer.render(K, [("cube", np.eye(3), t)])
    other = Renderer(64, 48)
    try:
        other.add_mesh("cube", cube())
        small = other.render(K / np.array([[5.0], [5.0], [1.0]]), [("cube", np.eye(3), t)])
        again = renderer.render(K, [("cube", np.eye(3), t)])  # after the other context was used
        assert small.mask.shape == (48, 64) and small.mask.any()
    finally:
        other.close()
    after_close = renderer.render(K, [("cube", np.eye(3), t)])
    for out in (again, after_close):
        assert np.array_equal(out.mask, first.mask) and np.array_equal(out.rgb, first.rgb)


def test_ctrl_c_while_the_workers_start_is_one_line(renderer, tmp_path):
    """SIGINT to the whole process group (what a terminal's Ctrl-C sends) as the render workers
    start: the workers ignore it, the command stops them and prints one line, exit 130."""
    import os
    import select
    import signal
    import subprocess
    import sys
    import time

    from semkp_rs.cli import sample_dataset

    cmd = [
        sys.executable, "-m", "semkp_rs.cli", "render", "--like", str(sample_dataset()), "--frames", "400",
        "--models", str(sample_dataset() / "models_eval"), "--workers", "2", "--size", "160x120",
        "--out", str(tmp_path / "r"),
    ]  # fmt: skip
    # Its own process group, with the default SIGINT disposition (a CI runner's background job
    # ignores SIGINT, and children inherit that).
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    seen, deadline = b"", time.monotonic() + 120
    while b"render:" not in seen and proc.poll() is None and time.monotonic() < deadline:
        if select.select([proc.stderr], [], [], 1.0)[0]:
            seen += os.read(proc.stderr.fileno(), 4096)
    assert b"render:" in seen, seen.decode(errors="replace")
    os.killpg(proc.pid, signal.SIGINT)
    _, rest = proc.communicate(timeout=120)
    err = (seen + rest).decode(errors="replace")
    assert proc.returncode == 130 and "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert err.strip().splitlines()[-1] == "semkp: interrupted"


@pytest.mark.parametrize(
    "text,match",
    [("{not json", "not valid JSON"), ('{"0": [{"obj_id": 1}]}', "malformed annotation of image 0"),
     ('{"0": 5}', "malformed annotation of image 0")],
)  # fmt: skip
def test_real_backgrounds_with_a_malformed_scene_gt_are_a_dataset_error(tmp_path, text, match):
    """The renderer reads real frames through the datasets' one BOP reader: a malformed
    ``scene_gt.json`` is a DatasetError naming the file, not a traceback."""
    import shutil

    from semkp_rs.render.synthesis import _real_frames

    real = tmp_path / "real"
    shutil.copytree(SAMPLE, real)
    scene = next((real / "test").iterdir())
    (scene / "scene_gt.json").write_text(text)
    with pytest.raises(DatasetError, match=match):
        _real_frames(real, None)


def test_ray_renders_the_local_files_byte_for_byte(tmp_path):
    """``engine="ray"``: the frames on Ray actors (a local cluster of 2 CPUs), every file the same
    bytes as the local engine's."""
    ray = pytest.importorskip("ray")
    models, kp = _tiny_models(tmp_path)
    local = write_dataset(tmp_path / "local", models, kp, 6, TINY, progress=False, seed=3)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    try:
        remote = write_dataset(tmp_path / "ray", models, kp, 6, TINY, progress=False, seed=3, engine="ray")
    finally:
        ray.shutdown()
    files = sorted(p.relative_to(local) for p in local.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(remote) for p in remote.rglob("*") if p.is_file())
    assert len([f for f in files if f.suffix == ".jpg"]) == 6
    for f in files:
        assert (local / f).read_bytes() == (remote / f).read_bytes(), f
    with pytest.raises(RenderError, match="engine"):
        write_dataset(tmp_path / "x", models, kp, 2, TINY, progress=False, engine="spark")
    assert not (tmp_path / "x").exists()  # refused before anything is written


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--engine", "ray", "--workers", "2"], "--workers applies"),
        (["--address", "h:1"], "--address applies"),
    ],
)
def test_render_engine_options_are_checked_in_one_line(tmp_path, capsys, extra, message):
    from semkp_rs.cli import main

    models, kp = _tiny_models(tmp_path)
    args = [
        "render",
        "--models",
        str(models),
        "--keypoints",
        str(kp),
        "--frames",
        "2",
        "--out",
        str(tmp_path / "o"),
    ]
    assert main(args + extra) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1 and not (tmp_path / "o").exists()
