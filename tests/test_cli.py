"""The semkp command line: demo and predict outputs, one-line errors for bad input."""

import json
import os
import re
import subprocess
import sys

import cv2
import numpy as np
import pytest

import semkp_rs as sk
from semkp_rs import viz
from semkp_rs.cli import main, sample_dataset
from semkp_rs.cli.instances import _baseline_comment, _legend

FRAME = sample_dataset() / "test" / "000002" / "rgb" / "000750.png"
K_ARG = "572.4114,573.57043,325.2611,242.04899"


def test_demo_writes_overlays_results_and_a_table(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--overlays", "3", "--threads", "1"]) == 0
    printed = capsys.readouterr().out
    assert "driller" in printed and "ADD(-S)@0.1d" in printed
    overlays = sorted((out / "overlays").glob("*.png"))
    assert len(overlays) == 3 and len({p.name[:13] for p in overlays}) == 3  # spread over the 3 frames
    # The ground truth's outline (its colour, BGR in the file) beside the estimate in the wp panel.
    wp_panel = cv2.imread(str(overlays[0]))[:, 512:768]
    assert np.sum(np.all(np.abs(wp_panel.astype(int) - viz.GT_COLOUR[::-1]) < 30, axis=-1)) > 100
    for name in ("results.csv", "summary.md", "summary.json", "rotation_cdf.png", "translation_cdf.png"):
        assert (out / name).stat().st_size > 0
    rows = (out / "results.csv").read_text().splitlines()
    assert rows[0] == "scene_id,im_id,obj_id,score,R,t,time" and len(rows) == 23  # 22 BOP'19 targets
    fp = json.loads((out / "summary.json").read_text())["variants"]["fp"]["all"]
    assert fp["n"] == 22 and fp["failed"] == 0
    _check_demo_printout(printed, out)
    # Held-out frames, ground-truth boxes: the shipped model measured 16.0° median rotation error,
    # 68 % within 30° (a 30-step smoke-test network: 114°, 5 %).
    assert fp["rot_median"] < 25.0 and fp["acc_pi_6"] > 0.5


def _check_demo_printout(printed: str, out) -> None:
    """The demo names its frames, has one legend line, and says where epnp beats fp on ADD(-S):
    exactly the objects whose measured share (as printed) is higher for epnp, in each table."""
    lines = printed.splitlines()
    assert "frames: LM-O test scene 2, images 750, 801, 850 (22 object instances), held out" in printed
    legend = [line for line in lines if line.startswith("legend:")]
    assert len(legend) == 1
    for words in ("fp = full perspective fit with K", "wp = weak perspective without K", "epnp = argmax"):
        assert words in legend[0]
    assert "ADD(-S)@0.1d = share of poses" in legend[0] and "symmetric eggbox and glue" in legend[0]
    verdicts = [line for line in lines if "on ADD(-S)@0.1d for" in line]
    folders = [out, out / "detected"] if (out / "detected" / "summary.json").exists() else [out]
    assert len(verdicts) == len(folders)
    for folder, verdict in zip(folders, verdicts):
        table = json.loads((folder / "summary.json").read_text())["variants"]
        share = {v: {o: round(100 * r["add_01d"]) for o, r in table[v].items()} for v in ("fp", "epnp")}
        wins = [o for o in share["fp"] if share["epnp"][o] > share["fp"][o]]
        if wins:
            listed = re.findall(r"(\w[\w ]*?) \((\d+) % vs (\d+) %\)", verdict.split("for: ")[1])
            names = ["all" if name == "all objects" else name for name, _, _ in listed]
            assert names == wins and all(
                (int(b), int(f)) == (share["epnp"][o], share["fp"][o]) for o, (_, b, f) in zip(wins, listed)
            )
        else:
            assert verdict == "fp is at least as good as epnp on ADD(-S)@0.1d for every object and over all"


def _summary(rows: dict) -> dict:
    """A summary of fp and epnp rows: {variant: {object: (n, rot_median, trans_median, add_01d)}}."""
    keys = ("n", "rot_median", "trans_median", "add_01d")
    return {"variants": {v: {o: dict(zip(keys, r)) for o, r in t.items()} for v, t in rows.items()}}


def test_the_baseline_comment_follows_the_numbers():
    even = _summary(
        {
            "fp": {"can": (3, 10.0, 20.0, 2 / 3), "glue": (2, 7.31, 5.0, 0.5), "all": (5, 8.0, 9.0, 0.6)},
            "epnp": {"can": (3, 12.0, 30.0, 1 / 3), "glue": (2, 7.34, 5.0, 0.5), "all": (5, 9.0, 9.0, 0.4)},
        }
    )
    assert _baseline_comment(even) == [
        "fp is at least as good as epnp on ADD(-S)@0.1d for every object and over all",
        # 7.31° and 7.34° both print as 7.3°: a tie, as in the table, not a win
        "fp is at least as good as epnp on median rotation error for every object and over all",
        "fp is at least as good as epnp on median translation error for every object and over all",
        "(n = 2–3 poses per object: one pose moves an object's ADD(-S) by 33–50 percentage points)",
    ]
    even["variants"]["epnp"]["can"].update(add_01d=1.0, trans_median=12.24)
    even["variants"]["epnp"]["all"].update(add_01d=0.8)
    lines = _baseline_comment(even)
    assert lines[0] == "epnp beats fp on ADD(-S)@0.1d for: can (100 % vs 67 %), all objects (80 % vs 60 %)"
    assert lines[2] == "epnp beats fp on median translation error for: can (12.2 mm vs 20.0 mm)"
    assert _baseline_comment({"variants": {"fp": even["variants"]["fp"]}}) == []  # no baseline run


def test_the_legend_names_the_methods_shown_and_the_symmetric_objects():
    line = _legend(("fp", "epnp", "wp"), ["eggbox", "glue"])
    assert line.startswith("legend: fp = full perspective fit with K; epnp = argmax keypoints + OpenCV EPnP")
    assert "wp = weak perspective without K (rotation only, no metric translation)" in line
    assert "(closest-point for the symmetric eggbox and glue) is under 10 % of the object's diameter" in line
    assert "fp-uniform" not in line and "closest" not in _legend(("fp",), [])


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
    assert main([*argv, "--mesh", str(mesh), "--out", str(out), "--threads", "1", "--json", "-"]) == 0
    result = json.loads(capsys.readouterr().out)
    obj = result["objects"][0]
    assert obj["name"] == "driller" and np.array(obj["R"]).shape == (3, 3) and len(obj["keypoints"]) == 11
    png = cv2.imread(str(out / "000750_0_8.png"))
    assert png.shape == (256, 3 * 256, 3)


#: Every class of bad command-line input, with a word its one-line error must contain.
BAD_INPUT_CASES = [
    (["predict", "missing.png", "--box", "1,1,10,10", "--object", "8"], "image not found"),
    (["predict", "{bad}", "--box", "1,1,10,10", "--object", "8"], "cannot read image"),
    (["predict", "{truncated}", "--box", "1,1,10,10", "--object", "8"], "truncated PNG"),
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
    (["predict", "{frame}", "--json", "{tmp}/p.json"], "--json takes '-'"),
    (["predict", "{frame}", "--box", "1,1,10,10", "--object", "8", "--mesh", "{tmp}/no.ply"], "no such mesh"),
    (["predict", "{frame}", "--mesh", "{ply_face}"], "say which object"),
    (["predict", "{frame}", "--mesh", "99={ply_face}"], "no object 99"),
    (["predict", "{frame}", "--mesh", "{tmp}"], "no obj_NNNNNN.ply"),
    (["predict", "{frame}", "--out", "{foreign}"], "not written by semkp predict"),
    (
        ["predict-class", "{frame}", "--box", "1,1,10,10", "--class", "keypointnet_chair"],
        "no keypoints for it",
    ),
    (
        ["predict-class", "{frame}", "--box", "30,290,80,150", "--class", "car", "--out", "{foreign}"],
        "not written",
    ),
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
    (["render-classes", "--cad", "{tmp}", "--out", "{tmp}/c", "--size", "0"], "image width"),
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


#: Bad input to the training, export and render commands (they need the ``train`` or ``render``
#: extra: skipped where it is absent). Every count is bounded by the machine, every size by memory.
TRAIN_BAD_INPUT_CASES = [
    (["train", "--dataset", "{sample}", "--out", "{tmp}/t", "--input-size", "100"], "16·2ⁿ"),
    (["train", "--dataset", "{sample}", "--out", "{tmp}/t", "--width", "7"], "width"),
    (
        ["train", "--dataset", "{sample}", "--out", "{tmp}/t", "--arch", "lite0", "--input-size", "100"],
        "of 32",
    ),
    (["train", "--dataset", "{sample}", "--out", "{tmp}/t", "--input-size", "4096"], "2048"),
    (["train", "--dataset", "{sample}", "--out", "{tmp}/t", "--frozen-blocks", "99"], "frozen_blocks"),
    (["train", "--dataset", "{sample}", "--out", "{tmp}/t", "--encoder-lr-scale", "nan"], "encoder_lr_scale"),
    (["train", "--dataset", "{sample}", "--out", "{tmp}/t", "--device", "nonsense"], "not a torch device"),
    (["train", "--dataset", "{sample}", "--out", "{tmp}/t", "--threads", "1000000"], "per CPU"),
    (["train", "--dataset", "{sample}", "--out", "{tmp}/t", "--batch-size", "1000000"], "memory per crop"),
    (
        # An exported network starts a run of its own architecture (lite0), not the default hourglass.
        ["train", "--dataset", "{sample}", "--out", "{tmp}/t", "--init", "{keypoint_model}"],
        "holds the architecture",
    ),
    (["train", "--dataset", "{sample}", "--out", "{tmp}/t", "--init", "{pickle}"], "not a semkp checkpoint"),
    (["train-classes", "--renders", "{tmp}", "--out", "{tmp}/t", "--input-size", "100"], "16·2ⁿ"),
    (["train-detector", "--dataset", "{sample}", "--out", "{tmp}/t", "--width", "100000"], "2048"),
    (["train-detector", "--dataset", "{sample}", "--out", "{tmp}/t", "--device", "nonsense"], "torch device"),
    (["export", "{tmp}/missing.pt", "{tmp}/m.onnx"], "not found"),
]
RENDER_BAD_INPUT_CASES = [
    (["render", "--out", "{tmp}/r", "--like", "{sample}", "--size", "100000x100000"], "8192"),
    (["render", "--out", "{tmp}/r", "--like", "{sample}", "--photo-prob", "nan"], "background_photo_prob"),
    (["render", "--out", "{tmp}/r", "--like", "{sample}", "--workers", "1000000"], "CPUs"),
    (["render-classes", "--cad", "{tmp}", "--out", "{tmp}/c", "--size", "100000"], "8192"),
]


def _extra_cases():
    """The training and render rows whose extras are installed (a device row only where that
    device is absent)."""
    import importlib.util

    cases = []
    if importlib.util.find_spec("torch") and importlib.util.find_spec("onnx"):
        cases += TRAIN_BAD_INPUT_CASES
        import torch

        if not torch.cuda.is_available():
            cases.append(
                (["train", "--dataset", "{sample}", "--out", "{tmp}/t", "--device", "cuda"], "no cuda")
            )
    if importlib.util.find_spec("moderngl"):
        cases += RENDER_BAD_INPUT_CASES
    return cases


@pytest.mark.parametrize("argv, message", TRAIN_BAD_INPUT_CASES + RENDER_BAD_INPUT_CASES)
def test_training_and_render_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, message):
    if (argv, message) not in _extra_cases():
        pytest.skip("needs the train or render extra")
    assert main(_bad_input_argv(tmp_path, argv)) == 2
    err = capsys.readouterr().err
    assert err.startswith("semkp: error:") and message in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("argv, message", BAD_INPUT_CASES)
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, message):
    assert main(_bad_input_argv(tmp_path, argv)) == 2
    err = capsys.readouterr().err
    assert err.startswith("semkp: error:") and message in err and len(err.strip().splitlines()) == 1


