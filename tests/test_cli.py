"""The semkp command line: demo and predict outputs, one-line errors for bad input."""

import json
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest

import semkp_rs as sk
from semkp_rs.cli import main, sample_dataset

FRAME = sample_dataset() / "test" / "000002" / "rgb" / "000750.png"
K_ARG = "572.4114,573.57043,325.2611,242.04899"


def test_demo_writes_overlays_results_and_a_table(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--overlays", "3", "--threads", "1"]) == 0
    printed = capsys.readouterr().out
    assert "driller" in printed and "ADD(-S)@0.1d" in printed
    assert len(list((out / "overlays").glob("*.png"))) == 3
    for name in ("results.csv", "summary.md", "summary.json", "rotation_cdf.png", "translation_cdf.png"):
        assert (out / name).stat().st_size > 0
    rows = (out / "results.csv").read_text().splitlines()
    assert rows[0] == "scene_id,im_id,obj_id,score,R,t,time" and len(rows) == 23  # 22 BOP'19 targets
    fp = json.loads((out / "summary.json").read_text())["variants"]["fp"]["all"]
    assert fp["n"] == 22 and fp["failed"] == 0
    # Held-out frames, ground-truth boxes: the shipped model measured 16.0° median rotation error,
    # 68 % within 30° (a 30-step smoke-test network: 114°, 5 %).
    assert fp["rot_median"] < 25.0 and fp["acc_pi_6"] > 0.5


def test_evaluate_one_method_on_an_image_range(tmp_path, capsys):
    out = tmp_path / "eval"
    argv = ["evaluate", "--dataset", str(sample_dataset()), "--out", str(out), "--method", "epnp"]
    assert main([*argv, "--image-ids", "801:850", "--overlays", "0", "--threads", "1"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert list(summary["variants"]) == ["epnp"]
    n = summary["variants"]["epnp"]["all"]["n"]
    assert n == len((out / "results_epnp.csv").read_text().splitlines()) - 1 == 14  # frames 801, 850
    assert not (out / "results.csv").exists() and "epnp" in capsys.readouterr().out


def test_predict_writes_json_and_overlay(tmp_path, capsys):
    out = tmp_path / "pred"
    mesh = sample_dataset() / "models_eval" / "obj_000008.ply"
    argv = ["predict", str(FRAME), "--box", "239,151,98,121", "--object", "8", "--K", K_ARG]
    assert main([*argv, "--mesh", str(mesh), "--out", str(out), "--threads", "1"]) == 0
    result = json.loads(capsys.readouterr().out)
    obj = result["objects"][0]
    assert obj["name"] == "driller" and np.array(obj["R"]).shape == (3, 3) and len(obj["keypoints"]) == 11
    png = cv2.imread(str(out / "000750_0_8.png"))
    assert png.shape == (256, 3 * 256, 3)


#: Every class of bad command-line input, with a word its one-line error must contain.
BAD_INPUT_CASES = [
    (["predict", "missing.png", "--box", "1,1,10,10", "--object", "8"], "image not found"),
    (["predict", "{bad}", "--box", "1,1,10,10", "--object", "8"], "cannot read image"),
    (["predict", "{frame}", "--box", "900,1,10,10", "--object", "8"], "outside"),
    (["predict", "{frame}", "--box", "1,1,10", "--object", "8"], "x,y,w,h"),
    (["predict", "{frame}", "--box", "1,1,10,10", "--object", "3"], "object id 3"),
    (["predict", "{frame}", "--box", "1,1,10,10", "--object", "8", "--K", "1,2,3"], "--K"),
    (["predict", "{frame}", "--box", "1,1,10,10", "--object", "8", "--K=-5,5,1,1"], "positive focal"),
    (["predict", "{frame}", "--box", "1,1,10,10", "--object", "8", "--model", "nope.onnx"], "not found"),
    (["evaluate", "--dataset", "nowhere", "--out", "{tmp}"], "does not exist"),
    (
        ["render", "--out", "{tmp}/r", "--models", "{tmp}", "--keypoints", "{tmp}/no.json"],
        "missing dataset file",
    ),
    (["render", "--out", "{tmp}/r", "--like", "nowhere"], "does not exist"),
    (["render", "--out", "{tmp}/r", "--like", "{sample}", "--size", "0x5"], "--size"),
    (["render", "--out", "{tmp}/r", "--like", "{sample}", "--elevation", "0:40"], "--views upper"),
    (["render", "--out", "{tmp}/r", "--like", "{sample}", "--frames", "0"], "frames must be"),
    (["train", "--dataset", "{sample}", "--out", "{tmp}/t", "--mix", "1,2"], "--mix"),
    (["predict", "{frame}", "--box", "1,1,10,10", "--object", "8", "--threads", "0"], "threads"),
    (["evaluate", "--dataset", "{sample}", "--out", "{tmp}/e", "--split", "../.."], "folder name"),
    (["evaluate", "--dataset", "{sample}", "--out", "{tmp}/e", "--jitter", "-1"], "jitter"),
    (["evaluate", "--dataset", "{sample}", "--out", "{tmp}/e", "--image-ids", "10:5"], "lo <= hi"),
    (["evaluate", "--dataset", "{sample}", "--out", "{tmp}/e", "--boxes", "{boxes_empty}"], "has a box"),
    (["evaluate", "--dataset", "{sample}", "--out", "{tmp}/e", "--boxes", "{boxes_dict}"], "JSON list"),
    (["evaluate", "--dataset", "{sample}", "--out", "{tmp}/e", "--boxes", "{boxes_str}"], "detection 0"),
    (["evaluate", "--dataset", "{sample}", "--out", "{tmp}/e", "--boxes", "{boxes_nobbox}"], "bbox"),
    (["evaluate", "--dataset", "{sample}", "--out", "{tmp}/e", "--boxes", "{boxes_nullid}"], "image_id"),
    (["evaluate", "--dataset", "{sample}", "--out", "{tmp}/e", "--boxes", "{boxes_score}"], "score"),
    (
        ["predict", "{frame}", "--box", "239,151,98,121", "--object", "8", "--mesh", "{ply_face}"],
        "vertex 7",
    ),
    (["predict", "{frame}", "--box", "239,151,98,121", "--object", "8", "--mesh", "{ply_count}"], "PLY"),
    (["predict", "{frame}", "--box", "1,1,10,10"], "one --object per --box"),
    (["predict", "{frame}", "--detector", "{keypoint_model}"], "semkp detector metadata"),
    (["predict", "{frame}", "--detector", "nope.onnx"], "detector model not found"),
    (["predict", "{frame}", "--score-threshold", "2"], "score_threshold"),
    (
        ["predict", "{frame}", "--box", "1,1,10,10", "--object", "8", "--score-threshold", "0.5"],
        "without --box",
    ),
    (["evaluate", "--dataset", "{sample}", "--out", "{tmp}/e", "--detector", "x.onnx"], "--boxes detect"),
    (
        [
            "train-detector",
            "--dataset",
            "{sample}",
            "--out",
            "{tmp}/t",
            "--image-ids",
            "0:1",
            "--image-ids",
            "2:3",
        ],
        "one --image-ids",
    ),
    (["train-detector", "--dataset", "{sample}", "--out", "{tmp}/t", "--image-ids", "5-9"], "lo:hi"),
    (["export-detector", "{tmp}/missing.pt", "{tmp}/d.onnx"], "checkpoint not found"),
    (["render-classes", "--cad", "nowhere", "--out", "{tmp}/c"], "no such PASCAL3D+ keypoint file"),
    (["render-classes", "--cad", "{tmp}", "--out", "{tmp}/c", "--per-model", "0"], "per_model"),
    (["render-classes", "--cad", "{tmp}", "--out", "{tmp}/c", "--elevation", "40:-10"], "elevation_deg"),
    (["render-classes", "--cad", "{tmp}", "--out", "{tmp}/c", "--size", "0"], "image size"),
    (["train-classes", "--renders", "nowhere", "--out", "{tmp}/t"], "no class_renders.json"),
    (
        ["evaluate-classes", "--renders", "nowhere", "--cad", "{tmp}", "--out", "{tmp}/e"],
        "no class_renders.json",
    ),
    (["predict-class", "missing.png", "--box", "1,1,10,10", "--class", "car"], "image not found"),
    (["predict-class", "{frame}", "--box", "1,1,10", "--class", "car"], "x,y,w,h"),
    (["predict-class", "{frame}", "--box", "1,1,10,10", "--class", "car", "--model", "no.onnx"], "not found"),
    (["predict-class", "{frame}", "--box", "1,1,10,10", "--class", "car", "--K", "1,2"], "--K"),
]


@pytest.mark.parametrize("argv, message", BAD_INPUT_CASES)
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, message):
    assert main(_bad_input_argv(tmp_path, argv)) == 2
    err = capsys.readouterr().err
    assert err.startswith("semkp: error:") and message in err and len(err.strip().splitlines()) == 1


def test_every_bad_input_class_in_a_subprocess(tmp_path):
    """The console command itself, for every case above: exit 2, one line, no traceback."""
    procs = []
    for k, (argv, message) in enumerate(BAD_INPUT_CASES):
        folder = tmp_path / str(k)
        folder.mkdir()
        cmd = [sys.executable, "-m", "semkp_rs.cli", *_bad_input_argv(folder, argv)]
        procs.append(
            (message, subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
        )
        if len(procs) % 4 == 0:  # a few at a time: the machine has 2 cores
            procs[-4][1].wait()
    for message, proc in procs:
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 2 and "Traceback" not in err, (message, err)
        assert err.startswith("semkp: error:") and message in err and len(err.strip().splitlines()) == 1


def _bad_input_argv(tmp_path, argv):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png")
    files = {
        "boxes_empty": "[]",
        "boxes_dict": "{}",
        "boxes_str": '["a"]',
        "boxes_nobbox": '[{"scene_id": 2, "image_id": 801, "category_id": 1}]',
        "boxes_nullid": '[{"scene_id": 2, "image_id": null, "category_id": 1}]',
        "boxes_score": json.dumps(
            [{"scene_id": 2, "image_id": 801, "category_id": 1, "bbox": [1, 2, 3, 4], "score": "x"}]
        ),
    }
    for name, text in files.items():
        (tmp_path / f"{name}.json").write_text(text)
    paths = {name: tmp_path / f"{name}.json" for name in files}
    header = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
    faces = (
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n"
    )
    (tmp_path / "face.ply").write_text(header + faces)
    (tmp_path / "count.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nend_header\n0\n"
    )
    paths.update(ply_face=tmp_path / "face.ply", ply_count=tmp_path / "count.ply")
    paths["keypoint_model"] = sk.default_model_path()
    return [a.format(frame=FRAME, bad=bad, tmp=tmp_path, sample=sample_dataset(), **paths) for a in argv]


def test_console_errors_carry_no_traceback():
    cmd = [
        sys.executable,
        "-m",
        "semkp_rs.cli",
        "predict",
        "missing.png",
        "--box",
        "1,1,5,5",
        "--object",
        "8",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "image not found" in proc.stderr


def test_training_commands_without_torch_say_what_to_install(monkeypatch, capsys):
    for name in [m for m in sys.modules if m.startswith("semkp_rs.training")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "torch", None)  # makes `import torch` fail
    assert main(["train", "--dataset", "d", "--out", "o"]) == 2
    assert main(["export", "last.pt", "m.onnx"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert [line.split(" needs")[0] for line in err] == ["semkp: error: training", "semkp: error: export"]
    assert all("pip install 'semkp[train]'" in line for line in err)


def test_ctrl_c_exits_130_with_one_line(bop_fixture, tmp_path):
    """SIGINT once the command is inside its work (its progress bar is up): one line, exit 130."""
    import select
    import signal
    import time

    pytest.importorskip("torch")
    cmd = [
        sys.executable, "-m", "semkp_rs.cli", "train-detector", "--dataset", str(bop_fixture),
        "--out", str(tmp_path / "t"), "--width", "160", "--height", "120", "--no-pretrained",
        "--steps", "100000", "--batch-size", "2", "--threads", "1",
    ]  # fmt: skip
    # A shell's background job (a CI runner under nohup …&) ignores SIGINT, and a child inherits
    # that: Python then installs no KeyboardInterrupt handler. Give the command the default.
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    seen, deadline = b"", time.monotonic() + 120
    while b"train detector" not in seen and proc.poll() is None and time.monotonic() < deadline:
        if select.select([proc.stderr], [], [], 1.0)[0]:
            seen += os.read(proc.stderr.fileno(), 4096)
    assert b"train detector" in seen, seen.decode(errors="replace")
    proc.send_signal(signal.SIGINT)
    _, rest = proc.communicate(timeout=60)
    err = (seen + rest).decode(errors="replace")
    assert proc.returncode == 130 and "Traceback" not in err and "semkp: interrupted" in err
