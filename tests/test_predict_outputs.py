"""What predict and predict-class show and leave behind: the poses drawn, the table, strict JSON,
an output folder that never mixes two runs; overlays' colours, legends and labels."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

import semkp_rs as sk
from semkp_rs import predict_outputs as po
from semkp_rs import viz
from semkp_rs.cli import SHIPPED_CLASSES, main, sample_dataset
from semkp_rs.crop import CropTransform

FRAME = sample_dataset() / "test" / "000002" / "rgb" / "000750.png"
K_ARG = "572.4114,573.57043,325.2611,242.04899"
DRILLER = ["--box", "239,151,98,121", "--object", "8"]


def _strict(text: str):
    """JSON that holds no Infinity / NaN (json.loads would accept them)."""

    def refuse(name):
        raise AssertionError(f"non-JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


def _changed(a: np.ndarray, b: np.ndarray) -> float:
    """Share of pixels that differ between two images."""
    return float(np.mean(np.any(a != b, axis=-1)))


def test_predict_draws_every_detected_pose_and_prints_a_short_table(tmp_path, capsys):
    out = tmp_path / "pred"
    assert main(["predict", str(FRAME), "--K", K_ARG, "--out", str(out), "--threads", "1"]) == 0
    printed = capsys.readouterr().out
    data = _strict((out / "000750.json").read_text())
    objects = data["objects"]
    assert len(objects) >= 4 and data["command"] == "semkp predict"
    # A table, not the JSON: a header, one row per object, the folder.
    lines = printed.strip().splitlines()
    assert lines[0].startswith("object") and "R (angle about axis)" in lines[0] and "t (mm)" in lines[0]
    assert len(lines) == len(objects) + 2 and "{" not in printed
    for o, line in zip(objects, lines[1:]):
        assert line.startswith(f"{o['object']} {o['name']}") and "° about (" in line
        assert f"{o['t'][2]:.1f}" in line and f"{o['box_score']:.2f}{o['pose_score']:6.2f}" in line
    assert lines[-1].startswith("wrote 000750.json, 000750_poses.png") and lines[-1].endswith(f"{out}/")
    # Every listed file exists; every pose is drawn on the whole image (the shipped meshes).
    assert sorted(data["files"]) == sorted(p.name for p in out.glob("000750_*.png"))
    image = cv2.imread(str(FRAME))
    scene = cv2.imread(str(out / "000750_poses.png"))
    for o in objects:
        x, y, w, h = np.round(o["box"]).astype(int)
        assert _changed(scene[y : y + h, x : x + w], image[y : y + h, x : x + w]) > 0.2, o["name"]
    # fp's colour (BGR in the file) outlines the meshes.
    fp = np.array(viz.METHOD_COLOURS["fp"][::-1])
    assert np.sum(np.all(scene == fp, axis=-1)) > 200
    panel = cv2.imread(str(out / "000750_0_{}.png".format(objects[0]["object"])))
    assert panel.shape == (256, 3 * 256, 3)
    assert _changed(panel[:, 512:], panel[:, 256:512]) > 0.1  # the pose panel shows the mesh


def test_predict_without_K_says_translation_needs_K_and_still_draws(tmp_path, capsys):
    out = tmp_path / "pred"
    assert main(["predict", str(FRAME), *DRILLER, "--out", str(out), "--threads", "1"]) == 0
    printed = capsys.readouterr().out
    assert "translation needs K" in printed and "needs --K" in printed.splitlines()[1]
    record = _strict((out / "000750.json").read_text())["objects"][0]
    assert record["method"] == "wp" and record["t"] is None and record["scale"] > 0
    image = cv2.imread(str(FRAME))
    scene = cv2.imread(str(out / "000750_poses.png"))
    assert _changed(scene[151:272, 239:337], image[151:272, 239:337]) > 0.2  # drawn orthographically
    wp = np.array(viz.METHOD_COLOURS["wp"][::-1])
    assert np.sum(np.all(scene == wp, axis=-1)) > 50


def test_predict_json_on_stdout_only_when_asked(tmp_path, capsys):
    out = tmp_path / "pred"
    assert main(["predict", str(FRAME), *DRILLER, "--K", K_ARG, "--out", str(out), "--json", "-"]) == 0
    captured = capsys.readouterr()
    printed = _strict(captured.out)  # stdout is the JSON alone
    assert printed == _strict((out / "000750.json").read_text())
    assert printed["objects"][0]["name"] == "driller" and "R (angle about axis)" in captured.err


def test_predict_without_a_mesh_draws_the_model_box_and_takes_meshes_by_id_or_name(tmp_path, capsys):
    """Keypoints of one's own (not LM-O's): no shipped mesh, the 3D box of the keypoints instead;
    --mesh ID=FILE and NAME=FILE name an object's mesh, also for detected objects."""
    keypoints = tmp_path / "kpts3d.json"
    shutil.copy(sample_dataset() / "kpts3d.json", keypoints)
    out = tmp_path / "pred"
    base = ["predict", str(FRAME), *DRILLER, "--K", K_ARG, "--keypoints", str(keypoints), "--out", str(out)]
    assert main(base) == 0
    assert "t (model units)" in capsys.readouterr().out
    box_panel = cv2.imread(str(out / "000750_0_8.png"))
    assert _changed(box_panel[:, 512:], box_panel[:, 256:512]) > 0.02  # the box's edges
    mesh = sample_dataset() / "models_eval" / "obj_000008.ply"
    for spec in (f"8={mesh}", f"driller={mesh}", str(mesh), str(mesh.parent)):
        assert main([*base, "--mesh", spec]) == 0, spec
        panel = cv2.imread(str(out / "000750_0_8.png"))
        assert _changed(panel[:, 512:], panel[:, 256:512]) > 0.05  # the mesh's silhouette
        assert _changed(panel[:, 512:], box_panel[:, 512:]) > 0.05  # not the box
    capsys.readouterr()
    # Detected objects (no --box): a folder of meshes, or ID=FILE.
    assert main(["predict", str(FRAME), "--out", str(out), "--mesh", f"8={mesh}", "--threads", "1"]) == 0
    assert "driller" in capsys.readouterr().out


