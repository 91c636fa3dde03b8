"""Surface keypoints: farthest-point-sampled points of a mesh's surface, added to a keypoint file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from semkp_rs._core import InvalidParameterError
from semkp_rs.cli import main
from semkp_rs.datasets.bop import load_keypoints
from semkp_rs.errors import DatasetError
from semkp_rs.surface_keypoints import add_surface_keypoints, farthest_points, sample_surface

CORNERS = np.array([[x, y, z] for x in (-50, 50) for y in (-50, 50) for z in (-50, 50)], float)
# The cube's 12 triangles, two per face.
FACES = np.array([
    [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
    [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3],
])  # fmt: skip


def _write_cube(folder, obj_id=1):
    folder.mkdir(parents=True, exist_ok=True)
    lines = ["ply", "format ascii 1.0", f"element vertex {len(CORNERS)}", "property float x",
             "property float y", "property float z", f"element face {len(FACES)}",
             "property list uchar int vertex_indices", "end_header"]  # fmt: skip
    lines += [" ".join(f"{v:g}" for v in p) for p in CORNERS] + [f"3 {a} {b} {c}" for a, b, c in FACES]
    (folder / f"obj_{obj_id:06d}.ply").write_text("\n".join(lines) + "\n")


@pytest.fixture
def cube(tmp_path):
    _write_cube(tmp_path / "models")
    kp = tmp_path / "kpts3d.json"
    kp.write_text(json.dumps({"1": CORNERS[:4].tolist()}))  # four semantic keypoints on one face
    return tmp_path, kp


def test_surface_samples_lie_on_the_surface_and_cover_it():
    points = sample_surface(CORNERS, FACES, 6000, np.random.default_rng(0))
    assert np.allclose(np.abs(points).max(axis=1), 50)  # on a face of the cube
    for axis in range(3):  # every face drawn, by area: a sixth each
        for side in (-50, 50):
            share = np.mean(np.isclose(points[:, axis], side))
            assert 0.14 < share < 0.19


def test_farthest_points_spread_away_from_the_semantic_ones():
    candidates = sample_surface(CORNERS, FACES, 4000, np.random.default_rng(1))
    chosen = farthest_points(candidates, 4, CORNERS[:4])  # the semantic ones: the x = -50 face
    assert chosen.shape == (4, 3)
    # The first is as far from that face as the cube allows: on the opposite face.
    assert np.isclose(chosen[0, 0], 50, atol=5)
    spread = farthest_points(candidates, 8, None)
    gaps = np.linalg.norm(spread[:, None] - spread[None], axis=2) + np.eye(8) * 1e9
    assert gaps.min() > 60  # eight points on a 100-mm cube: near its corners, far apart


def test_the_file_gains_named_surface_keypoints_and_is_deterministic(cube, tmp_path):
    root, kp = cube
    counts = add_surface_keypoints(kp, root / "models", 6, tmp_path / "a.json")
    assert counts == {1: 10}
    points, names = load_keypoints(tmp_path / "a.json")
    assert names[1] == [f"kp{i}" for i in range(4)] + [f"surface_{k:02d}" for k in range(6)]
    assert np.allclose(points[1][:4], CORNERS[:4])
    assert np.allclose(np.abs(points[1][4:]).max(axis=1), 50, atol=1e-6)
    add_surface_keypoints(kp, root / "models", 6, tmp_path / "b.json")
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()


@pytest.mark.parametrize("count", [0, -1, 10**6, 2.5, True, float("nan")])
def test_bad_counts_are_refused(cube, tmp_path, count):
    root, kp = cube
    with pytest.raises(InvalidParameterError, match="count"):
        add_surface_keypoints(kp, root / "models", count, tmp_path / "x.json")
    assert not (tmp_path / "x.json").exists()


def test_what_cannot_be_done_is_refused_and_writes_nothing(cube, tmp_path):
    root, kp = cube
    with pytest.raises(InvalidParameterError, match="new file"):
        add_surface_keypoints(kp, root / "models", 4, kp)
    with pytest.raises(InvalidParameterError, match="is a folder"):
        add_surface_keypoints(kp, root / "models", 4, tmp_path)
    with pytest.raises(InvalidParameterError, match="seed"):
        add_surface_keypoints(kp, root / "models", 4, tmp_path / "x.json", seed=-1)
    with pytest.raises(DatasetError, match="no keypoints for objects"):
        add_surface_keypoints(kp, root / "models", 4, tmp_path / "x.json", objects=[7])
    with pytest.raises(DatasetError, match="no mesh"):
        add_surface_keypoints(kp, tmp_path / "nowhere", 4, tmp_path / "x.json")
    with pytest.raises(DatasetError, match="no mesh for object 1"):
        add_surface_keypoints(kp, tmp_path / "nowhere", 4, tmp_path / "x.json", objects=[1])
    assert not (tmp_path / "x.json").exists()
    add_surface_keypoints(kp, root / "models", 4, tmp_path / "once.json")
    with pytest.raises(DatasetError, match="already has surface keypoints"):
        add_surface_keypoints(tmp_path / "once.json", root / "models", 4, tmp_path / "twice.json")


def test_the_command_writes_the_file_and_refuses_in_one_line(cube, tmp_path, capsys):
    root, kp = cube
    out = tmp_path / "new.json"
    base = ["surface-keypoints", "--keypoints", str(kp), "--models", str(root / "models")]
    assert main([*base, "--out", str(out), "--count", "5"]) == 0
    assert "keypoints per object 1: 9" in capsys.readouterr().out and out.is_file()
    for bad in (["--count", "0"], ["--objects", "x"], ["--objects", "3"]):
        assert main([*base, "--out", str(tmp_path / "bad.json"), *bad]) == 2
        err = capsys.readouterr().err
        assert err.startswith("semkp: error:") and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "bad.json").exists()