def test_every_bad_input_class_in_a_subprocess(tmp_path):
    """The console command itself, for every case above: exit 2, one line, no traceback."""
    procs = []
    for k, (argv, message) in enumerate(BAD_INPUT_CASES + _extra_cases()):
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
    truncated = tmp_path / "truncated.png"  # half a PNG: libpng would print its own line first
    truncated.write_bytes(FRAME.read_bytes()[: FRAME.stat().st_size // 2])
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
    foreign = paths["foreign"] = tmp_path / "foreign"  # files of the names predict writes, not its own
    foreign.mkdir(exist_ok=True)
    (foreign / f"{FRAME.stem}.json").write_text("{}")
    (foreign / f"{FRAME.stem}_car.json").write_text("[]")
    paths["pickle"] = tmp_path / "code.pt"
    paths["pickle"].write_bytes(b"\x80\x04\x95\x10\x00cos\nsystem\n.")  # a pickle that would run code
    return [
        a.format(frame=FRAME, bad=bad, truncated=truncated, tmp=tmp_path, sample=sample_dataset(), **paths)
        for a in argv
    ]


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


def test_a_truncated_png_is_one_line_without_libpng(tmp_path, capfd):
    """Half a PNG: exit 2 and our one line, nothing from libpng (which writes to fd 2 itself, so
    capfd, not capsys), in process and as the console command."""
    half = tmp_path / "half.png"
    half.write_bytes(FRAME.read_bytes()[: FRAME.stat().st_size // 2])
    argv = ["predict", str(half), "--out", str(tmp_path / "p")]
    assert main(argv) == 2
    err = capfd.readouterr().err
    assert err.startswith(f"semkp: error: cannot read image {half}: truncated PNG") and "libpng" not in err
    assert len(err.splitlines()) == 1
    proc = subprocess.run([sys.executable, "-m", "semkp_rs.cli", *argv], capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr == err and proc.stdout == ""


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


def test_a_diverging_training_run_exits_2_and_keeps_no_nan(tmp_path):
    """``--lr 1e30``: the run stops at the first non-finite loss with one error line (after its
    progress bar), exit 2, and what it wrote holds no NaN."""
    pytest.importorskip("torch")
    out = tmp_path / "t"
    cmd = [
        sys.executable, "-m", "semkp_rs.cli", "train", "--dataset", str(sample_dataset()), "--out", str(out),
        "--input-size", "32", "--width", "16", "--batch-size", "2", "--steps", "6", "--val-every", "1",
        "--lr", "1e30", "--threads", "1",
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    last = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert last.startswith("semkp: error: non-finite loss"), last
    history = (out / "history.json").read_text() if (out / "history.json").exists() else "[]"
    assert "NaN" not in history and "Infinity" not in history
