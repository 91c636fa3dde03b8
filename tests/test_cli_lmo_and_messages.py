"""`semkp evaluate` on LM-O as BOP ships it (no kpts3d.json), `--keypoints`, and the messages for
id ranges and objects: one line, exit 2, saying what to write instead."""

import json
import shutil
import subprocess
import sys

import pytest

import semkp_rs as sk
from semkp_rs.cli import main, sample_dataset
from semkp_rs.cli.common import parse_object_ids
from semkp_rs.datasets.bop import BopDataset, is_linemod, shipped_lmo_keypoints

FRAME = sample_dataset() / "test" / "000002" / "rgb" / "000750.png"
FAST = ["--method", "fp", "--overlays", "0", "--threads", "1"]


def _plain_lmo(folder):
    """The bundled sample as a BOP download has it: no kpts3d.json."""
    shutil.copytree(sample_dataset(), folder)
    (folder / "kpts3d.json").unlink()
    return folder


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("semkp: error: "), err
    return err[0]


def test_evaluate_reads_a_plain_lmo_download_with_the_shipped_keypoints(tmp_path, capsys):
    lmo = _plain_lmo(tmp_path / "lmo")
    out = tmp_path / "eval"
    assert main(["evaluate", "--dataset", str(lmo), "--out", str(out), "--image-ids", "750:750", *FAST]) == 0
    summary = json.loads((out / "summary.json").read_text())
    fp = summary["variants"]["fp"]
    assert fp["all"]["n"] == 8 and "driller" in fp  # every LM-O object of frame 750, by name
    assert not (lmo / "kpts3d.json").exists()  # nothing written into the dataset
    assert "driller" in capsys.readouterr().out


def test_lmo_is_recognised_by_its_folder_name_or_its_camera(tmp_path):
    by_camera = _plain_lmo(tmp_path / "my-copy")
    assert is_linemod(by_camera)
    ds = BopDataset(by_camera)
    assert ds.keypoints_file == shipped_lmo_keypoints() and ds.object_name(8) == "driller"
    by_name = _plain_lmo(tmp_path / "lmo")
    (by_name / "camera.json").write_text(json.dumps({"fx": 1, "fy": 1, "cx": 0, "cy": 0}))
    assert is_linemod(by_name)
    assert BopDataset(by_name).keypoints_file == shipped_lmo_keypoints()


def test_evaluate_honours_keypoints_over_the_datasets_own(tmp_path):
    keypoints = json.loads((sample_dataset() / "kpts3d.json").read_text())
    keypoints["lmo"] = {k: v for k, v in keypoints["lmo"].items() if k in ("8", "9")}
    subset = tmp_path / "driller_duck.json"
    subset.write_text(json.dumps(keypoints))
    for dataset in (sample_dataset(), _plain_lmo(tmp_path / "lmo")):
        out = tmp_path / f"eval_{dataset.name}"
        argv = ["evaluate", "--dataset", str(dataset), "--out", str(out), "--keypoints", str(subset)]
        assert main([*argv, "--image-ids", "750:750", *FAST]) == 0
        fp = json.loads((out / "summary.json").read_text())["variants"]["fp"]
        assert set(fp) == {"driller", "duck", "all"} and fp["all"]["n"] == 2


def test_a_dataset_without_keypoints_that_is_not_lmo_says_to_give_them(tmp_path, bop_fixture, capsys):
    data = tmp_path / "mine"
    shutil.copytree(bop_fixture, data)
    (data / "kpts3d.json").unlink()
    assert not is_linemod(data)
    assert main(["evaluate", "--dataset", str(data), "--out", str(tmp_path / "e"), *FAST]) == 2
    line = _one_error_line(capsys)
    assert "kpts3d.json" in line and "--keypoints FILE" in line and "only LM-O's are shipped" in line
    argv = ["evaluate", "--dataset", str(data), "--out", str(tmp_path / "e"), "--keypoints", "no.json"]
    assert main([*argv, *FAST]) == 2
    line = _one_error_line(capsys)
    assert "no.json" in line and ("missing" in line or "does not exist" in line)
    with pytest.raises(sk.DatasetError, match="keypoints file no.json does not exist"):
        BopDataset(data, keypoints_file="no.json")