def test_failed_fit_is_null_and_a_reason_in_strict_json(tmp_path, capsys, monkeypatch):
    import semkp_rs.fitting as fitting

    def fails(*args, **kwargs):
        raise sk.FitError("forced failure")

    monkeypatch.setattr(fitting, "fit_full_perspective", fails)
    out = tmp_path / "pred"
    # One fit per object (pose hypotheses would replace the failed fit with a sampled pose).
    assert main(["predict", str(FRAME), *DRILLER, "--K", K_ARG, "--out", str(out), "--no-hypotheses"]) == 0
    printed = capsys.readouterr().out
    text = (out / "000750.json").read_text()
    assert "Infinity" not in text and "NaN" not in text
    record = _strict(text)["objects"][0]
    assert record["R"] is None and record["t"] is None and record["residual_px2"] is None
    assert record["status"] == "failed" and "forced failure" in record["failure"]
    assert "fit failed (FitError: forced failure)" in printed
    assert (out / "000750_poses.png").is_file()


def test_strict_json_replaces_every_non_finite_number():
    data = {"a": float("inf"), "b": [1.0, float("nan"), np.float32("-inf")], "c": np.array([np.nan, 2.0])}
    assert _strict(po.dumps(data)) == {"a": None, "b": [1.0, None, None], "c": [None, 2.0]}


def test_predict_rerun_replaces_its_own_files_and_keeps_other_images(tmp_path, capsys):
    out = tmp_path / "pred"
    other = tmp_path / "other.png"
    shutil.copy(FRAME, other)
    assert main(["predict", str(other), *DRILLER, "--out", str(out)]) == 0
    assert main(["predict", str(FRAME), "--K", K_ARG, "--out", str(out), "--threads", "1"]) == 0
    first = sorted(p.name for p in out.glob("000750*"))
    assert len(first) >= 6  # the JSON, the whole image and one panel per detected object
    assert main(["predict", str(FRAME), *DRILLER, "--K", K_ARG, "--out", str(out)]) == 0
    second = sorted(p.name for p in out.glob("000750*"))
    assert second == ["000750.json", "000750_0_8.png", "000750_poses.png"]
    assert _strict((out / "000750.json").read_text())["files"] == ["000750_poses.png", "000750_0_8.png"]
    assert sorted(p.name for p in out.glob("other*")) == ["other.json", "other_0_8.png", "other_poses.png"]
    assert not list(out.glob(".*.tmp"))  # written atomically, nothing half-written left
    # A JSON of that name that semkp did not write is refused, and nothing is touched.
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "000750.json").write_text('{"mine": 1}')
    (foreign / "000750_poses.png").write_bytes(b"keep")
    capsys.readouterr()
    assert main(["predict", str(FRAME), *DRILLER, "--out", str(foreign)]) == 2
    assert "not written by semkp predict" in capsys.readouterr().err
    assert (foreign / "000750.json").read_text() == '{"mine": 1}'
    assert (foreign / "000750_poses.png").read_bytes() == b"keep"


