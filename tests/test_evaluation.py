"""semkp_rs.evaluation on the bundled held-out LM-O frames: box sources, jitter, method subsets."""

import csv
import json

import numpy as np
import pytest

from semkp_rs.cli import sample_dataset
from semkp_rs.datasets import BopDataset
from semkp_rs.errors import DatasetError
from semkp_rs.evaluation import evaluate
from semkp_rs.pipeline import PoseEstimator


@pytest.fixture(scope="module")
def estimator():
    return PoseEstimator.from_files(threads=1)


def _rows(path):
    with open(path) as f:
        return {(int(r["im_id"]), int(r["obj_id"])): r for r in csv.DictReader(f)}


def test_detector_box_file_gives_the_same_poses_as_the_same_boxes(estimator, tmp_path):
    ds = BopDataset(sample_dataset(), targets_only=True)
    frame = [i for i in ds.instances if i.im_id == 801]
    # BOP-style detections: the visible-part box at score 0.9, and a worse-scored decoy per object.
    dets = [
        {"scene_id": i.scene_id, "image_id": i.im_id, "category_id": i.obj_id, "bbox": b, "score": s}
        for i in frame
        for b, s in ((i.bbox_visib.tolist(), 0.9), ([0, 0, 30, 30], 0.2))
    ]
    (tmp_path / "dets.json").write_text(json.dumps(dets))
    opts = dict(image_ids=(801, 801), overlays=0, progress=False, methods=("fp",))
    from_file = evaluate(
        sample_dataset(), tmp_path / "file", estimator, boxes=str(tmp_path / "dets.json"), **opts
    )
    evaluate(sample_dataset(), tmp_path / "visib", estimator, **opts)
    assert from_file["variants"]["fp"]["all"]["n"] == len(frame) == 8
    a, b = _rows(tmp_path / "file" / "results.csv"), _rows(tmp_path / "visib" / "results.csv")
    assert a.keys() == b.keys() and all(a[k]["R"] == b[k]["R"] and a[k]["t"] == b[k]["t"] for k in a)
    # A target without a detection is a failure, not left out (it would flatter the score).
    only_one = [d for d in dets if d["category_id"] == 8]
    (tmp_path / "one.json").write_text(json.dumps(only_one))
    one = evaluate(sample_dataset(), tmp_path / "one", estimator, boxes=str(tmp_path / "one.json"), **opts)
    row = one["variants"]["fp"]["all"]
    assert row["n"] == 8 and row["failed"] == 7 and one["variants"]["fp"]["driller"]["failed"] == 0
    assert len(_rows(tmp_path / "one" / "results.csv")) == 1


def test_box_jitter_is_seeded_and_moves_the_poses(estimator, tmp_path):
    opts = dict(image_ids=(750, 750), overlays=0, progress=False, methods=("fp",))
    base = evaluate(sample_dataset(), tmp_path / "a", estimator, **opts)
    j1 = evaluate(sample_dataset(), tmp_path / "b", estimator, jitter=0.1, seed=3, **opts)
    j2 = evaluate(sample_dataset(), tmp_path / "c", estimator, jitter=0.1, seed=3, **opts)
    rot = lambda s: s["variants"]["fp"]["all"]["rot_mean"]  # noqa: E731
    assert rot(j1) == rot(j2) and rot(j1) != rot(base)
    assert "jittered (σ = 0.1" in (tmp_path / "b" / "summary.md").read_text()


def test_bad_box_file_and_unknown_method(estimator, tmp_path):
    (tmp_path / "bad.json").write_text("[{not json")
    with pytest.raises(DatasetError, match="cannot read boxes file"):
        evaluate(
            sample_dataset(), tmp_path / "x", estimator, boxes=str(tmp_path / "bad.json"), progress=False
        )
    with pytest.raises(ValueError, match="method must be among"):
        evaluate(sample_dataset(), tmp_path / "x", estimator, methods=("pnp",), progress=False)


def test_scores_are_the_mean_confidences_and_times_positive(estimator, tmp_path):
    evaluate(sample_dataset(), tmp_path, estimator, image_ids=(850, 850), overlays=0, progress=False)
    rows = _rows(tmp_path / "results.csv")
    assert len(rows) == 6
    for r in rows.values():
        R = np.array(r["R"].split(), float).reshape(3, 3)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-6) and 0 < float(r["score"]) and float(r["time"]) > 0


