"""Every ```python block of README.md runs as written. A preamble built from the bundled LM-O
sample frame gives the blocks what a reader brings: the image file ``frame.png`` in the working
folder, and the arrays the snippets name without making (``rgb``, ``mean``, ``keypoints``, …)."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

import semkp_rs as sk

README = Path(__file__).resolve().parents[1] / "README.md"
SAMPLE = Path(sk.__file__).parent / "assets" / "lmo_sample"
SCENE = SAMPLE / "test" / "000002"
FRAME = "750"
OBJ = 8  # the driller


def python_blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


def preamble(folder: Path) -> dict:
    """The names the README's snippets use without defining them, from the sample's frame 750."""
    shutil.copy(SCENE / "rgb" / f"{int(FRAME):06d}.png", folder / "frame.png")
    cam = json.loads((SAMPLE / "camera.json").read_text())
    K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1.0]])
    gt = next(g for g in json.loads((SCENE / "scene_gt.json").read_text())[FRAME] if g["obj_id"] == OBJ)
    info = json.loads((SCENE / "scene_gt_info.json").read_text())[FRAME]
    index = [g["obj_id"] for g in json.loads((SCENE / "scene_gt.json").read_text())[FRAME]].index(OBJ)
    R = np.reshape(gt["cam_R_m2c"], (3, 3))
    t = np.asarray(gt["cam_t_m2c"], dtype=np.float64)
    mean = np.asarray(json.loads((SAMPLE / "kpts3d.json").read_text())["lmo"][str(OBJ)], dtype=np.float64)
    keypoints = sk.camera.project(mean, R, t, K)
    rng = np.random.default_rng(0)
    instances = mean + rng.normal(scale=5.0, size=(6, *mean.shape))
    instances[0, 2] = np.nan  # a missing keypoint
    modes = rng.normal(size=(2, *mean.shape))
    unit_norm_modes = modes / np.linalg.norm(modes, axis=(1, 2), keepdims=True)
    rgb = cv2.imread(str(folder / "frame.png"))[..., ::-1]
    x, y, w, h = info[index]["bbox_visib"]
    return {
        "K": K,
        "rgb": rgb,
        "x": x,
        "y": y,
        "w": w,
        "h": h,
        "mean": mean,
        "instances": instances,
        "unit_norm_modes": unit_norm_modes,
        "keypoints": keypoints,
        "conf": np.ones(len(mean)),
        "kps": np.stack([keypoints, keypoints + 0.5]),
        "confs": np.ones((2, len(mean))),
        "R1": np.round(R, 6),  # as BOP's scene_gt.json stores it
        "R2": sk.project_to_so3(R),
    }


BLOCKS = python_blocks(README.read_text())


def test_the_readme_has_python_blocks():
    assert len(BLOCKS) >= 2


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_python_block_runs(index, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    namespace = preamble(tmp_path)
    code = compile(BLOCKS[index], f"README.md python block {index + 1}", "exec")
    exec(code, namespace)
    # Spot checks that the blocks did what their comments say.
    if "estimator" in namespace:
        assert namespace["poses"] and namespace["cam"].R.shape == (3, 3)
        assert namespace["kps"][0].heatmaps is not None
        assert all(isinstance(d, sk.Detection) for d in namespace["detections"])
    if "fp" in namespace:
        assert namespace["fp"].converged and namespace["batch"].R.shape == (2, 3, 3)


def _cli_summary(text: str) -> dict[str, str]:
    """The README's command-line summary: each command's lines (continuations joined)."""
    block = text.split("## Command line", 1)[1].split("```bash\n", 1)[1].split("```", 1)[0]
    entries: dict[str, str] = {}
    command = None
    for line in block.splitlines():
        if line.startswith("semkp "):
            command = line.split()[1]
        if command is not None:
            entries[command] = entries.get(command, "") + " " + line
    return entries


def test_the_cli_summary_lists_the_shared_options_of_each_command():
    from semkp_rs.cli import build_parser

    subcommands = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    summary = _cli_summary(README.read_text())
    assert {"demo", "predict", "evaluate", "train"} <= set(summary)
    for command, text in summary.items():
        options = {o for a in subcommands.choices[command]._actions for o in a.option_strings}
        for option in ("--overlays", "--no-robust", "--keypoints", "--threads"):
            if option in options:
                assert option in text, f"the README's `semkp {command}` line omits {option}"
        # and nothing it lists is an option the command lacks
        for listed in re.findall(r"(--[a-z][a-z0-9-]*)", text):
            assert listed in options, f"`semkp {command}` has no option {listed}"