def test_predict_rerun_over_an_older_runs_files_removes_them(tmp_path):
    """A folder from before files were listed: the older run's files go by their names."""
    out = tmp_path / "pred"
    out.mkdir()
    (out / "000750.json").write_text(json.dumps({"image": "frames/000750.png", "K": None, "objects": []}))
    for name in ("000750_boxes.png", "000750_3_8.png", "000750_notes.txt"):
        (out / name).write_bytes(b"old")
    assert main(["predict", str(FRAME), *DRILLER, "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "000750.json", "000750_0_8.png", "000750_notes.txt", "000750_poses.png",
    ]  # fmt: skip


def test_predict_panel_titles_name_the_method_and_no_ground_truth(tmp_path, monkeypatch):
    titles = []
    label = viz._label
    monkeypatch.setattr(viz, "_label", lambda panel, text: (titles.append(text), label(panel, text))[1])
    assert main(["predict", str(FRAME), *DRILLER, "--K", K_ARG, "--out", str(tmp_path)]) == 0
    assert titles == ["driller heatmaps", "keypoints (colour = confidence)", "fp pose, mesh"]
    titles.clear()
    crop = np.zeros((64, 64, 3), np.uint8)
    region = CropTransform.from_box([8, 8, 40, 40], 128)
    viz.overlay(crop, region, np.full((4, 2), 20.0), np.ones(4), gt_keypoints=np.full((4, 2), 21.0))
    assert titles[1] == "keypoints (colour = confidence), GT +"


def test_predict_class_draws_the_fitted_shape_into_a_default_folder(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv = ["predict-class", str(FRAME), "--box", "30,290,80,150", "--class", "bottle", "--threads", "1"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    out = tmp_path / "semkp-predict-class"
    assert "bottle: azimuth" in printed
    assert "wrote 000750_bottle.json, 000750_bottle.png to semkp-predict-class/" in printed
    data = _strict((out / "000750_bottle.json").read_text())
    assert data["command"] == "semkp predict-class" and np.asarray(data["shape_3d"]).shape == (9, 3)
    panel = cv2.imread(str(out / "000750_bottle.png"))
    assert panel.shape == (256, 3 * 256, 3)
    wp = np.array(viz.METHOD_COLOURS["wp"][::-1])
    assert np.sum(np.all(panel[:, 512:] == wp, axis=-1)) > 20  # the fitted shape's skeleton
    # Rerun: the same two files, replaced.
    assert main([*argv, "--K", K_ARG]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["000750_bottle.json", "000750_bottle.png"]
    assert _strict((out / "000750_bottle.json").read_text())["method"] == "fp"


def test_predict_class_lists_the_classes_it_knows():
    assert SHIPPED_CLASSES == tuple(sorted(sk.ClassPoseEstimator().classes))


def test_predict_class_refuses_a_shape_only_class_saying_why(capsys):
    argv = ["predict-class", str(FRAME), "--box", "30,290,80,150", "--class", "keypointnet_chair"]
    assert main([*argv, "--out", "unused"]) == 2
    err = capsys.readouterr().err
    assert "network has no keypoints for it" in err and "tvmonitor" in err and len(err.splitlines()) == 1


def test_class_models_marks_what_predict_class_can_use(capsys):
    assert main(["class-models"]) == 0
    lines = capsys.readouterr().out.splitlines()
    chair = next(line for line in lines if line.startswith("keypointnet_chair:"))
    assert "shape model only" in chair
    assert not any("shape model only" in line for line in lines if line.startswith("car:"))
    assert lines[-1] == f"predict-class (shipped class network) knows: {', '.join(SHIPPED_CLASSES)}"


def test_predict_class_help_lists_the_classes(capsys):
    with pytest.raises(SystemExit):
        main(["predict-class", "--help"])
    assert "tvmonitor" in capsys.readouterr().out


def test_class_benchmark_reruns_remove_only_their_own_outputs(tmp_path):
    from semkp_rs.evaluation.classes import LAYOUT
    from semkp_rs.evaluation.report import Report

    ours, theirs = tmp_path / "ours", tmp_path / "theirs"
    for folder, summary in ((ours, {"table": {}, "held_out_models": {}}), (theirs, {"other": 1})):
        (folder / "overlays").mkdir(parents=True)
        (folder / "class_benchmark.json").write_text(json.dumps(summary))
        for name in ("table.md", "notes.txt", "overlays/car_1.png", "overlays/car_2.png", "overlays/map.png"):
            (folder / name).write_text("x")
    Report(ours, LAYOUT).begin()
    Report(theirs, LAYOUT).begin()
    assert sorted(str(p.relative_to(ours)) for p in ours.rglob("*") if p.is_file()) == [
        ".semkp-run", "notes.txt", "overlays/map.png",
    ]  # fmt: skip
    assert len([p for p in theirs.rglob("*") if p.is_file()]) == 7  # the six and the run's marker
    assert Report(theirs, LAYOUT).written() == [
        "class_benchmark.json", "table.md", "overlays/car_1.png", "overlays/car_2.png",
    ]  # fmt: skip


# --- overlays: colours, legends, labels, spread -----------------------------------------------


def test_one_colour_per_method_everywhere():
    from semkp_rs.poses import Method

    methods = ["fp", "wp", "epnp", "fp-uniform"]
    colours = [viz.method_colour(m) for m in methods]
    assert len(set(colours + [viz.GT_COLOUR, viz.BOX_COLOUR])) == 6
    assert viz.method_colour(Method.WP) == viz.method_colour("wp")
    x = np.linspace(0, 10, 20)
    img = viz.line_plot([(m, x, x / 10) for m in methods[::-1]], "x", "y", 10.0)
    for m in methods:  # the curve's colour is its method's, whatever its place in the list
        assert np.sum(np.all(img == viz.method_colour(m), axis=-1)) > 30, m


def test_legend_sits_outside_the_plot():
    x = np.linspace(0, 60, 50)
    curves = [(name, x, np.clip(0.9 + x / 600, 0, 1)) for name in ("fp", "wp", "epnp", "fp-uniform")]
    img = viz.line_plot(curves, "rotation error (deg)", "fraction", 60.0)
    black = np.all(img == 0, axis=-1)
    cols, rows = np.flatnonzero(black.sum(0) > 200), np.flatnonzero(black.sum(1) > 200)  # the frame
    inner = img[rows.min() + 2 : rows.max() - 1, cols.min() + 2 : cols.max() - 1]
    assert not np.any(np.all(inner < 60, axis=-1))  # no text inside the plot: the legend is not there
    right = img[: rows.max(), cols.max() + 2 :]
    assert np.any(np.all(right < 60, axis=-1))  # ... but right of it


def test_box_labels_never_cover_each_other():
    rng = np.random.default_rng(0)
    image = np.zeros((240, 320, 3), np.uint8)
    taken = []
    for _ in range(12):
        x, y = rng.integers(0, 200), rng.integers(0, 150)
        rect = viz._place_label((70, 16), (x, y, x + 40, y + 30), taken, image.shape)
        assert 0 <= rect[0] and rect[2] <= 320 and 0 <= rect[1] and rect[3] <= 240
        assert not any(viz._overlaps(rect, r) for r in taken)
        taken.append(rect)
    # Two objects in one place: the second label goes elsewhere.
    taken = []
    for _ in range(2):
        taken.append(viz._place_label((60, 16), (50, 40, 80, 70), taken, (100, 200)))
    assert not viz._overlaps(*taken) and taken[0] == (50, 24, 110, 40)  # the first one above its box


def test_overlays_spread_over_the_frames():
    from semkp_rs.evaluation import spread

    assert spread(list(range(22)), 3) == [3, 11, 18]
    assert spread(list(range(5)), 8) == [0, 1, 2, 3, 4] and spread([1, 2], 0) == []


def test_weak_perspective_draws_as_it_projects():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(10, 3)) * 50
    R = cv2.Rodrigues(np.array([0.3, -0.5, 0.2]))[0]
    s, t2 = 1.7, np.array([320.0, 240.0])
    uv = s * (X @ R.T)[:, :2] + t2
    Rc, tc, Kc = viz.orthographic_camera(R, s, t2)
    from semkp_rs.camera import project

    np.testing.assert_allclose(project(X, Rc, tc, Kc), uv, atol=1e-3)


def test_predict_refuses_another_image_of_the_same_stem(tmp_path, capsys):
    """a.png's outputs are not a.jpg's to replace: the two would share every file name."""
    out = tmp_path / "pred"
    png, jpg = tmp_path / "a.png", tmp_path / "a.jpg"
    shutil.copy(FRAME, png)
    cv2.imwrite(str(jpg), cv2.imread(str(FRAME)))
    assert main(["predict", str(png), *DRILLER, "--out", str(out)]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    capsys.readouterr()
    assert main(["predict", str(jpg), *DRILLER, "--out", str(out)]) == 2
    assert "outputs of a.png" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