def test_a_failed_fit_counts_as_a_miss_not_as_a_missing_column():
    from semkp_rs.evaluation import PoseRecord, metric_row
    from semkp_rs.poses import Method, MetricPose, ObjectPose

    def result(R, rot, trans, add):
        metric = None if R is None else MetricPose(R, np.zeros(3))
        pose = ObjectPose(8, Method.FP, metric, *([np.zeros(3)] * 3), 1.0)
        return PoseRecord((1, 2, 0), "cat", "fp", pose, rot, trans, add, add, 100.0, False, 0.01)

    nan = float("nan")
    row = metric_row(
        [result(np.eye(3), 2.0, 10.0, 1.0), result(np.eye(3), 4.0, 30.0, 50.0), result(None, 180.0, nan, nan)]
    )
    assert row["failed"] == 1 and row["n"] == 3
    assert row["trans_median"] == 20.0 and row["trans_mean"] == 20.0  # over the two fits that gave t
    assert row["add_01d"] == pytest.approx(1 / 3) and row["proj_5px"] == pytest.approx(1 / 3)
    assert row["rot_median"] == 4.0 and row["acc_pi_6"] == pytest.approx(2 / 3)


def test_a_second_run_leaves_no_stale_outputs_and_says_what_it_wrote(estimator, tmp_path, capsys):
    from semkp_rs.cli import main

    opts = dict(image_ids=(801, 801), overlays=0, progress=False)
    evaluate(sample_dataset(), tmp_path, estimator, **opts)
    assert (tmp_path / "results.csv").exists()
    (tmp_path / "notes.txt").write_text("mine")  # not an evaluation file: must survive
    capsys.readouterr()
    argv = ["evaluate", "--dataset", str(sample_dataset()), "--out", str(tmp_path), "--method", "wp"]
    assert main(argv + ["--image-ids", "801:801", "--overlays", "0"]) == 0
    printed = capsys.readouterr().out
    assert not list(tmp_path.glob("results*.csv")), "a wp-only run writes no results file"
    assert "results.csv" not in printed and "summary.md" in printed
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_summary_files_round_trip_and_malformed_ones_are_named(estimator, tmp_path):
    from semkp_rs.errors import DatasetError
    from semkp_rs.evaluation import read_summary, write_summary

    summary = evaluate(
        sample_dataset(),
        tmp_path,
        estimator,
        image_ids=(801, 801),
        overlays=0,
        progress=False,
        methods=("fp",),
    )
    assert read_summary(tmp_path / "summary.json") == json.loads(json.dumps(summary))
    bad_row = json.loads(json.dumps(summary))
    del bad_row["variants"]["fp"]["all"]["n"]
    bad_number = json.loads(json.dumps(summary))
    bad_number["variants"]["fp"]["all"]["rot_median"] = "3"
    for bad, match in ((bad_row, "exactly the keys"), (bad_number, "must be a number"), ([], "variants")):
        with pytest.raises(DatasetError, match=match):
            write_summary(tmp_path / "x.json", bad)
        (tmp_path / "y.json").write_text(json.dumps(bad))
        with pytest.raises(DatasetError, match=match):
            read_summary(tmp_path / "y.json")
    assert not (tmp_path / "x.json").exists()
    with pytest.raises(DatasetError, match="cannot read"):
        read_summary(tmp_path / "missing.json")


def test_a_refused_run_leaves_the_earlier_one_whole(estimator, tmp_path):
    """Every input is checked before the folder is touched: an id range without frames, or a box
    file that names no target, refuses the run and the earlier evaluation's files stay."""
    evaluate(sample_dataset(), tmp_path, estimator, image_ids=(801, 801), overlays=1, progress=False)
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    assert (tmp_path / "summary.md").exists() and any("overlays" in str(p) for p in before)
    with pytest.raises(DatasetError, match="hold no frame"):
        evaluate(sample_dataset(), tmp_path, estimator, image_ids=(1, 20), progress=False)
    empty = tmp_path.parent / "no_boxes.json"
    empty.write_text("[]")
    with pytest.raises(DatasetError, match="has a box"):
        evaluate(sample_dataset(), tmp_path, estimator, boxes=str(empty), progress=False)
    assert {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == before
