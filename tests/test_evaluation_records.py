"""The evaluation's shared pieces on constructed records: the evaluators' rows and tables, the
records' scoring, and the report writer's folder rules (clears only its own kind, names its
files)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from semkp_rs.evaluation import FAILED_DEG, PoseRecord, tables, viewpoint_record, viewpoint_row
from semkp_rs.evaluation import classes as class_eval
from semkp_rs.evaluation import instances as instance_eval
from semkp_rs.evaluation.evaluators import error_curves
from semkp_rs.evaluation.records import metric_record
from semkp_rs.evaluation.report import Report
from semkp_rs.poses import Failure, Method, MetricPose, ObjectPose, Status


def _pose(R=None, t=None):
    metric = None if R is None else MetricPose(R, np.zeros(3) if t is None else t)
    failure = Failure("DegenerateInputError", "collinear") if R is None else None
    status = Status.FAILED if R is None else Status.CONVERGED
    return ObjectPose(1, Method.FP, metric, *([np.zeros(3)] * 3), 1.0, status=status, failure=failure)


def _turn(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])


def test_viewpoint_records_rows_and_tables():
    truth = np.eye(3)
    recs = [
        viewpoint_record((0,), "car", "network/pca_wp", _pose(_turn(10)), truth),
        viewpoint_record((1,), "car", "network/pca_wp", _pose(_turn(50)), truth),
        viewpoint_record((2,), "bus", "network/pca_wp", _pose(None), truth),
        viewpoint_record((0,), "car", "network/cad_wp", _pose(_turn(5)), truth),
    ]
    assert recs[0].rot_err == pytest.approx(10.0) and recs[2].rot_err == FAILED_DEG and recs[2].failed
    row = viewpoint_row(recs[:3])
    assert row == {
        "median_deg": pytest.approx(50.0), "acc_pi_6": pytest.approx(1 / 3), "n": 3, "failed": 1,
        "bands": {"0-30": pytest.approx(1 / 3), "30-90": pytest.approx(1 / 3), "90-150": 0.0,
                  "150-180": pytest.approx(1 / 3)},
    }  # fmt: skip
    t = tables(
        recs, ["network/pca_wp", "network/cad_wp"], ["bus", "car", "boat"], lambda _, rs: viewpoint_row(rs)
    )
    assert list(t["network/pca_wp"]) == [
        "bus",
        "car",
        "all",
    ]  # groups in the given order, empty ones left out
    assert list(t["network/cad_wp"]) == ["car", "all"] and t["network/cad_wp"]["all"]["n"] == 1
    curves = error_curves(recs, ["network/pca_wp"], lambda r: r.rot_err)
    ((label, e, share),) = curves
    assert label == "network/pca_wp" and list(e) == pytest.approx([10, 50, 180]) and share[-1] == 1.0


def test_a_metric_record_of_a_symmetric_object_takes_its_nearest_copy():
    verts = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 0.5]])
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    t = np.array([0.0, 0.0, 10.0])
    syms = [(_turn(180), np.zeros(3))]  # BOP's symmetries_discrete: a half turn about z
    rec = metric_record((1, 2, 0), "glue", "fp", _pose(_turn(180), t), (np.eye(3), t), verts, K,
                        (2.0, True, syms), 0.5)  # fmt: skip
    assert rec.rot_err == pytest.approx(0.0, abs=1e-6) and rec.trans_err == pytest.approx(0.0, abs=1e-9)
    assert rec.add == pytest.approx(0.0, abs=1e-9) and rec.time_s == 0.5
    plain = metric_record((1, 2, 0), "cat", "fp", _pose(_turn(180), t), (np.eye(3), t), verts, K,
                          (2.0, False, []), 0.5)  # fmt: skip
    assert plain.rot_err == pytest.approx(180.0) and plain.add > 0.5
    failed = metric_record(
        (1, 2, 0), "cat", "fp", _pose(None), (np.eye(3), t), verts, K, (2.0, False, []), 0.0
    )
    assert (
        failed.failed and failed.rot_err == FAILED_DEG and np.isnan(failed.add) and np.isnan(failed.trans_err)
    )


def _files(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())


def test_a_report_clears_only_an_earlier_run_of_its_own_kind(tmp_path):
    ours, theirs, classes = tmp_path / "ours", tmp_path / "theirs", tmp_path / "classes"
    for folder in (ours, theirs, classes):
        (folder / "overlays").mkdir(parents=True)
        for name in ("results.csv", "summary.json", "overlays/000002_000750_01.png", "overlays/car_1.png",
                     "overlays/scene_000002_000750.png", "overlays/mine.png", "notes.txt"):  # fmt: skip
            (folder / name).write_text("x")
    (ours / "summary.md").write_text(instance_eval.SUMMARY_TITLE + "\n")
    (theirs / "summary.md").write_text("# my notes\n")
    (classes / "class_benchmark.json").write_text(json.dumps({"table": {}, "held_out_models": {}}))
    Report(ours, instance_eval.LAYOUT).begin()
    Report(theirs, instance_eval.LAYOUT).begin()
    Report(classes, instance_eval.LAYOUT).begin()  # a class benchmark's folder is not an evaluation's
    assert _files(ours) == [".semkp-run", "notes.txt", "overlays/car_1.png", "overlays/mine.png"]
    assert len(_files(theirs)) == 9 and len(_files(classes)) == 9  # 8 and the marker each
    # The class benchmark's overlays are <class>_<n>.png, never an evaluation's.
    report = Report(classes, class_eval.LAYOUT)
    assert report.written() == ["class_benchmark.json", "overlays/car_1.png"]
    report.begin()
    assert _files(classes) == [
        ".semkp-run", "notes.txt", "overlays/000002_000750_01.png", "overlays/mine.png",
        "overlays/scene_000002_000750.png", "results.csv", "summary.json",
    ]  # fmt: skip
    report.json("class_benchmark.json", {"table": {}, "held_out_models": {}})
    report.overlay("car_1.png", np.zeros((4, 4, 3), np.uint8))
    assert report.describe() == f"wrote class_benchmark.json and 1 overlays/*.png to {classes}/"
    assert not list(classes.rglob(".*.tmp")), "atomic writes leave no temporary file"


def test_a_run_cut_off_before_its_summary_is_cleared_by_the_next(tmp_path):
    """The marker is written as a run begins: a run interrupted before its summary (which is
    written last) is still recognised, and a rerun with other options leaves nothing of it."""
    out = tmp_path / "run"
    first = Report(out, instance_eval.LAYOUT).begin()
    first.text("results_epnp.csv", "x")
    first.overlay("000002_000750_01.png", np.zeros((4, 4, 3), np.uint8))  # ... then Ctrl-C
    assert not (out / "summary.md").exists()
    Report(out, instance_eval.LAYOUT).begin()
    assert _files(out) == [".semkp-run"]
    # Another kind's marker does not make the folder this kind's.
    Report(out, class_eval.LAYOUT).begin()
    (out / "results.csv").write_text("x")
    Report(out, instance_eval.LAYOUT).begin()
    assert (out / "results.csv").exists()


def test_a_pose_record_is_immutable():
    rec = PoseRecord((1,), "car", "fp", _pose(np.eye(3)), 1.0)
    with pytest.raises(AttributeError):
        rec.rot_err = 2.0


def _tilt(deg):
    a = np.radians(deg)
    return np.array([[1.0, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def test_a_body_of_revolution_is_scored_by_its_axis():
    """A turn about the model's vertical axis costs a bottle nothing; a tilt of the axis costs
    its angle; the plain error stays beside it, and a row over such records reports both."""
    truth = _tilt(20)
    turned = viewpoint_record((0,), "bottle", "v", _pose(truth @ _turn(120)), truth, revolution=True)
    assert turned.symmetric and turned.rot_err == pytest.approx(0.0, abs=1e-6)
    assert turned.rot_err_plain == pytest.approx(120.0)
    tilted = viewpoint_record((1,), "bottle", "v", _pose(_tilt(35) @ _turn(-70)), truth, revolution=True)
    assert tilted.rot_err == pytest.approx(15.0) and tilted.rot_err_plain > 60.0
    failed = viewpoint_record((2,), "bottle", "v", _pose(None), truth, revolution=True)
    assert failed.rot_err == FAILED_DEG == failed.rot_err_plain
    plain = viewpoint_record((0,), "car", "v", _pose(truth @ _turn(120)), truth)
    assert plain.rot_err == pytest.approx(120.0) and not plain.symmetric and np.isnan(plain.rot_err_plain)
    row = viewpoint_row([turned, tilted, failed])
    assert row["median_deg"] == pytest.approx(15.0) and row["acc_pi_6"] == pytest.approx(2 / 3)
    assert row["median_deg_plain"] == pytest.approx(120.0) and row["acc_pi_6_plain"] == 0.0
    assert "median_deg_plain" not in viewpoint_row([plain])