def test_an_id_range_with_a_dash_is_told_to_use_lo_colon_hi(tmp_path, capsys):
    argv = ["evaluate", "--dataset", str(sample_dataset()), "--out", str(tmp_path / "e")]
    for bad in ("750-770", "750", "a:b", "750:770:5", "-1:5"):
        assert main([*argv, f"--image-ids={bad}"]) == 2
        line = _one_error_line(capsys)
        assert "lo:hi" in line and "750:770" in line and "comma" not in line, line
    assert main([*argv, "--image-ids", "10:5"]) == 2
    assert "lo <= hi" in _one_error_line(capsys)


def test_an_id_range_without_frames_says_so_and_names_the_frames(tmp_path, capsys):
    argv = ["evaluate", "--dataset", str(sample_dataset()), "--out", str(tmp_path / "e")]
    assert main([*argv, "--image-ids", "1:20", *FAST]) == 2
    line = _one_error_line(capsys)
    assert "image ids 1:20 hold no frame" in line and "3 frames have ids 750 to 850" in line
    assert "is an object of this model" not in line


NAMES = {1: "ape", 8: "driller", 12: "holepuncher"}


def test_objects_are_ids_or_names():
    assert parse_object_ids(["8", "driller", "Holepuncher", " 1 "], NAMES) == [8, 8, 12, 1]
    assert parse_object_ids(None, NAMES) is None
    for bad, what in (("drill", "object 'drill'"), ("3", "object id 3"), ("8.0", "object '8.0'")):
        with pytest.raises(sk.UnknownObjectError, match=what) as err:
            parse_object_ids([bad], NAMES)
        assert "it knows 1 ape, 8 driller, 12 holepuncher" in str(err.value)


def test_predict_takes_an_object_name_and_lists_the_known_ones(tmp_path, capsys):
    argv = ["predict", str(FRAME), "--box", "322,115,138,112", "--threads", "1"]
    assert main([*argv, "--object", "driller", "--out", str(tmp_path / "p")]) == 0
    capsys.readouterr()
    assert main([*argv, "--object", "drill", "--out", str(tmp_path / "q")]) == 2
    line = _one_error_line(capsys)
    assert "object 'drill' is not in this model" in line and "8 driller" in line and "12 holepuncher" in line


@pytest.mark.parametrize(
    "args, word",
    [
        (["evaluate", "--dataset", "{sample}", "--out", "{tmp}/e", "--image-ids", "750-770"], "750:770"),
        (["evaluate", "--dataset", "{sample}", "--out", "{tmp}/e", "--image-ids", "1:20"], "hold no frame"),
        (["predict", "{frame}", "--box", "322,115,138,112", "--object", "drill"], "8 driller"),
    ],
)
def test_the_messages_as_a_subprocess_are_one_line_and_exit_2(args, word, tmp_path):
    argv = [a.format(sample=sample_dataset(), tmp=tmp_path, frame=FRAME) for a in args]
    code = "import sys; from semkp_rs.cli import main; sys.exit(main(sys.argv[1:]))"
    done = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=120)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1 and word in lines[0], done.stderr
    assert "Traceback" not in done.stderr


def test_one_linemod_rule_gives_the_names_and_lmo_symmetries(tmp_path):
    # Renders of LM-O's objects: another folder name and no camera.json, but the keypoint file's
    # "lmo" key (semkp render copies it); models_info without symmetries.
    renders = tmp_path / "my_renders"
    shutil.copytree(sample_dataset(), renders)
    (renders / "camera.json").unlink()
    info_path = renders / "models_eval" / "models_info.json"
    info = json.loads(info_path.read_text())
    info_path.write_text(json.dumps({k: {"diameter": v["diameter"]} for k, v in info.items()}))
    ds = BopDataset(renders)
    assert ds.linemod and ds.object_name(8) == "driller"
    assert ds.is_symmetric(10) and ds.is_symmetric(11) and not ds.is_symmetric(8)
    # A folder whose name only starts like LINEMOD's, another camera and keypoint key: not LINEMOD,
    # so neither its names nor LM-O's symmetries (an earlier rule took any "lm…" folder for LM-O).
    other = tmp_path / "lmnop"
    shutil.copytree(renders, other)
    kp = json.loads((other / "kpts3d.json").read_text())
    (other / "kpts3d.json").write_text(json.dumps({"mine": kp["lmo"]}))
    ds = BopDataset(other)
    assert not ds.linemod and ds.object_name(8) == "obj_000008" and not ds.is_symmetric(10)
